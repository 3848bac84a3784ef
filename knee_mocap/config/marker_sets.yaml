# Marker sets knee_mocap knows (loaded once by knee_mocap.markersets; docs/mocap.md "Marker sets").
#
# A set names, for each anatomical landmark it provides, the marker label(s) that carry it.  In a
# label, {S} is the side letter: L for the left side, R for the right ('{S}.Knee' is L.Knee and
# R.Knee); labels match case-insensitively, and the first label of a list found in the file is
# used.  'clusters' lists the technical markers of each segment (thigh, shank): a landmark that
# is missing from the movement trial but present in a static trial is stored in its segment's
# cluster from the static trial and rebuilt in every frame of the movement (CAST, Cappozzo et al.
# 1995).  'method' is the joint-centre method that goes with the set (knee_mocap.angles):
#   pig          Plug-in Gait: Davis hip, chord knee and ankle centres (needs subject widths)
#   midpoint     knee and ankle centres at the midpoints of the epicondyles / malleoli, hip from a
#                hip-joint-centre landmark or the Harrington 2007 regression
#   three_point  the thesis's sagittal three-point estimate (hip point, lateral knee, ankle)
# A user-written set (knee angles --marker-set FILE) has the same form with one set under the
# top-level key 'marker_set' (example: config/marker_set_example.yaml).

# The landmark vocabulary: the names a set may use, what each is, and the segment it sits on
# (the cluster it is rebuilt from).  ASI/PSI/SACR/HJC belong to the pelvis, whose own markers are
# its cluster.  'sided: false' = one marker for both sides.
landmarks:
  ASI:  {title: anterior superior iliac spine, segment: pelvis}
  PSI:  {title: posterior superior iliac spine, segment: pelvis}
  SACR: {title: sacrum (mid-PSIS), segment: pelvis, sided: false}
  HJC:  {title: hip joint centre (a virtual marker, e.g. from a functional calibration), segment: pelvis}
  HIP:  {title: greater trochanter, segment: thigh}
  THI:  {title: Plug-in Gait thigh wand, segment: thigh}
  KNE:  {title: lateral femoral epicondyle, segment: thigh}
  KNM:  {title: medial femoral epicondyle, segment: thigh}
  TIB:  {title: Plug-in Gait tibia wand, segment: shank}
  ANK:  {title: lateral malleolus, segment: shank}
  ANM:  {title: medial malleolus, segment: shank}
  HEE:  {title: heel (calcaneus), segment: foot}
  TOE:  {title: toe / forefoot, segment: foot}

marker_sets:
  plug_in_gait:
    title: Plug-in Gait / Helen Hayes lower body
    reference: Davis et al. 1991 (Hum Mov Sci 10:575); Kadaba et al. 1990; Vicon Plug-in Gait reference guide
    method: pig
    landmarks:
      ASI: '{S}ASI'
      PSI: '{S}PSI'
      SACR: SACR
      THI: '{S}THI'
      KNE: '{S}KNE'
      TIB: '{S}TIB'
      ANK: '{S}ANK'
      HEE: '{S}HEE'
      TOE: '{S}TOE'

  opensim_gait:
    title: OpenSim gait model (gait2354 / gait2392 example subject)
    reference: Delp et al. 1990; OpenSim gait2354 example (subject01 static and walk)
    method: midpoint
    landmarks:
      ASI: '{S}.ASIS'
      SACR: V.Sacral
      KNE: '{S}.Knee.Lat'
      KNM: '{S}.Knee.Med'
      ANK: '{S}.Ankle.Lat'
      ANM: '{S}.Ankle.Med'
      HEE: '{S}.Heel'
      TOE: '{S}.Toe.Tip'
    clusters:
      thigh: ['{S}.Thigh.Upper', '{S}.Thigh.Front', '{S}.Thigh.Rear']
      shank: ['{S}.Shank.Upper', '{S}.Shank.Front', '{S}.Shank.Rear']
      foot: ['{S}.Midfoot.Sup', '{S}.Midfoot.Lat']

  rajagopal:
    title: Stanford / Rajagopal 2016 full-body set (lateral markers and segment clusters)
    reference: Rajagopal et al. 2016 (IEEE TBME 63:2068); OpenSim Rajagopal pipeline
    method: midpoint
    landmarks:
      ASI: '{S}.ASIS'
      PSI: '{S}.PSIS'
      SACR: S2
      HJC: '{S}_HJC'
      KNE: '{S}.Knee'
      KNM: '{S}.MKnee'
      ANK: '{S}.Ankle'
      ANM: '{S}.MAnkle'
      HEE: '{S}.Heel'
      TOE: '{S}.Toe'
    clusters:
      thigh: ['{S}.TH1', '{S}.TH2', '{S}.TH3', '{S}.TH4']
      shank: ['{S}.SH1', '{S}.SH2', '{S}.SH3', '{S}.SH4']
      foot: ['{S}.MT5']

  mocap_toolbox:
    title: MoCap Toolbox default set (front/back hip, knee, ankle, foot markers; or its joint names)
    reference: Burger & Toiviainen 2013, MoCap Toolbox (University of Jyvaskyla)
    method: three_point
    landmarks:
      ASI: 'Hip_F{S}'
      PSI: 'Hip_B{S}'
      HJC: '{S}hip'
      KNE: ['Knee_{S}', '{S}knee']
      ANK: ['Ankle_{S}', '{S}ankle']
      HEE: 'Heel_{S}'
      TOE: ['Toe_{S}', '{S}toe']

  cast:
    title: CAST cluster set (anatomical landmarks only in the static trial)
    reference: Cappozzo et al. 1995 (Clin Biomech 10:171); Benedetti et al. 1998 landmark names
    method: midpoint
    landmarks:
      ASI: '{S}ASIS'
      PSI: '{S}PSIS'
      HIP: '{S}GT'
      KNE: '{S}LE'
      KNM: '{S}ME'
      ANK: '{S}LM'
      ANM: '{S}MM'
      HEE: '{S}CA'
      TOE: '{S}FM'
    clusters:
      thigh: ['{S}TH1', '{S}TH2', '{S}TH3', '{S}TH4']
      shank: ['{S}SK1', '{S}SK2', '{S}SK3', '{S}SK4']

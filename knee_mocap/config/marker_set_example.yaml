# A user-written marker set (knee angles FILE --marker-set this.yaml; load_recording(...,
# marker_set='this.yaml')).  Format: docs/mocap.md, "Marker sets"; the built-in sets in
# config/marker_sets.yaml have the same form.
#
# name/title: how knee angles reports it.  method: pig | midpoint | three_point (the
# joint-centre method: midpoint = knee and ankle centres halfway between the lateral and medial
# epicondyles / malleoli).  landmarks: landmark -> marker label; {S} is the side letter (L, R),
# a list gives alternatives (the first one found is used), {left: ..., right: ...} names each
# side.  Landmarks: ASI PSI SACR HJC HIP THI KNE KNM TIB ANK ANM HEE TOE (config/marker_sets.yaml,
# 'landmarks').  clusters (optional): technical markers per segment (thigh, shank, foot), from
# which a landmark that only the static trial has is rebuilt (--static FILE, CAST).
# A set that lacks a landmark its method needs is refused with one line naming it.
marker_set:
  name: example_lab
  title: example lab lower body (lateral and medial knee and ankle markers, thigh/shank plates)
  method: midpoint
  landmarks:
    ASI: '{S}_ASIS'
    PSI: '{S}_PSIS'
    KNE: ['{S}_LatKnee', '{S}_KneeLat']
    KNM: ['{S}_MedKnee', '{S}_KneeMed']
    ANK: '{S}_LatAnkle'
    ANM: '{S}_MedAnkle'
    HEE: {left: LeftHeel, right: RightHeel}
    TOE: {left: LeftToe, right: RightToe}
  clusters:
    thigh: ['{S}_Thigh1', '{S}_Thigh2', '{S}_Thigh3', '{S}_Thigh4']
    shank: ['{S}_Shank1', '{S}_Shank2', '{S}_Shank3', '{S}_Shank4']

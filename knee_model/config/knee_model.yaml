# Knee model parameters (knee_model.params.KneeParams) and model_node settings.
# SI units; femur frame (x anterior, y proximal, origin at the condyle-circle centre); tibia-frame
# points are in the tibia frame, equal to the femur frame at 0 deg flexion.  Flexion positive.
# Sources: thesis = the 2016 TUT master's thesis (docs/anchors.md, "The original study"),
# ANCHORS = docs/anchors.md, the design of the geometry: docs/model.md ("Geometry").
model_node:
  ros__parameters:
    # --- model_node (thin ROS shell) -----------------------------------------------------------
    mode: healthy                        # healthy | orthosis
    side: right                          # which thigh of /mocap/vicon/joint_states moves the femur
    integration_rate_hz: 1000.0          # internal RK4 rate (issue 2 section 4)
    publish_rate_hz: 250.0               # /knee/joint_states rate
    initial_flexion_rad: 0.0873          # 5 deg, start of the gait cycle (ANCHORS Schwartz 2008: 5.5 deg)
    thigh_filter_cutoff_hz: 8.0          # low-pass of the differentiated thigh acceleration
    thigh_stream_rate_hz: 100.0          # nominal mocap rate (Vicon recordings: 100 Hz)
    lockstep: false                      # one publish period per command from the first frame (fast replay)
    initial_flexion_min_rad: -0.17       # lockstep: clamp of the initial flexion taken from the first frame
    initial_flexion_max_rad: 2.09
    max_catch_up_periods: 50             # timer mode: most periods integrated per callback after a clock jump
    compile_plant: true                  # C build of the plant step, cached in ~/.cache/knee_model
    # --- reference subject ---------------------------------------------------------------------
    body_height_m: 1.626                 # Winter shank 0.246 H = thesis tibia 0.40 m
    body_mass_kg: 80.6                   # Winter shank 0.0465 M = thesis tibia 3.75 kg
    # --- femur ---------------------------------------------------------------------------------
    femur_length_m: 0.46                 # thesis 6.2
    condyle_radius_m: 0.030              # thesis 5.3 / 6.2: R = 30 mm
    # --- cruciate four-bar (designed, docs/model.md; ACL 28.8 mm, PCL 36.3 mm, ANCHORS ranges)
    acl_femur_x_m: -0.0102
    acl_femur_y_m: 0.0010
    acl_tibia_x_m: 0.0020
    acl_tibia_y_m: -0.0251
    pcl_femur_x_m: 0.0058
    pcl_femur_y_m: -0.0123
    pcl_tibia_x_m: -0.0261
    pcl_tibia_y_m: -0.0296
    # --- tibial plateau line: least-squares tangent to the condyle circle over -10..120 deg
    plateau_y_m: -0.02950
    plateau_posterior_slope_rad: 0.1460  # 8.4 deg posterior tibial slope (fitted)
    # --- extensor mechanism ----------------------------------------------------------------------
    tuberosity_x_m: 0.025
    tuberosity_y_m: -0.0600
    patellar_ligament_length_m: 0.050    # ANCHORS 45-55 mm
    patella_radius_m: 0.023              # thesis 6.2: r = 23 mm
    patella_ligament_angle_rad: 0.0
    trochlea_centre_x_m: 0.0            # trochlear circle (patella guide pivot): chosen for the moment-arm anchors
    trochlea_centre_y_m: 0.010
    trochlea_radius_m: 0.025
    quadriceps_origin_x_m: 0.035
    quadriceps_origin_y_m: 0.250
    # --- hamstrings (flexor that takes over when the set-point asks for flexion) ----------------
    hamstring_origin_x_m: -0.030
    hamstring_origin_y_m: 0.420
    hamstring_insertion_x_m: -0.025
    hamstring_insertion_y_m: -0.060
    # --- segment inertia -------------------------------------------------------------------------
    tibia_length_m: 0.40                 # thesis 6.2
    tibia_mass_kg: 3.75                  # thesis 6.2
    tibia_com_ratio: 0.433               # Winter Table 4.1
    tibia_gyration_ratio: 0.302          # Winter Table 4.1
    foot_mass_kg: 1.169                  # Winter 0.0145 M
    foot_com_anterior_m: 0.062           # Winter: COM at half foot length 0.152 H, ankle ~1/4 from heel
    foot_com_below_ankle_m: 0.032        # half the ankle height 0.039 H
    foot_gyration_m: 0.117               # Winter 0.475 x foot length
    patella_mass_kg: 0.31                # thesis 6.2 (patella + ligament)
    # --- passive end-range moment and damping (assumed; docs/model.md) ----------------------------
    passive_extension_limit_rad: -0.0873  # -5 deg
    passive_flexion_limit_rad: 2.094      # 120 deg
    passive_limit_moment_nm: 2.0
    passive_limit_width_rad: 0.05
    passive_damping_nm_s_rad: 0.2
    # --- muscle servos -----------------------------------------------------------------------------
    quadriceps_stiffness_n_m: 500000.0
    quadriceps_damping_n_s_m: 15000.0
    quadriceps_max_force_n: 6000.0
    # the patient: the fraction of quadriceps_max_force_n the muscle can give (1 healthy, 0.3 a
    # weak quadriceps; walking asks about 15 % of it in loading response, docs/model.md)
    quadriceps_strength: 1.0
    hamstring_max_force_n: 3000.0
    force_smoothing_n: 5.0
    quadriceps_max_speed_m_s: 0.5        # set-point rate limit: 400 deg/s swing x ~60 mm arm = 0.42 m/s (ANCHORS gait)

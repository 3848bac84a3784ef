# Motor catalogue for the orthosis fitting study (knee_bringup.fitting.design.load_motor_catalogue).
# SI units.  Each entry: peak and continuous torque at the motor shaft (N*m), maximum speed (rad/s),
# mass (kg, motor alone), rotor inertia (kg*m^2) and where the numbers come from.  The drive
# multiplies the motor torque by belt_ratio * 2*pi / screw_lead_m * ds/dtheta (knee_model.orthosis),
# so a motor's hinge torque depends on the design; the catalogue stays at the motor shaft.
# Published figures are those of docs/anchors.md ("Orthosis, interface and actuators");
# whatever is not there is marked "assumed".
motors:
  flat_70w:
    peak_torque_nm: 0.8              # project default motor (knee_model/config/orthosis.yaml), assumed class
    continuous_torque_nm: 0.2        # assumed (about 1/4 of peak for a flat brushless motor)
    max_speed_rad_s: 628.0           # 6000 rpm, as knee_model/config/orthosis.yaml
    mass_kg: 0.35                    # assumed
    rotor_inertia_kg_m2: 1.81e-5     # as knee_model/config/orthosis.yaml
    source: "project default drive of knee_model/config/orthosis.yaml (70 W flat brushless class; torque, speed, inertia assumed there); mass and continuous torque assumed"
  osl_class:
    peak_torque_nm: 3.49             # ANCHORS.md Open Source Leg knee: 145 N*m peak / 41.5:1
    continuous_torque_nm: 0.70       # ANCHORS.md Open Source Leg knee: 29 N*m continuous / 41.5:1
    max_speed_rad_s: 253.0           # ANCHORS.md Open Source Leg knee: 6.1 rad/s * 41.5
    mass_kg: 0.55                    # assumed
    rotor_inertia_kg_m2: 1.2e-4      # assumed (outrunner of that torque class)
    source: "ANCHORS.md actuator example: Open Source Leg knee, 41.5:1 (9:1 planetary x 4.61:1 belt), 29 N*m continuous, 145 N*m peak, 6.1 rad/s, referred to the motor shaft by dividing by 41.5; mass and inertia assumed"
  compact_40w:
    peak_torque_nm: 0.2              # sized: 0.2 * 0.9 * 2513 rad/m * 0.053 m/rad ~ 24 N*m at the hinge (default drive, 20-60 deg)
    continuous_torque_nm: 0.05       # assumed
    max_speed_rad_s: 840.0           # 8000 rpm, assumed
    mass_kg: 0.18                    # assumed
    rotor_inertia_kg_m2: 6.0e-6      # assumed
    source: "assumed lighter motor, sized so that with the default drive it gives about the 23.9-24 N*m joint peak of the backdrivable / quasi-direct-drive knee orthoses in ANCHORS.md"

# Parameters of knee_mocap mocap_node (ROS 2 YAML: node_name: ros__parameters:).
# The accel section holds the ADXL335 + Arduino ADC defaults (ADXL335 data sheet Rev. B typical
# values; thesis Table 4.4: +/-3 g, 300 mV/g at 3 V; see knee_mocap/accel.py and docs/accelerometers.md).
mocap_node:
  ros__parameters:
    input_file: ''              # '' = the bundled knee_mocap/data/PiG_Motion3_FF.c3d
    format: auto                # auto | c3d | csv | trc | mat | accel
    sides: [left, right]
    method: auto                # auto (the marker set's own) | pig | midpoint | three_point
    imu_source: virtual         # virtual (accelerometers simulated from the markers) | none
    imu_seed: 1                 # seed of the virtual accelerometer noise
    imu_cutoff_hz: 2.0          # low-pass of the accelerometer inclination
    imu_sensor_position_fraction: 0.8   # virtual sensors: 0 = distal joint centre, 1 = proximal
    imu_calibrate_still: false  # accelerometer logs: zero-g offsets from the first still period
    rate_factor: 1.0            # replay at real time x factor (ignored when fast)
    fast: false                 # as fast as possible, publishing /clock
    fast_rate_hz: 0.0           # pacing of fast mode, frames/s (0 = unlimited)
    loop: false
    wait_for_subscribers: 0     # start only when this many subscribers match /mocap/vicon/joint_states
    wait_for_node: ''           # and this node (the recorder) is matched on every replayed topic
    wait_for_node_timeout_s: 15.0   # for at most this long, then a warning
    publish_clock: false        # also publish /clock in real-time replay
    lockstep: false             # fast mode: each frame after the plant answered the previous one
    lockstep_topic: /knee/joint_states
    lockstep_timeout_s: 5.0     # wall time to wait for an answer, then go on (reported)
    serial_port: ''             # live accelerometers on a serial port (e.g. /dev/ttyACM0); '' = off
    serial_baud: 115200
    serial_sensors: [thigh, shank]
    accel:
      supply_v: 3.3
      sensitivity_v_per_g_at_3v: 0.3
      sensitivity_reference_supply_v: 3.0
      zero_g_fraction_of_supply: 0.5
      range_g: 3.0
      noise_density_xy_g_per_sqrt_hz: 0.00015
      noise_density_z_g_per_sqrt_hz: 0.0003
      bandwidth_hz: 50.0
      adc_bits: 10
      adc_reference_v: 3.3

# IMU-only dead reckoning of an EuRoC recording (mav0/imu0), written to DIR/trajectory.tum.
# Run:  fusionkit run configs/imu_only.yaml --input ../shared/data/euroc_v101_micro --output runs/imu_only
# Expect drift: a pure inertial position grows without bound (metres within a minute); the attitude
# (roll/pitch from the complementary filter) and the yaw drift are what this pipeline is good for.
name: imu_only                         # a name for reports and run.json
description: strapdown IMU dead reckoning with stationarity-driven zero-velocity updates
input:
  reader: euroc                        # the EuRoC ASL folder reader (mav0/...)
  params:
    truth_file: groundtruth_openvins/V1_01_easy.csv  # truth.tum for evaluation (never shown to nodes);
                                       # relative to the recording folder; remove for other recordings
  streams:
    imu: {type: imu, source: imu0}     # 200 Hz ADIS16448 samples, rad/s and m/s^2, IMU frame imu0
  frames: [imu0]                       # the recording's calibration must provide the imu0 frame
frames: []                             # base_link -> imu0 comes from the recording (imu0/sensor.yaml T_BS)
nodes:
  dr:
    plugin: imu_deadreckoning          # `fusionkit schema imu_deadreckoning` lists every parameter
    inputs: {imu: imu}                 # input port -> stream (an optional 'control' port takes resets)
    outputs: {pose: dr_pose, twist: dr_twist}  # poses with 6x6 covariance; world-frame velocities
    params:
      attitude_source: filter          # 'filter': gyro + accelerometer gravity direction; 'ins': the
                                       # samples' own orientation (EuRoC has none)
      init_static_samples: 800         # 4 s at 200 Hz averaged at the start to calibrate the biases
                                       # (the MAV's idling rotors shake the IMU; 100 samples are too few)
      init_timeout_s: 5.0              # calibrate anyway after this long without a still window, s
      still_accel_std_m_s2: 0.4        # stationarity: world-frame acceleration std over the window below
                                       # this, m/s^2 (rotor vibration on the ground reaches ~0.3)
      still_gyro_rad_s: 0.05           # stationarity: mean bias-corrected rate below this, rad/s (a MAV
                                       # never turns in place while still; a walker's default is 1.5)
      rebias_gyro_rad_s: 0.05          # re-estimate biases only on still windows slower than this, rad/s
      still_window: 40                 # samples in the stationarity window (0.2 s); also the look-ahead
      zupt: true                       # zero velocity while still
      rebias_while_still: true         # re-estimate gyro bias and accel bias along gravity while still
      tilt_time_constant_s: 10.0       # roll/pitch correction time constant in motion, s: a MAV's
                                       # accelerations average out over it (a turning walker's do not:
                                       # the default is 60 s)
      still_tilt_time_constant_s: 0.5  # the same while still, s
      gyro_noise_density: 1.6968e-4    # rad/s/sqrt(Hz), from imu0/sensor.yaml
      accel_noise_density: 2.0e-3      # m/s^2/sqrt(Hz), from imu0/sensor.yaml
      gyro_range_rad_s: 17.45          # ADIS16448 full scale +-1000 deg/s; readings at it are counted
      accel_range_m_s2: 176.5          # ADIS16448 full scale +-18 g
      batch_samples: 50                # samples integrated together: 0.25 s of latency
      output_decimation: 10            # one pose per 10 samples: 20 Hz
      world_frame: world               # poses are T_world_base_link, world z up, yaw 0 at the start
      body_frame: base_link            # the EuRoC body frame (= imu0 on this MAV)
output:
  trajectory: dr_pose                  # written to DIR/trajectory.tum as produced
scheduler:
  mode: offline                        # as fast as possible

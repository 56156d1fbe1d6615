# The 2016 study's scale experiment: truth poses, shrunk by an unknown scale and noised, stand in for a
# monocular tracker's unscaled poses; the filter must find the metric scale from the IMU.
# Run:  fusionkit run configs/vio_truth_scale.yaml --input ../shared/data/euroc_v101_micro --output runs/vio_truth_scale
# The scale the filter ended with is logged at the end ("end: scale ... visual units per m"); the
# truth is 0.37.  Measured figures (ours, not a target met): see the issue-8 closing note.
name: vio_truth_scale                  # a name for reports and run.json
description: EuRoC IMU + truth poses x 0.37 + 1 cm noise as unscaled visual poses (fusion_ekf)
input:
  reader: euroc                        # the EuRoC ASL folder reader (mav0/...)
  params:
    truth_file: groundtruth_openvins/V1_01_easy.csv  # OpenVINS' recomputed truth at the 20 Hz camera
                                       # times, relative to the recording folder
  streams:
    imu: {type: imu, source: imu0}     # 200 Hz ADIS16448 samples, rad/s and m/s^2, IMU frame imu0
    truth: {type: pose, source: truth, allow_truth: true}  # experiments only: nodes may see the truth
  frames: [imu0]                       # the recording's calibration must provide the imu0 frame
frames: []                             # base_link -> imu0 comes from the recording (imu0/sensor.yaml T_BS)
nodes:
  tracker:
    plugin: truth_scaled_pose          # truth poses -> a stand-in for a monocular tracker
    inputs: {truth: truth}             # input port -> stream
    outputs: {pose: vis_pose}          # poses in the stand-in map frame, visual units
    params:
      scale: 0.37                      # visual units per metre (what the filter must find)
      position_noise: 0.01             # white noise on the scaled positions, visual units (1 cm)
      rotation_noise_rad: 0.01         # white rotation noise per axis, rad
      every: 1                         # keep every truth pose (they are at 20 Hz already)
      seed: 0                          # the noise is repeatable
      map_frame: vmap_truth            # frame_id of the output poses
  fusion:
    plugin: fusion_ekf                 # `fusionkit schema fusion_ekf` lists every parameter
    inputs: {imu: imu, pose_vis: vis_pose}  # the IMU, and one visual-pose port (name starts with pose)
    outputs: {map: fused_map, odom: fused_odom}  # REP-105: map takes every update, odom never jumps
    params:
      filter: ekf                      # error-state EKF (Joseph update); ukf: filterpy sigma points
      gravity_m_s2: 9.81               # local gravity, m/s^2
      imu_average_samples: 10          # causal moving average over 10 samples (50 ms) against rotor
                                       # vibration (accel-norm std 0.3 m/s^2 on the ground, ~2 in flight)
      accel_noise_density: 0.02        # m/s^2/sqrt(Hz): inflated from the datasheet's 2e-3 (vibration)
      gyro_noise_density: 1.6968e-4    # rad/s/sqrt(Hz), imu0/sensor.yaml
      accel_random_walk: 3.0e-3        # m/s^3/sqrt(Hz), imu0/sensor.yaml
      gyro_random_walk: 1.9393e-5      # rad/s^2/sqrt(Hz), imu0/sensor.yaml
      scale_random_walk: 1.0e-4        # scale drift, (visual units per metre)/sqrt(s)
      max_visual_maps: 1               # one stand-in map (a real tracker's new maps take more)
      max_lag_s: 0.5                   # poses up to 0.5 s late are applied at their own time
      output_decimation: 10            # one odom and one map pose per 10 IMU samples: 20 Hz
      imu_frame: imu0                  # the IMU frame of the recording
      map_frame: map                   # frame_id of the map output
      odom_frame: odom                 # frame_id of the odom output
      body_frame: base_link            # child_frame_id of both outputs
      init:
        mode: static                   # the MAV stands still at the start
        static_samples: 200            # 1 s of samples: tilt from gravity, gyro bias from the mean rate
        position_std_m: 0.01           # initial position sigma, m
        velocity_std_m_s: 0.01         # initial velocity sigma, m/s
        tilt_std_rad: 0.01             # initial roll/pitch sigma, rad
        yaw_std_rad: 0.01              # initial yaw sigma, rad (defines the world's yaw)
        accel_bias_std_m_s2: 0.1       # initial accelerometer-bias sigma, m/s^2
        gyro_bias_std_rad_s: 0.001     # initial gyro-bias sigma, rad/s
        scale: 1.0                     # initial scale guess, visual units per metre (the truth is hidden)
        scale_std: 1.0                 # its sigma
        visual_still_window_s: 1.0     # tracker velocity fitted over 1 s below 3 sigma: the tracker is still
        visual_still_model: velocity   # then fuse that fitted velocity (visual units/s), not a metric zero
      zupt:
        enabled: true                  # IMU stillness detector (rarely fires here: rotor vibration)
        window: 40                     # samples in its window
        accel_std_m_s2: 0.05           # still if the accel-norm std is below, m/s^2
        gyro_rad_s: 0.02               # still if the mean bias-corrected rate is below, rad/s
        velocity_std_m_s: 0.01         # zero-velocity measurement sigma, m/s
        every: 10                      # one update per 10 still samples
      sources:
        pose_vis:                      # the input port above
          model: visual_pose           # a tracker pose in its own map, scaled by the scale state
          measures: [x, y, z, roll, pitch, yaw]  # fused dimensions, by name
          sensor_frame: base_link      # the poses are of the body (T_imu0_base_link from the recording)
          position_std_m: 0.01         # visual units
          rotation_std_rad: 0.03       # rad (the truth's own rotation noise is larger than 0.01)
          gate_probability: 0.999      # Mahalanobis gate, chi-square quantile
          max_consecutive_rejections: 20  # then one ungated update (the filter is more likely wrong)
          timeout_s: 1.0               # predict only after 1 s without poses
output:
  trajectory: fused_map                # written to DIR/trajectory.tum as produced
scheduler:
  mode: offline                        # as fast as possible

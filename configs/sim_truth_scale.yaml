# The 2016 study's scale experiment on the simulated helmet rig: its motion-capture poses, shrunk by an
# unknown scale and noised, stand in for a monocular tracker; the IMU (noise, biases, scale-factor
# errors as simulated) must give the metric scale.  Camera and LIDAR are switched off for speed:
#   fusionkit run configs/sim_truth_scale.yaml --output runs/sts \
#     --input "synthetic:room?pattern=square_cw&camera.enabled=false&lidar.enabled=false"
#   fusionkit eval --est runs/sts --align se3
# Patterns: square_cw, circle_in, linear, head_turns, ... (fusionkit.sim.patterns).
name: sim_truth_scale                  # a name for reports and run.json
description: simulated helmet IMU + mocap poses x 0.37 + 1 cm noise as unscaled visual poses (fusion_ekf)
input:
  reader: synthetic                    # the simulated helmet rig
  streams:
    imu: {type: imu}                   # 200 Hz IMU, frame imu0
    truth: {type: pose, source: mocap, allow_truth: true}  # 100 Hz motion capture of the vicon0 marker body
  frames: [imu0, vicon0]               # the rig's calibration provides both frames
frames: []                             # base_link -> imu0 / vicon0 come from the recording
nodes:
  tracker:
    plugin: truth_scaled_pose          # truth poses -> a stand-in for a monocular tracker
    inputs: {truth: truth}             # input port -> stream
    outputs: {pose: vis_pose}          # poses in the stand-in map frame, visual units
    params:
      scale: 0.37                      # visual units per metre (what the filter must find)
      position_noise: 0.01             # white noise on the scaled positions, visual units (1 cm)
      rotation_noise_rad: 0.01         # white rotation noise per axis, rad
      every: 5                         # keep one mocap pose in 5: 20 Hz, a camera's rate
      seed: 0                          # the noise is repeatable
      map_frame: vmap_truth            # frame_id of the output poses
  fusion:
    plugin: fusion_ekf                 # `fusionkit schema fusion_ekf` lists every parameter
    inputs: {imu: imu, pose_vis: vis_pose}  # the IMU, and one visual-pose port (name starts with pose)
    outputs: {map: fused_map, odom: fused_odom}  # REP-105: map takes every update, odom never jumps
    params:
      filter: ekf                      # error-state EKF (Joseph update); ukf: filterpy sigma points
      gravity_m_s2: 9.81               # local gravity, m/s^2
      imu_average_samples: 1           # no averaging: the simulated IMU has no vibration
      gyro_limit_rad_s: null           # saturation handling off: with the rig's 8.5 rad/s limit set here
                                       # the head_turns walk got worse (0.124 -> 0.157..0.212 m ATE)
      accel_noise_density: 2.0e-3      # m/s^2/sqrt(Hz), the simulated IMU's
      gyro_noise_density: 1.6968e-4    # rad/s/sqrt(Hz)
      accel_random_walk: 3.0e-3        # m/s^3/sqrt(Hz)
      gyro_random_walk: 1.9393e-5      # rad/s^2/sqrt(Hz)
      scale_random_walk: 1.0e-4        # scale drift, (visual units per metre)/sqrt(s)
      max_visual_maps: 1               # one stand-in map (a real tracker's new maps take more)
      max_lag_s: 0.5                   # poses up to 0.5 s late are applied at their own time
      output_decimation: 10            # one odom and one map pose per 10 IMU samples: 20 Hz
      imu_frame: imu0                  # the IMU frame of the recording
      map_frame: map                   # frame_id of the map output
      odom_frame: odom                 # frame_id of the odom output
      body_frame: base_link            # child_frame_id of both outputs
      init:
        mode: static                   # the wearer stands still at the start
        static_samples: 200            # 1 s of samples: tilt from gravity, gyro bias from the mean rate
        position_std_m: 0.01           # initial position sigma, m
        velocity_std_m_s: 0.01         # initial velocity sigma, m/s
        tilt_std_rad: 0.01             # initial roll/pitch sigma, rad
        yaw_std_rad: 0.01              # initial yaw sigma, rad (defines the world's yaw)
        accel_bias_std_m_s2: 0.1       # initial accelerometer-bias sigma, m/s^2
        gyro_bias_std_rad_s: 0.005     # initial gyro-bias sigma, rad/s (turn-on bias 0.005)
        scale: 1.0                     # initial scale guess, visual units per metre (the truth is hidden)
        scale_std: 1.0                 # its sigma
        visual_still_window_s: 1.0     # tracker velocity fitted over 1 s below 3 sigma: zero-velocity update
      zupt:
        enabled: true                  # IMU stillness detector
        window: 40                     # samples in its window
        accel_std_m_s2: 0.05           # still if the accel-norm std is below, m/s^2
        gyro_rad_s: 0.02               # still if the mean bias-corrected rate is below, rad/s
        velocity_std_m_s: 0.01         # zero-velocity measurement sigma, m/s
        every: 10                      # one update per 10 still samples
      sources:
        pose_vis:                      # the input port above
          model: visual_pose           # a tracker pose in its own map, scaled by the scale state
          measures: [x, y, z, roll, pitch, yaw]  # fused dimensions, by name
          sensor_frame: vicon0         # the poses are of the mocap marker body (T_imu0_vicon0)
          position_std_m: 0.01         # visual units
          rotation_std_rad: 0.01       # rad
          gate_probability: 0.999      # Mahalanobis gate, chi-square quantile
          max_consecutive_rejections: 20  # then one ungated update (the filter is more likely wrong)
          timeout_s: 1.0               # predict only after 1 s without poses
output:
  trajectory: fused_map                # written to DIR/trajectory.tum as produced
scheduler:
  mode: offline                        # as fast as possible

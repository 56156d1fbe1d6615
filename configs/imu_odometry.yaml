# IMU + wheel odometry of a ground robot, fused as robot_localization's own regression test fuses them
# (test_ekf_localization_node_bag2: the odometry's body velocities, the IMU's orientation, rates and
# accelerations), here on its Clearpath Jackal bag (test2.bag, 61 s, 50 Hz IMU and odometry).
# Run:  fusionkit run configs/imu_odometry.yaml --input ../shared/data/robot_localization_bags/test2.bag --output runs/imu_odometry
# robot_localization's stored end position is (1.0206, 3.4292, 0.7419) m, tolerance 0.1383 m
# (../shared/data/robot_localization_bags/SOURCE.md); the last line of DIR/trajectory.tum is ours.
# The IMU's rates and accelerations drive the strapdown prediction (fusion_ekf is IMU driven); its
# orientation and the wheel velocities are measurements.
name: imu_odometry                     # a name for reports and run.json
description: Jackal IMU (orientation as a measurement) + wheel-odometry body velocities (fusion_ekf)
input:
  reader: rosbag                       # ROS 1 bag read with rosbags
  params:
    topics:                            # stream name -> topic
      imu: /imu/data                   # sensor_msgs/Imu, 50 Hz, frame base_link, with an orientation
      wheels: /jackal_velocity_controller/odom  # nav_msgs/Odometry, 50 Hz; also gives 'wheels.twist'
    time_source: header                # record times are the header stamps
  streams:
    imu: {type: imu}                   # rad/s, m/s^2 and the IMU's own attitude (R_world_imu)
    wheel_twist: {type: twist, source: wheels.twist}  # body velocities of base_link, m/s and rad/s
  frames: []                           # the bag has no /tf_static; nothing is needed from it
frames: []                             # the IMU is in base_link itself (its messages say so)
nodes:
  fusion:
    plugin: fusion_ekf                 # `fusionkit schema fusion_ekf` lists every parameter
    inputs: {imu: imu, twist_wheels: wheel_twist}  # the IMU, and one velocity port (name starts with twist)
    outputs: {map: fused_map, odom: fused_odom}  # REP-105: map takes every update, odom never jumps
    params:
      filter: ekf                      # error-state EKF (Joseph update)
      gravity_m_s2: 9.81               # local gravity, m/s^2
      accel_noise_density: 0.05        # m/s^2/sqrt(Hz): a robot's vibrating chassis, not a datasheet figure
      gyro_noise_density: 0.005        # rad/s/sqrt(Hz)
      accel_random_walk: 0.01          # accelerometer-bias random walk, m/s^3/sqrt(Hz)
      gyro_random_walk: 1.0e-4         # gyro-bias random walk, rad/s^2/sqrt(Hz)
      max_visual_maps: 0               # no camera: no visual map blocks in the state
      max_lag_s: 0.2                   # records up to 0.2 s late are applied at their own time
      output_decimation: 5             # one pose per 5 IMU samples: 10 Hz
      imu_frame: base_link             # the IMU's frame (the state's body)
      map_frame: odom                  # frame_id of the map output: robot_localization's world_frame
      odom_frame: odom                 # frame_id of the odom output
      body_frame: base_link            # child_frame_id of both outputs
      imu_orientation:                 # the IMU's own attitude fused as a measurement (imu0: roll pitch yaw)
        measures: [roll, pitch, yaw]   # all three angles: the full rotation
        rotation_std_rad: 0.01         # rad; the messages claim 5e-4 (covariance 2.6e-7), which is tighter
                                       # than an AHRS heading is
        every: 1                       # every sample's orientation (50 Hz)
        gate_probability: 1            # no gate (robot_localization gates nothing by default)
        max_consecutive_rejections: 20 # then one ungated update
      init:
        mode: imu_orientation          # start at the first IMU attitude, the robot at the origin
        position_std_m: 0.001          # initial position sigma, m (the world origin is the start)
        velocity_std_m_s: 0.05         # initial velocity sigma, m/s (the robot stands at the start)
        tilt_std_rad: 0.01             # initial roll/pitch sigma, rad
        yaw_std_rad: 0.01              # initial yaw sigma, rad
        accel_bias_std_m_s2: 0.2       # initial accelerometer-bias sigma, m/s^2
        gyro_bias_std_rad_s: 0.01      # initial gyro-bias sigma, rad/s
      zupt:
        enabled: false                 # no zero-velocity updates: the wheel odometry says when it stands
      sources:
        twist_wheels:                  # the input port above
          model: velocity              # twist records, linear part
          measures: [vx, vy, vz]       # odom0: vx vy vz (a ground robot's non-holonomic constraint in vy vz)
          velocity_frame: body         # the twist is in base_link (nav_msgs/Odometry child frame)
          velocity_std_m_s: 0.05       # m/s, one sigma (the messages claim 0.03: covariance 1e-3)
          use_record_covariance: false # use velocity_std_m_s above
          gate_probability: 1          # no gate, as robot_localization (its rejection thresholds are off
                                       # by default); a 0.9999 gate drops 457 of 3060 and ends 0.47 m off
          max_consecutive_rejections: 20  # then one ungated update
          timeout_s: 0.5               # predict only after 0.5 s without odometry
output:
  trajectory: fused_map                # written to DIR/trajectory.tum as produced
scheduler:
  mode: offline                        # as fast as possible

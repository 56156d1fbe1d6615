# IMU + wheel odometry of a ground robot, fused as robot_localization's own regression test fuses them
# (test_ekf_localization_node_bag1: the odometry's body velocities, the IMU's orientation, rates and
# accelerations), here on its Clearpath Husky bag (test1.bag, 395 s in a parking lot, 30 Hz IMU mounted
# on its side, 10 Hz odometry).  configs/imu_odometry.yaml is the same for the Jackal bag (test2.bag);
# configs/imu_odometry_gps.yaml adds this bag's GPS.
# Run:  fusionkit run configs/imu_odometry_husky.yaml --input ../shared/data/robot_localization_bags/test1.bag --output runs/imu_odometry_husky
# robot_localization's stored end position is (-40.0454, -76.9988, -2.6974) m, tolerance 1.0452 m
# (../shared/data/robot_localization_bags/SOURCE.md); the last line of DIR/trajectory.tum is ours.
# That end point is where robot_localization's filter ended, not the truth: the IMU's heading drifts
# ("a slightly broken Microstrain 3DM-GX2"), and the GPS puts the robot back within 13 m of its start.
name: imu_odometry_husky               # a name for reports and run.json
description: Husky IMU (orientation as a measurement) + wheel-odometry body velocities (fusion_ekf)
input:
  reader: rosbag                       # ROS 1 bag read with rosbags
  params:
    topics:                            # stream name -> topic
      imu: /imu/data                   # sensor_msgs/Imu, 30 Hz, frame imu_link, with an orientation
      wheels: /husky_velocity_controller/odom  # nav_msgs/Odometry, 10 Hz; also gives 'wheels.twist'
    time_source: header                # record times are the header stamps
  streams:
    imu: {type: imu}                   # rad/s, m/s^2 and the IMU's own attitude (R_world_imu)
    wheel_twist: {type: twist, source: wheels.twist}  # body velocities of base_link, m/s and rad/s
  frames: []                           # the bag has no /tf_static; nothing is needed from it
frames:                                # static extrinsics, T_parent_child (the bag has no /tf)
  - parent: base_link                  # robot_localization's ROS 1 launch: static_transform_publisher
    child: imu_link                    # 0 -0.3 0.52 -pi/2 0 pi/2 (x y z yaw pitch roll): this one puts the
    translation_m: [0.0, -0.3, 0.52]   # IMU's measured gravity (+y of imu_link) on +z of base_link
    quat_xyzw: [0.5, -0.5, -0.5, 0.5]  # yaw -90 deg, roll +90 deg (ZYX)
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
      imu_frame: imu_link              # the IMU's frame (the state's body)
      output_frame: base_link          # outputs carry base_link's pose (robot_localization's base_link_frame)
      map_frame: odom                  # frame_id of the map output: robot_localization's world_frame
      odom_frame: odom                 # frame_id of the odom output
      body_frame: base_link            # child_frame_id of both outputs
      imu_orientation:                 # the IMU's own attitude fused as a measurement (imu0: roll pitch yaw)
        measures: [roll, pitch, yaw]   # all three angles: the full rotation
        rotation_std_rad: 0.035        # rad: the messages' own covariance (0.001225)
        every: 1                       # every sample's orientation (30 Hz)
        gate_probability: 1            # no gate (robot_localization gates nothing by default)
        max_consecutive_rejections: 20 # then one ungated update
      init:
        mode: imu_orientation          # start at the first IMU attitude, the robot at the origin
        position_std_m: 0.001          # initial position sigma, m (the world origin is the start)
        velocity_std_m_s: 0.5          # initial velocity sigma, m/s (the Husky is already rolling at 0.18 m/s)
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
          sensor_frame: base_link      # T_imu_link_base_link from the frames above (lever arm compensated)
          velocity_std_m_s: 0.05       # m/s, one sigma (the messages claim 0.03: covariance 1e-3)
          use_record_covariance: false # use velocity_std_m_s above
          gate_probability: 1          # no gate, as robot_localization (its rejection thresholds are off
                                       # by default); a 0.9999 gate drops 28 of 3952 here (ends 0.22 m off)
          max_consecutive_rejections: 20  # then one ungated update
          timeout_s: 0.5               # predict only after 0.5 s without odometry
output:
  trajectory: fused_map                # written to DIR/trajectory.tum as produced
scheduler:
  mode: offline                        # as fast as possible

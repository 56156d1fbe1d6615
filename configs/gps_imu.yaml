# IMU + GPS, no wheel odometry: robot_localization's Husky bag (test1.bag, 395 s in a parking lot; 30 Hz
# IMU mounted on its side, 2.5 Hz SBAS GPS fixes) through fusion_ekf, the GPS fused as ENU positions
# around the first fix.  (The KITTI IMU + GPS folder ../shared/data/kitti_imu_gps_gtsam has no reader:
# `fusionkit inspect` finds none, so tests/plugins/fusion/kitti_experiment.py feeds it record by record.)
# Run:  fusionkit run configs/gps_imu.yaml --input ../shared/data/robot_localization_bags/test1.bag --output runs/gps_imu
# The fused track against the GPS fixes (RMSE without and after alignment):
#   .venv/bin/python tests/plugins/fusion/rl_gps_experiment.py ../shared/data/robot_localization_bags/test1.bag configs/gps_imu.yaml
# configs/imu_odometry_gps.yaml is the same with the wheel odometry.  Between fixes the position is the
# IMU's alone; the IMU's own roll and pitch are fused (its yaw drifts away from the GPS track), the
# heading is found from the GPS track.
name: gps_imu                          # a name for reports and run.json
description: Husky IMU (roll and pitch as measurements) + GPS, no wheel odometry (fusion_ekf)
input:
  reader: rosbag                       # ROS 1 bag read with rosbags
  params:
    topics:                            # stream name -> topic
      imu: /imu/data                   # sensor_msgs/Imu, 30 Hz, frame imu_link, with an orientation
      gps: /fix                        # sensor_msgs/NavSatFix, 2.5 Hz, frame gps, with its covariance
    time_source: header                # record times are the header stamps
  streams:
    imu: {type: imu}                   # rad/s, m/s^2 and the IMU's own attitude (R_world_imu)
    gps: {type: gps}                   # WGS-84 fixes with an ENU covariance, m^2
  frames: []                           # the bag has no /tf_static; nothing is needed from it
frames:                                # static extrinsics, T_parent_child (the bag has no /tf)
  - parent: base_link                  # robot_localization's ROS 1 launch: static_transform_publisher
    child: imu_link                    # 0 -0.3 0.52 -pi/2 0 pi/2 (x y z yaw pitch roll): this one puts the
    translation_m: [0.0, -0.3, 0.52]   # IMU's measured gravity (+y of imu_link) on +z of base_link
    quat_xyzw: [0.5, -0.5, -0.5, 0.5]  # yaw -90 deg, roll +90 deg (ZYX)
nodes:
  fusion:
    plugin: fusion_ekf                 # `fusionkit schema fusion_ekf` lists every parameter
    inputs: {imu: imu, gps_fix: gps, gps_alt: gps}  # two GPS ports on one stream: east/north, up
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
      map_frame: map                   # frame_id of the map output: ENU metres around the first fix
      odom_frame: odom                 # frame_id of the odom output
      body_frame: base_link            # child_frame_id of both outputs
      imu_orientation:                 # the IMU's own attitude fused as a measurement (imu0: roll pitch yaw)
        measures: [roll, pitch]        # the tilt only: this IMU's yaw drifts away from the GPS track
        rotation_std_rad: 0.035        # rad: the messages' own covariance (0.001225)
        every: 1                       # every sample's orientation (30 Hz)
        gate_probability: 1            # no gate (robot_localization gates nothing by default)
        max_consecutive_rejections: 20 # then one ungated update
      init:
        mode: gps_track                # start once the GPS has moved min_track_m: position, velocity and
                                       # heading from the fixes (the Husky is rolling from the first second)
        gps_source: gps_fix            # the GPS port below
        before_track:                  # publish from the IMU until the GPS track gives the heading (no gap at
                                       # the start; the map output jumps once there, the odom output never)
          yaw_std_rad: 3.0             # yaw sigma until then, rad (unknown)
          position_std_m: 10.0         # position sigma until then, m
          velocity_std_m_s: 1.0        # velocity sigma at the start, m/s (the Husky may be rolling)
        static_samples: 10             # IMU samples averaged for the tilt of that start
        min_track_m: 2.0               # m between the two fixes: the heading about 3 s after the first fix
                                       # (8 m: 9.75 s, the same track); 1 m fix noise leaves the heading to
                                       # the filter; travel is along base_link x (output_frame)
        position_std_m: 1.0            # initial position sigma, m (one fix)
        velocity_std_m_s: 0.3          # initial velocity sigma, m/s
        tilt_std_rad: 0.02             # initial roll/pitch sigma, rad
        yaw_std_rad: 0.7               # initial yaw sigma, rad (heading of a 2 m GPS chord)
        accel_bias_std_m_s2: 0.2       # initial accelerometer-bias sigma, m/s^2
        gyro_bias_std_rad_s: 0.01      # initial gyro-bias sigma, rad/s
      zupt:
        enabled: false                 # no zero-velocity updates (not tuned for this robot's vibration)
      sources:
        gps_fix:                       # the GPS port above
          model: gps                   # GpsFix records -> ENU metres around the first fix
          measures: [x, y]             # east and north: the SBAS altitude wanders by 40 m in a flat lot
          sensor_frame: base_link      # the antenna (frame 'gps': its mount is not given) taken at base_link
          position_std_m: 1.5          # m, one sigma, for fixes without a covariance
          use_record_covariance: true  # the fixes' own ENU covariance (horizontal 0.64-2.89 m^2)
          gate_probability: 1          # no gate (robot_localization gates nothing by default): with a
                                       # 0.9999 gate 214 of 964 fixes are dropped and the track drifts 4 m RMS
          max_consecutive_rejections: 10  # then one ungated fix (the filter is more likely wrong)
          timeout_s: 2.0               # predict only after 2 s without fixes
        gps_alt:                       # the same fixes' altitude, on its own port with its own noise
          model: gps                   # GpsFix records -> ENU metres around the first fix
          measures: [z]                # up: it bounds the IMU's unstable vertical channel
          sensor_frame: base_link      # the antenna taken at base_link
          position_std_m: 10.0         # m: the SBAS altitude wanders by 40 m (the fixes claim 1.6-3.4 m)
          use_record_covariance: false # position_std_m above
          gate_probability: 1          # no gate
          max_consecutive_rejections: 10  # (no gate: never used)
          timeout_s: 2.0               # predict only after 2 s without fixes
output:
  trajectory: fused_map                # written to DIR/trajectory.tum as produced
scheduler:
  mode: offline                        # as fast as possible

# The main job: monocular camera + IMU on the simulated helmet rig, ORB tracker poses fused with the IMU
# so that the scale is metric.  Run (a simulated room walk, camera frames ray cast on the fly):
#   fusionkit run configs/helmet_vio.yaml --input "synthetic:room?pattern=square_cw" --output runs/helmet_vio
#   fusionkit eval --est runs/helmet_vio --align se3
# or on a recorded EuRoC folder (e.g. one written by `fusionkit simulate --pattern circle_in -o runs/sim/c`):
#   fusionkit run configs/helmet_vio.yaml --input runs/sim/c --output runs/helmet_vio_c
# Status: runs end to end; the figures measured so far are in the issue-8 closing note (the issue's
# 3 cm target is not met yet).
name: helmet_vio                       # a name for reports and run.json
description: ORB tracker + IMU through fusion_ekf (metric scale from the IMU) on the simulated helmet
input:
  reader: auto                         # from the input's shape: synthetic:room / synthetic:trail (the simulated
                                       # helmet rig, on the fly) or a EuRoC folder (mav0/imu0, mav0/cam0)
  streams:
    imu: {type: imu, source: [imu, imu0]}  # 200 Hz IMU, frame imu0: stream imu (simulated) or imu0 (EuRoC)
    cam0: {type: camera}               # 20 Hz 752x480 grey frames, frame cam0 (EuRoC cam0 calibration)
  frames: [imu0, cam0]                 # the recording's calibration provides both frames
frames: []                             # base_link -> imu0 and base_link -> cam0 come from the recording
nodes:
  tracker:
    plugin: orb_tracker                # monocular ORB SLAM front end, poses in its own map (no scale)
    inputs: {camera: cam0, control: tracker_prior}  # frames, and the fusion's prediction of the camera (feedback)
    outputs: {pose: orb_pose}          # T_map_cam0 with a status (ok / initializing / lost)
    params:
      camera:
        model: pinhole                 # radial-tangential distortion
        intrinsics: [458.654, 457.296, 367.215, 248.375]  # fx fy cx cy, pixels (EuRoC cam0)
        distortion: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]  # k1 k2 p1 p2
      n_features: 1000                 # ORB keypoints per frame
      mapping: inline                  # local mapping in the same thread, right after each keyframe (repeatable).
                                       # 'pipelined' (its own thread, results at fixed points; also repeatable;
                                       # free-core bound 1.29x real time against 0.67x inline on the 20 s benchmark
                                       # walk) loses track in the 7.5 s test walk's fast corner (24 of 150 frames,
                                       # fused poses 43 -> 24; measured before the weighted prior below), so it is
                                       # not the default yet (issue-8 note)
      keyframe_culling: true           # ORB-SLAM's 90 % redundancy rule; the helmet figures were measured with it
      world_frame: map                 # frame_id of the tracker's poses (map_1, map_2, ... after map resets)
      control_prior: true              # the fusion's camera pose in this map seeds the motion model (turns)
      prior_rotation_std_rad: null     # 1.0e-3: in fast turns the prior is also a weighted term of the pose
                                       # optimization, sigma of its frame-to-frame rotation (the gyro's, measured
                                       # against the truth in 3.4 rad/s corners: about 1 mrad per 50 ms frame);
                                       # off: on the 30 s walks it gave square_cw 0.310 m (0.470 off), head_turns
                                       # 0.169 m (0.253), circle_in 0.086 m (0.084) but linear 0.696 m (0.363),
                                       # and larger Sim(3) scale errors (issue-8 vi-turns note)
      prior_translation_std_frac: 0.05 # with it: sigma of its translation (the fused velocity, at the map's own
                                       # scale from before the turn), fraction of the step
      prior_min_turn_rad_s: 1.0        # only in turns faster than 1 rad/s (monocular translation is weak there)
      prior_keyframe_motion: true      # turn keyframes keep the chained prior as a local-BA relative-pose term
      camera_frame: cam0               # the reported pose is of cam0
  fusion:
    plugin: fusion_ekf                 # `fusionkit schema fusion_ekf` lists every parameter
    inputs: {imu: imu, pose_orb: orb_pose}  # the IMU, and the tracker on a pose* port
    outputs: {map: fused_map, odom: fused_odom, tracker_prior: tracker_prior}  # REP-105 map / odom; feedback
    params:
      filter: ekf                      # error-state EKF (Joseph update)
      accel_noise_density: 2.0e-3      # m/s^2/sqrt(Hz), the simulated IMU's
      gyro_noise_density: 1.6968e-4    # rad/s/sqrt(Hz)
      accel_random_walk: 3.0e-3        # m/s^3/sqrt(Hz)
      gyro_random_walk: 1.9393e-5      # rad/s^2/sqrt(Hz)
      scale_random_walk: 1.0e-3        # a monocular map's scale drifts: (visual units per metre)/sqrt(s)
      max_visual_maps: 3               # the tracker's first map and two more (then the oldest block is reused)
      per_map_scale: true              # each map its own scale block (a new map after a reset has its own unit)
      merge_returning_maps: retie      # poses back in an older map: tie it again at the estimate (no jump),
                                       # the newer map expressed by it, its block freed (correct / off)
      map_rescale: null                # whole-map scale corrections sent to the tracker (MapRescale on
                                       # tracker_prior), e.g. {settled_std_frac: 0.02, deadband_frac: 0.05,
                                       # min_interval_s: 5, min_poses: 20}; null: never (see the issue-8 note)
      tracker_prior_every: 1           # send the tracker its camera pose predicted in its map every IMU sample
      imu_frame: imu0                  # the IMU frame of the rig
      output_decimation: 10            # 20 Hz output
      gyro_limit_rad_s: 8.5            # the rig's gyro full scale: saturated samples get extra rotation noise
      init:
        mode: static                   # the wearer stands still at the start
        static_samples: 10             # 0.05 s: tilt from gravity, gyro bias from the mean rate (output from
                                       # then on; zero-velocity updates refine it while the wearer stands)
        scale: 1.0                     # initial scale guess, visual units per metre
        scale_std: 2.0                 # its sigma (a monocular map's unit is arbitrary)
        scale_baseline_m: 0.5          # a map starts while walking: first scale from 0.5 m of inertial motion
        scale_baseline_std_frac: 0.1   # sigma of that first scale, fraction
        accel_bias_std_m_s2: 0.1       # initial accelerometer-bias sigma, m/s^2 (turn-on bias 0.05)
        gyro_bias_std_rad_s: 0.005     # initial gyro-bias sigma, rad/s (turn-on bias 0.005)
      sources:
        pose_orb:                      # the input port above
          model: visual_pose           # tracker pose in its own map, through the scale and map states
          measures: [x, y, z, roll, pitch, yaw]  # fused dimensions, by name
          sensor_frame: cam0           # the poses are of cam0: T_imu0_cam0 from the recording
          position_std_m: 0.005        # metres (metric_noise), one sigma
          metric_noise: true           # ... turned into map units by the current scale estimate
          rotation_std_rad: 0.01       # rad
          skip_status: [lost, initializing]  # repeated poses while lost are not fused
          gate_probability: 0.999      # Mahalanobis gate
          timeout_s: 0.5               # predict only after 0.5 s without a tracked pose
          reanchor_rotation_rad: 0.5   # tie the map again after 0.5 rad of camera turn (its scale changes in turns)
          reanchor_keep_rotation: true # such a tie moves only the map's origin, its rotation stays (after
                                       # a saturated head turn the tracker's rotation corrects the filter's)
          turn_skip_rad_s: 1.0         # poses in turns faster than 1 rad/s are not fused (IMU only), tie after
          scale_turn_std: 0.05         # relative scale random walk per sqrt(rad) of camera turn
          reanchor_after_rejections: 5 # 5 gated-out poses in a row: tie again, scale found anew (a scale collapse)
          reanchor_scale_std_frac: 0.5 # scale sigma after that, fraction
output:
  trajectory: fused_map                # written to DIR/trajectory.tum as produced
scheduler:
  mode: offline                        # as fast as possible

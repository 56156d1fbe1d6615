# Hector-style 2D LIDAR SLAM on a CARMEN log: scan matching alone, no odometry.
# Run:  fusionkit run configs/lidar_hector.yaml --input ../shared/data/carmen_2d_laser/intel-corrected.log.gz \
#         --output runs/lidar_intel
# Writes DIR/trajectory.tum (z = 0, yaw-only orientation), DIR/truth.tum (the log's corrected poses,
# never shown to the matcher), DIR/trajectory_optimized.tum (THE RESULT, written at the end: the
# loop-closed graph's poses where its map contradicts itself less than the streamed poses' map does, else
# the streamed poses; see loop_result), DIR/trajectory_graph.tum (the graph's poses, chosen or not),
# DIR/map.pgm + DIR/map.yaml (ROS map_server pair), DIR/map.png, DIR/map_grid.npz + DIR/map_session.json
# (the grid through fusionkit's map store; rebuilt from the loop-closed poses when the graph was chosen),
# DIR/run.json (counter loop_result_graph or loop_result_streamed says which was chosen).
# For a ROS bag with sensor_msgs/LaserScan, replace the input section (tests/plugins/hector_lidar/
# test_rosbag_example.py does this):
#   input: {reader: rosbag, params: {topics: {laser: /scan}}, streams: {laser: {type: laser, source: laser}}}
name: lidar_hector                     # a name for reports and run.json
description: scan-to-map matching (Gauss-Newton, correlative seed) into a multi-resolution occupancy grid
input:
  reader: carmen                       # CARMEN .log or .log.gz (FLASER / ROBOTLASER1 / ODOM lines)
  params:
    flaser_fov_deg: 180.0              # FLASER scans span 180 deg, right (-90) to left (+90)
    no_return_m: 80.0                  # ranges >= 80 m are "no return" (the logs write 81.9 m), metres
    poses: auto                        # "corrected" in the file name: the poses are a reference (truth)
    timestamps: auto                   # index-timed when the log's times are unusable (CSAIL)
  streams:
    laser: {type: laser, source: laser}  # one LaserScan per FLASER line, frame 'laser'
  frames: [laser]                      # the reader provides base_link -> laser (PARAM robot_frontlaser_offset)
frames: []                             # nothing else: the laser extrinsic comes from the log
nodes:
  hector:
    plugin: hector_lidar               # `fusionkit schema hector_lidar` lists every parameter
    inputs: {laser: laser}             # optional ports: imu (attitude for levelling), prior (pose)
    outputs: {pose: lidar_pose}        # 2D pose with the Hessian covariance (x, y, yaw)
    params:
      resolution_m: 0.05               # finest cell, metres; levels double it (0.05, 0.1, 0.2)
      levels: 3                        # map levels, coarse to fine for Gauss-Newton
      coarse_stride: 1                 # every point on every level (180-beam scans are few already)
      map_update_distance_m: 0.1       # add a scan to the map after moving this far, metres
      map_update_angle_rad: 0.1        # ... or turning this much, radians
      max_range_m: 30.0                # beams longer than this are ignored, metres
      search: always                   # sparse logs (a scan per 0.7-1 m, 20-80 deg turns): always seed
                                       # Gauss-Newton with the correlative search
      search_window_m: 1.2             # +- translation searched around the prediction, metres
      search_window_rad: 1.4           # +- rotation searched (80 deg), radians
      search_step_rad: 0.02            # rotation step of the search, radians
      search_candidates: 4             # Gauss-Newton runs from the 4 best distinct seeds; best match wins
      search_motion_penalty: 0.1       # score (0..1) lost per metre / radian away from the prediction
      motion_model: mean_forward       # prediction: move on by the mean translation of the last
                                       # motion_window scans, no turn (sparse logs: the last single step
                                       # is often a turn in place, a bad guess for the next one)
      motion_window: 20                # scans averaged (Intel/CSAIL: 20 and 40 worked, 5 and 10 did not)
      attitude: "off"                  # (quoted: YAML reads a bare off as false) a wheeled robot: the scanner is level, no IMU in the log
      loop_closure: true               # a graph back end beside the streamed Hector poses: every scan
                                       # matched against the last 10 scans (the search_* window, penalty and
                                       # motion_window above), loops closed by correlative matching against
                                       # older scans, verified and optimised with a robust loss;
                                       # DIR/trajectory_optimized.tum at the end (trajectory.tum keeps the
                                       # poses as streamed); other loop_* keys: `fusionkit schema hector_lidar`
      loop_result: checked             # trajectory_optimized.tum: the graph only if its map conflicts less
                                       # (end points where visits further along the path saw free space,
                                       # none of them truth) than the streamed poses' map; graph: always it
      loop_odometry_information: hessian  # a step's translation information from its match's J^T J (weak
                                       # along a corridor; isotropic: loop_odometry_sigma_m both ways)
      loop_node_distance_m: 0.0        # every scan a graph node (no motion filter; for dense logs such as
                                       # Freiburg 079, 0.3 m makes the graph ~3x smaller and faster)
      write_map: true                  # map.pgm / map.yaml / map.png in the run directory
      map_frame: map                   # poses are T_map_base_link
      body_frame: base_link            # the robot's frame
      laser_frame: laser               # T_base_link_laser from the reader's frames
output:
  trajectory: lidar_pose               # written to DIR/trajectory.tum as produced

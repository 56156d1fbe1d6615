# Monocular visual odometry / SLAM: the ORB tracker alone on one camera of a recording, written to
# DIR/trajectory.tum as the poses are produced.
# Run:  fusionkit run configs/mono_vo.yaml --input RECORDING --output DIR
#   RECORDING: a EuRoC folder (mav0/cam0), a KITTI odometry sequence folder (image_0, calib.txt),
#   or a ROS bag whose images are stream cam0 (see `input` below).
# The camera's intrinsics and distortion come from the recording's calibration (EuRoC
# cam0/sensor.yaml, KITTI calib.txt P0, a bag's calibration files): camera.intrinsics stays null.
# The poses are camera-only (T_map_cam0), in the map's arbitrary scale (the first keyframe's median
# depth = 1 unit): compare with Sim3 alignment (`fusionkit eval --est DIR --align sim3`).  The tracking
# state of every pose is in DIR/trajectory_status.csv and run.json's counters (state_ok, state_lost).
name: mono_vo                          # a name for reports and run.json
description: monocular ORB visual SLAM (tracking + local mapping thread) on one camera of a recording
input:
  reader: auto                         # chosen from the input's shape: euroc (mav0/), kitti (calib.txt +
                                       # image_0), rosbag (.bag / ROS 2 folder).  For a bag, copy this file
                                       # and set reader: rosbag with params: {topics: {cam0: /your/image},
                                       # calibration: [camchain.yaml]} so that the camera is named cam0
  streams:
    cam0: {type: camera}               # the left / only camera's frames (8-bit grey), stream cam0
  frames: [cam0]                       # the recording's calibration provides the cam0 frame
frames: []                             # no extrinsics needed: the tracker reports the camera itself
nodes:
  orb:
    plugin: orb_tracker                # `fusionkit schema orb_tracker` lists every parameter
    inputs: {camera: cam0}             # input port -> stream (optional ports: prior (pose), prior_twist (twist))
    outputs: {pose: orb_pose}          # T_map_cam0 for every frame, with status
    params:
      camera:                          # calibration of the tracked camera
        model: pinhole                 # used only with intrinsics set here ('fisheye' = equidistant)
        intrinsics: null               # null: from the recording (fx, fy, cx, cy in pixels to override)
        distortion: []                 # used only with intrinsics set here (radtan: k1 k2 p1 p2 [k3])
      n_features: 1200                 # ORB keypoints per frame (KITTI's 1226x370 and EuRoC's 752x480)
      scale_factor: 1.2                # pyramid scale between levels
      n_levels: 8                      # pyramid levels
      fast_threshold: 20               # FAST corner threshold, grey levels
      min_fast_threshold: 7            # second pass on frames with under half the features, grey levels
      grid_cols: 16                    # bucketing grid: features spread over 16 x 8 cells
      grid_rows: 8                     # (rows of the bucketing grid)
      init_min_matches: 100            # matches to the reference frame needed to try initializing
      init_min_points: 80              # triangulated points needed to accept an initialization
      init_min_parallax_deg: 1.0       # median parallax needed, degrees (a still camera never initializes)
      init_baseline_m: null            # scale hook: metric distance between the first two keyframes, m
                                       # (null: the first keyframe's median depth = 1 map unit)
      init_max_frames: 30              # a reference frame is replaced after 30 frames without success
      min_tracked: 30                  # fewer inlier matches than this: the frame is lost
      search_radius_px: 15.0           # motion-model search window at octave 0, pixels
      local_radius_px: 4.0             # local-map search window at octave 0, pixels
      local_keyframes: 10              # covisible keyframes whose points are searched
      keyframe_ratio: 0.9              # new keyframe below 90 % of the reference keyframe's tracked points
      keyframe_max_frames: 10          # a new keyframe at the latest every 10 frames
      keyframe_min_frames: 0           # no minimum spacing (fast forward motion needs many)
      mapping: thread                  # local mapping + BA in a background thread ('inline': deterministic)
      mapping_max_lag_keyframes: 0     # a keyframe waits for the previous one to be mapped (offline runs);
                                       # >0 never waits (real time on a machine that keeps up)
      ba_window: 12                    # keyframes optimized by local bundle adjustment
      ba_iterations: 15                # Levenberg-Marquardt iterations per local BA
      triangulation_neighbours: 12     # covisible keyframes searched for new map points
      keyframe_culling: false          # drop keyframes whose points are 90 % seen by 3 others (ORB-SLAM's rule)
      keyframe_culling_ratio: 0.9      # (the redundancy fraction of that rule)
      vocabulary: null                 # bag-of-words vocabulary .npz (null: the one shipped with fusionkit)
      loop_closing: true               # place recognition, Sim3 check, Sim3 pose graph, in the back end
      loop_min_consistency: 3          # consecutive keyframes that must agree on a place before it is tried
      loop_min_matches: 40             # map-point matches a verified loop needs
      mode: slam                       # 'localization': track a loaded map (map_load) without changing it
      map_load: null                   # start from a saved map (.npz, format in orb_tracker/README.md)
      map_save: null                   # write the map here when the run ends (e.g. DIR/map.npz)
      recently_lost_frames: 10         # after a loss, first try the motion model carried over the lost frames
      relocalize: true                 # after a loss: bag-of-words candidates, then PnP RANSAC
      reset_after_lost_frames: 30      # lost this long with a map of <= 5 keyframes: start again
      reset_max_keyframes: 5           # (the largest map such a reset throws away, keyframes)
      prior_weight: full               # how a prior (if wired) shapes the motion model
      T_body_cam: null                 # prior given in the camera frame itself
      world_frame: map                 # frame_id of the poses
      camera_frame: cam0               # child_frame_id of the poses (the camera's optical frame)
output:
  trajectory: orb_pose                 # written to DIR/trajectory.tum as produced
scheduler:
  mode: offline                        # as fast as possible

# The ORB tracker alone on a monocular KITTI sequence, written to DIR/trajectory.tum.
# Run:  fusionkit run configs/orb_mono.yaml --input ../shared/data/kitti06_mono_51frames --output runs/orb_mono
# The poses are camera-only: in the map's arbitrary scale (the first keyframe's median depth = 1 unit),
# so compare with Sim3 alignment (fusionkit eval ... --align sim3).  Every pose carries the tracking
# state in run.json counters (state_ok, state_lost, ...) and in PoseEstimate.status.
name: orb_mono                         # a name for reports and run.json
description: monocular ORB visual SLAM (tracking + local mapping thread) on KITTI odometry images
input:
  reader: kitti                        # the KITTI odometry folder reader (image_0 or image_l, calib.txt)
  streams:
    cam0: {type: camera, source: cam0} # 8-bit grey frames of the left camera, 10 Hz
  frames: [cam0]                       # the recording provides the cam0 frame (calib.txt)
frames: []                             # no extrinsics needed: the tracker reports the camera itself
nodes:
  orb:
    plugin: orb_tracker                # `fusionkit schema orb_tracker` lists every parameter
    inputs: {camera: cam0}             # input port -> stream (optional ports: prior (pose), prior_twist (twist))
    outputs: {pose: orb_pose}          # T_map_cam0 for every frame, with status
    params:
      camera:                          # calibration (KITTI 06 calib.txt P0: rectified, no distortion)
        model: pinhole                 # pinhole + radial-tangential; 'fisheye' = equidistant
        intrinsics: [707.0912, 707.0912, 601.8873, 183.1104]  # fx, fy, cx, cy in pixels
        distortion: []                 # none: KITTI images are rectified (radtan: k1 k2 p1 p2 [k3])
      n_features: 1500                 # ORB keypoints per frame (1226x370 images)
      scale_factor: 1.2                # pyramid scale between levels
      n_levels: 8                      # pyramid levels
      fast_threshold: 20               # FAST corner threshold, grey levels
      min_fast_threshold: 7            # second pass on frames with under half the features, grey levels
      grid_cols: 16                    # bucketing grid: features spread over 16 x 8 cells
      grid_rows: 8
      init_min_matches: 100            # matches to the reference frame needed to try initializing
      init_min_points: 80              # triangulated points needed to accept an initialization
      init_min_parallax_deg: 1.0       # median parallax needed, degrees
      init_baseline_m: null            # scale hook: metric distance between the first two keyframes, m
                                       # (null: the first keyframe's median depth = 1 map unit)
      init_max_frames: 30              # a reference frame is replaced after 30 frames without success
      min_tracked: 30                  # fewer inlier matches than this: the frame is lost
      search_radius_px: 15.0           # motion-model search window at octave 0, pixels
      local_radius_px: 4.0             # local-map search window at octave 0, pixels
      local_keyframes: 10              # covisible keyframes whose points are searched
      keyframe_ratio: 0.9              # new keyframe below 90 % of the reference keyframe's tracked points
      keyframe_max_frames: 10          # a new keyframe at the latest every 10 frames
      keyframe_min_frames: 0           # no minimum spacing (KITTI's fast forward motion needs many)
      mapping: thread                  # local mapping + BA in a background thread ('inline': deterministic)
      mapping_max_lag_keyframes: 0     # a keyframe waits for the previous one to be mapped (offline runs);
                                       # >0 never waits (real time on a machine that keeps up)
      ba_window: 12                    # keyframes optimized by local bundle adjustment
      ba_iterations: 15                # Levenberg-Marquardt iterations per local BA
      triangulation_neighbours: 12     # covisible keyframes searched for new map points (wider baselines:
                                       # 6 let the scale collapse in fast turns of the room walk)
      keyframe_culling: false          # drop keyframes whose points are 90 % seen by 3 others (ORB-SLAM's rule);
                                       # off: with it the room walks' loop corrections came out worse
      keyframe_culling_ratio: 0.9
      vocabulary: null                 # bag-of-words vocabulary .npz (null: the one shipped with fusionkit)
      loop_closing: true               # place recognition, Sim3 check, Sim3 pose graph, in the back end
      loop_min_consistency: 3          # consecutive keyframes that must agree on a place before it is tried
      loop_min_matches: 40             # map-point matches a verified loop needs
      mode: slam                       # 'localization': track a loaded map (map_load) without changing it
      map_load: null                   # start from a saved map (.npz, format in orb_tracker/README.md)
      map_save: null                   # write the map here when the run ends (e.g. runs/orb_mono/map.npz)
      recently_lost_frames: 10         # after a loss, first try the motion model carried over the lost frames
      relocalize: true                 # after a loss: bag-of-words candidates, then PnP RANSAC
      reset_after_lost_frames: 30      # lost this long with a map of <= 5 keyframes: start again
      reset_max_keyframes: 5
      prior_weight: full               # how a prior (if wired) shapes the motion model
      T_body_cam: null                 # prior given in the camera frame itself
      world_frame: map                 # frame_id of the poses
      camera_frame: cam0               # child_frame_id of the poses (the optical frame of the left camera)
output:
  trajectory: orb_pose                 # written to DIR/trajectory.tum as produced
scheduler:
  mode: offline                        # as fast as possible

# IMU dead reckoning on the simulated helmet walk, showing every section of a pipeline file.
# Run:  fusionkit run configs/synthetic_walk_dr.yaml --input synthetic:walk --output runs/dr
name: synthetic_walk_dr              # a name for reports and run.json
description: strapdown IMU with zero-velocity updates, paced like a live sensor
input:
  reader: synthetic                  # reader plugin; 'auto' picks one from the input's shape
  params:                            # the reader's own schema (`fusionkit schema synthetic`)
    seconds: 20.0                    # length of the walk, s (a ?seconds=N query overrides it)
    imu_rate_hz: 200.0               # IMU rate, Hz
  streams:                           # pipeline stream name -> record type and recording stream
    imu: {type: imu, source: imu}    # 200 Hz ImuSample records from the recording's 'imu'
  frames: []                         # frame ids the recording's calibration must provide
frames:                              # static extrinsics T_parent_child (maps child points into parent)
  - parent: base_link                # REP-103 body: x forward, y left, z up
    child: imu                       # the IMU frame
    translation_m: [0.0, 0.0, 0.0]   # p_parent_child, metres
    quat_xyzw: [0.0, 0.0, 0.0, 1.0]  # R_parent_child, quaternion x y z w
nodes:                               # instance name -> plugin, wiring, parameters
  dr:
    plugin: imu_deadreckoning        # `fusionkit plugins` lists what is installed
    inputs: {imu: imu}               # input port -> stream
    outputs: {pose: dr_pose}         # output port -> stream
    params:                          # the plugin's schema (`fusionkit schema imu_deadreckoning`)
      init_static_samples: 100       # samples averaged while standing still to calibrate biases
      zupt: true                     # zero-velocity updates while the detector says still
      output_decimation: 10          # one pose per 10 IMU samples: 20 Hz
output:
  trajectory: dr_pose                # pose stream written to DIR/trajectory.tum as produced
scheduler:
  mode: offline                      # offline: as fast as possible; live: paced to the recording
  speed: 1.0                         # live pacing factor (2.0 = twice real time)
  reorder_window_ms: 50.0            # how far out of order a stream may arrive, ms
  max_lag_ms: 100.0                  # live: droppable records later than this are dropped, ms
  droppable: []                      # live: streams that may be dropped (camera frames)

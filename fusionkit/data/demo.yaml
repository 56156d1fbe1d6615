# The embedded default of `fusionkit demo`: a simulated helmet walk, dead-reckoned from the IMU.
name: demo_helmet_walk
description: IMU dead reckoning with zero-velocity updates on a simulated helmet walk
input:
  reader: synthetic            # synthetic:walk is generated on the fly
  streams:
    imu: {type: imu}           # 200 Hz helmet IMU
frames:
  - {parent: base_link, child: imu}   # the IMU is the body frame
nodes:
  dr:
    plugin: imu_deadreckoning
    inputs: {imu: imu}
    outputs: {pose: dr_pose}
    params:
      init_static_samples: 100 # 0.5 s of standing still calibrates the biases
      output_decimation: 10    # 20 Hz poses
output:
  trajectory: dr_pose

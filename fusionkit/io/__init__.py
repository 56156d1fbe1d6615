"""Readers and writers of the formats of this field (trajectories, recordings, calibration).

* :mod:`fusionkit.io.trajectory`: TUM / KITTI / EuRoC csv trajectories; ``read_trajectory`` and
  ``write_trajectory`` for every supported format by name (bags through :mod:`fusionkit.io.bagtraj`).
* :mod:`fusionkit.io.calibration`: EuRoC sensor.yaml, Kalibr camchain / imu YAML, URDF fixed joints ->
  ``CameraModel``, ``ImuNoise`` and extrinsics.
* :mod:`fusionkit.io.recording`: the bad-record policy and stream statistics every reader shares.
* :mod:`fusionkit.io.inspect`: what ``fusionkit inspect`` reports.
* :mod:`fusionkit.io.atomic`: atomic file replacement.

The recording readers themselves are plugins: ``fusionkit/plugins/{euroc,rosbag,kitti,csv_imu,carmen}``.
"""

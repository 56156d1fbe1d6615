"""The synthetic helmet rig: scenes, motion patterns and sensors with exact truth.

Quick start::

    from fusionkit.sim import simulate, write_euroc
    rec = simulate("room", "circle_in", seconds=20, seed=1)       # walk a 4.2 m circle facing in
    img = rec.image(0)                                              # ray-cast 752x480 grey frame
    T_world_cam = rec.T_world_cam(int(rec.camera_t_ns[0]))          # its exact pose
    rec.imu.t_ns, rec.imu.gyro_rad_s, rec.imu.accel_m_s2            # noisy IMU (and the truth)
    write_euroc(rec, "runs/sim_room")                               # EuRoC folder + truth.tum

Scenarios ``room`` (8 x 8 x 3 m, textured, furniture) and ``trail`` (trunks, uneven ground, GPS);
patterns in :data:`PATTERNS`; every setting in :class:`SimConfig` (``simulate(..., **{"imu.rate_hz": 400})``).
"""

from fusionkit.sim.config import SimConfig, sim_config
from fusionkit.sim.motion import GRAVITY_M_S2, Motion, helmet_walk
from fusionkit.sim.patterns import MODES, PATTERNS, make_motion
from fusionkit.sim.recording import STREAMS, Recording, helmet_extrinsics, simulate

__all__ = [
    "GRAVITY_M_S2",
    "MODES",
    "PATTERNS",
    "STREAMS",
    "Motion",
    "Recording",
    "SimConfig",
    "helmet_extrinsics",
    "helmet_walk",
    "make_motion",
    "sim_config",
    "simulate",
    "write_euroc",
]


def __getattr__(name: str) -> object:
    # the writers pull in cv2 and yaml; import them only when asked for
    if name == "write_euroc":
        from fusionkit.sim.euroc import write_euroc

        return write_euroc
    raise AttributeError(name)

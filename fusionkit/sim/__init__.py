"""The synthetic helmet rig: motion with exact truth and the sensors that observe it."""

from fusionkit.sim.motion import GRAVITY_M_S2, Motion, helmet_walk

__all__ = ["GRAVITY_M_S2", "Motion", "helmet_walk"]

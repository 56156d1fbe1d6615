"""fusionkit: metric 6-DoF pose from a camera, an IMU and friends, for helmets and HUDs.

The public API: records, frames, the pipeline loader and runner, the plugin manager and errors.
"""

from __future__ import annotations

__version__ = "0.1.0"

from fusionkit.core.config import PipelineConfig, load_pipeline
from fusionkit.core.frames import Sim3, TransformTree
from fusionkit.core.types import (
    CameraFrame,
    ControlMessage,
    GpsFix,
    ImuSample,
    LaserScan,
    MagneticFieldSample,
    PoseEstimate,
    Record,
    ResetCommand,
    StepEvent,
    TwistEstimate,
    VelocitySync,
)
from fusionkit.errors import ConfigError, FusionkitError, GraphError, InputError, PluginError
from fusionkit.hookspecs import hookimpl

__all__ = [
    "CameraFrame",
    "ConfigError",
    "ControlMessage",
    "FusionkitError",
    "GpsFix",
    "GraphError",
    "ImuSample",
    "InputError",
    "LaserScan",
    "MagneticFieldSample",
    "PipelineConfig",
    "PluginError",
    "PoseEstimate",
    "Record",
    "ResetCommand",
    "Sim3",
    "StepEvent",
    "TransformTree",
    "TwistEstimate",
    "VelocitySync",
    "__version__",
    "hookimpl",
    "load_pipeline",
]

"""Schema of the ``euroc`` reader (``input.params``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fusionkit.core.config import StrictModel


class EurocConfig(StrictModel):
    body_frame: str = Field("base_link", description="Frame id of the EuRoC body frame (every T_BS is "
                                                     "relative to it; the ground truth is its pose)")
    world_frame: str = Field("world", description="Frame id the ground truth is expressed in (Vicon/Leica world)")
    truth_file: str | None = Field(None, description="Ground truth to use instead of "
                                                     "mav0/state_groundtruth_estimate0/data.csv: an EuRoC csv "
                                                     "(t_ns, p_xyz m, q_wxyz) or TUM file (t s, p m, q_xyzw); "
                                                     "relative paths are relative to the recording folder")
    image_mode: Literal["unchanged", "grayscale", "color"] = Field(
        "grayscale", description="How cv2.imread decodes frames: as stored, 8-bit grey, or 8-bit BGR")
    prefetch_frames: int = Field(4, ge=0, le=64, description="Camera frames decoded ahead by a background "
                                                             "thread (cv2.imread releases the GIL, so decoding "
                                                             "overlaps tracking on another core); 0: each frame "
                                                             "is decoded when it is produced (count)")
    on_bad_record: Literal["skip", "error"] = Field(
        "skip", description="A NaN value, a time going backwards or a missing image file: skip the record "
                            "with a warning (counted), or stop with an error naming file and line")

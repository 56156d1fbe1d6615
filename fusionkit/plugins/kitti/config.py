"""Schema of the ``kitti`` reader (``input.params``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fusionkit.core.config import StrictModel


class KittiConfig(StrictModel):
    image_dir: str | None = Field(None, description="Folder of NNNNNN.png frames, relative to the sequence; "
                                                    "default: the first of image_0, image_l, image_2 found")
    times_file: str | None = Field(None, description="times.txt (seconds per frame), relative to the "
                                                     "sequence; default: times.txt there, else frames are "
                                                     "spaced 1/rate_hz apart")
    poses_file: str | None = Field(None, description="Ground-truth poses (12 numbers a line, camera 0 in the "
                                                     "first camera 0 frame, metres), relative to the sequence; "
                                                     "default: poses.txt there, if present")
    rate_hz: float = Field(10.0, gt=0, description="Frame rate used when there is no times file, Hz")
    camera_frame: str = Field("cam0", description="Frame id of the left camera (optical: x right, y down, "
                                                  "z forward)")
    world_frame: str = Field("world", description="Frame id of the ground truth's world (camera 0 at frame 0)")
    image_mode: Literal["unchanged", "grayscale", "color"] = Field(
        "grayscale", description="How cv2.imread decodes frames: as stored, 8-bit grey, or 8-bit BGR")
    on_bad_record: Literal["skip", "error"] = Field(
        "skip", description="A missing or unreadable frame: skip it with a warning (counted), or stop with "
                            "an error naming the file")

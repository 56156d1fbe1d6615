"""The ``hud_overlay`` node: fused poses (and optionally camera images) in, HUD updates out to files."""

from __future__ import annotations

from typing import ClassVar

from fusionkit.core.node import NodeContext
from fusionkit.core.types import CameraFrame, PoseEstimate, Record
from fusionkit.plugins.hud_overlay.config import HudOverlayConfig
from fusionkit.plugins.hud_overlay.session import HudSession


class HudOverlay:
    """Runs the HUD model on every pose (rate-limited); draws overlays on camera frames when asked."""

    plugin_name: ClassVar[str] = "hud_overlay"
    kind: ClassVar[str] = "sink"
    Config: ClassVar[type[HudOverlayConfig]] = HudOverlayConfig
    inputs: ClassVar[dict[str, str]] = {"pose": "pose", "camera": "camera"}
    optional_inputs: ClassVar[tuple[str, ...]] = ("camera",)
    outputs: ClassVar[dict[str, str]] = {}

    def __init__(self, name: str, config: HudOverlayConfig, ctx: NodeContext) -> None:
        self.ctx = ctx
        self.session = HudSession(config, ctx.tree, ctx.output_dir, ctx.counters)

    def process(self, port: str, record: Record) -> None:
        if port == "pose" and isinstance(record, PoseEstimate):
            with self.ctx.task("update"):
                self.session.on_pose(record)
        elif port == "camera" and isinstance(record, CameraFrame):
            with self.ctx.task("overlay"):
                self.session.on_camera(record)
        else:
            self.ctx.count("records_ignored")

    def close(self) -> None:
        self.session.close()

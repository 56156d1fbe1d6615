"""The ``hud_overlay`` sink: what a heads-up display shows for every fused pose (culling, budget,
level of detail, add / modify / delete differences), with review output."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.hud_overlay.node import HudOverlay


@hookimpl
def fusionkit_register_sinks() -> list[type]:
    return [HudOverlay]

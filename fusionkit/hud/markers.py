"""World content other than the map: targets, path points and robot positions, in any frame.

A marker list file is YAML or JSON::

    markers:
      - {id: exit, kind: target, frame: world, position_m: [12.0, 3.5, 1.2], priority: 10, label: EXIT}
      - {id: robot1, kind: robot, frame: robot1/base_link, position_m: [0, 0, 0.4], priority: 5}
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError

from fusionkit.core.config import StrictModel
from fusionkit.errors import InputError

__all__ = ["MARKER_KINDS", "Marker", "MarkerList", "load_markers"]

MarkerKind = Literal["target", "path", "robot", "label"]
MARKER_KINDS: tuple[str, ...] = ("target", "path", "robot", "label")


class Marker(StrictModel):
    """One marker: a point in frame ``frame`` that the HUD shows while it is in view."""

    id: str = Field(min_length=1, description="Stable id, unique in the list (the display keys on it)")
    kind: MarkerKind = Field("target", description="What the marker shows")
    frame: str = Field("world", min_length=1, description="Frame of the transform tree the position is in")
    position_m: tuple[float, float, float] = Field(description="Position in `frame`, metres")
    priority: int = Field(0, description="Higher priority wins the marker budget first (map voxels have 0)")
    size_m: float = Field(0.3, gt=0, description="Drawn size at the marker's distance, metres")
    label: str = Field("", description="Text shown beside the marker")


class MarkerList(StrictModel):
    markers: list[Marker] = Field(default_factory=list, description="The markers")


def load_markers(path: str | Path) -> list[Marker]:
    """Markers from a YAML or JSON file, with one-line errors naming the file and entry."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read marker list ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not a YAML/JSON marker list ({str(exc).splitlines()[0]})") from None
    if isinstance(data, list):
        data = {"markers": data}
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a mapping with 'markers: [...]', found {type(data).__name__}")
    try:
        markers = MarkerList.model_validate(data).markers
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        raise InputError(f"{path}: {where}: {err['msg']}") from None
    seen: set[str] = set()
    for i, m in enumerate(markers):
        if m.id in seen:
            raise InputError(f"{path}: markers.{i}.id: duplicate marker id {m.id!r}")
        seen.add(m.id)
    return markers

"""Review output of the HUD: the JSON stream of per-update differences, and overlay frames drawn over
camera images (a PNG sequence, or an MP4 through OpenCV)."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from fusionkit.hud.markers import MARKER_KINDS
from fusionkit.hud.model import KIND_VOXEL, HudModel, HudUpdate
from fusionkit.io.atomic import atomic_write_bytes

__all__ = ["DiffStreamWriter", "OverlayWriter", "diff_record", "draw_overlay"]


def _item(hud: HudModel, up: HudUpdate, k: int) -> dict[str, Any]:
    it = up.items
    kind = int(it.kind[k])
    rec: dict[str, Any] = {
        "id": hud.label(int(it.ids[k])),
        "kind": "voxel" if kind == KIND_VOXEL else MARKER_KINDS[kind - 1],
        "u_px": round(float(it.uv_px[k, 0]), 2),
        "v_px": round(float(it.uv_px[k, 1]), 2),
        "size_px": round(float(it.size_px[k]), 2),
        "range_m": round(float(it.range_m[k]), 3),
    }
    if kind == KIND_VOXEL:
        rec["depth"] = int(it.depth[k])
    else:
        m = hud.marker(int(it.ids[k]))
        if m is not None and m.label:
            rec["label"] = m.label
    return rec


def diff_record(hud: HudModel, up: HudUpdate) -> dict[str, Any]:
    """One line of the difference stream: what a display adds, moves and removes for this update.

    Added and modified items come in drawing order (priority, then distance), so a display that
    falls behind still gets the most important ones first.
    """
    pos = {int(i): k for k, i in enumerate(up.items.ids)}
    return {
        "t_ns": up.t_ns,
        "added": [_item(hud, up, k) for k in sorted(pos[int(i)] for i in up.diff.added)],
        "modified": [_item(hud, up, k) for k in sorted(pos[int(i)] for i in up.diff.modified)],
        "removed": [hud.label(int(i)) for i in up.diff.removed],
        "drawn": len(up.items),
        "stats": up.stats,
    }


class DiffStreamWriter:
    """Appends one JSON line per update and flushes it (like the trajectory, as produced)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] | None = open(self.path, "w", encoding="utf-8")  # noqa: SIM115
        self.count = 0

    def write(self, record: dict[str, Any]) -> None:
        if self._f is None:
            raise ValueError(f"{self.path}: writer is closed")
        self._f.write(json.dumps(record, separators=(",", ":")) + "\n")
        self._f.flush()
        self.count += 1

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


_KIND_BGR = {1: (0, 0, 255), 2: (255, 200, 0), 3: (0, 255, 255), 4: (255, 255, 255)}


def draw_overlay(image: NDArray[Any], hud: HudModel, up: HudUpdate, *, alpha: float = 0.45) -> NDArray[np.uint8]:
    """A BGR copy of ``image`` with the update drawn: voxels as squares (colour by octree depth),
    markers as circles with their labels."""
    import cv2

    img = image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    img = np.ascontiguousarray(img, dtype=np.uint8)
    layer = img.copy()
    it = up.items
    vox = np.flatnonzero(it.kind == KIND_VOXEL)
    if len(vox):
        depth = it.depth[vox].astype(int)
        hue = ((16 - depth) * 30) % 180  # finest depth red, coarser levels shift round the hue circle
        colors = cv2.cvtColor(np.stack([hue, np.full_like(hue, 255), np.full_like(hue, 230)], axis=1)
                              .astype(np.uint8)[None], cv2.COLOR_HSV2BGR)[0]
        for k, col in zip(vox[::-1].tolist(), colors[::-1].tolist(), strict=True):  # far first, near on top
            u, v = it.uv_px[k]
            h = max(1.0, it.size_px[k] / 2.0)
            cv2.rectangle(layer, (int(u - h), int(v - h)), (int(u + h), int(v + h)), tuple(col), -1)
    out = cv2.addWeighted(layer, alpha, img, 1.0 - alpha, 0.0)
    for k in np.flatnonzero(it.kind != KIND_VOXEL).tolist():
        u, v = (round(float(x)) for x in it.uv_px[k])
        col = _KIND_BGR.get(int(it.kind[k]), (255, 255, 255))
        r = int(max(4, min(40, it.size_px[k] / 2)))
        cv2.circle(out, (u, v), r, col, 2, cv2.LINE_AA)
        m = hud.marker(int(it.ids[k]))
        text = (m.label or m.id) if m is not None else ""
        cv2.putText(out, f"{text} {it.range_m[k]:.0f}m", (u + r + 3, v + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, col, 1,
                    cv2.LINE_AA)
    return np.asarray(out, dtype=np.uint8)


class OverlayWriter:
    """Overlay frames as ``<dir>/<t_ns>.png`` files (each atomic) or one MP4 (renamed into place on close)."""

    def __init__(self, path: str | Path, fmt: str, fps: float = 20.0) -> None:
        self.path = Path(path)
        self.fmt = fmt
        self.fps = fps
        self.count = 0
        self._video: Any = None
        self._tmp: Path | None = None

    def write(self, t_ns: int, frame: NDArray[np.uint8]) -> None:
        import cv2

        if self.fmt == "png":
            ok, buf = cv2.imencode(".png", frame)
            if ok:
                atomic_write_bytes(self.path / f"{t_ns:019d}.png", buf.tobytes())
                self.count += 1
            return
        if self._video is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = self.path.with_name(f".{self.path.name}.tmp.mp4")
            h, w = frame.shape[:2]
            self._video = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter.fourcc(*"mp4v"), self.fps, (w, h))
        self._video.write(frame)
        self.count += 1

    def close(self) -> None:
        if self._video is not None:
            self._video.release()
            self._video = None
            if self._tmp is not None and self._tmp.exists():
                os.replace(self._tmp, self.path)
        if self._tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._tmp)

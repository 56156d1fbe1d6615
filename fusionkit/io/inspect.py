"""What a recording holds, like ``rosbag info``: the engine behind ``fusionkit inspect``.

Every stream is read through its reader (so counts are what a pipeline would get, after skipped bad
records): type, count, mean rate, time span, largest gap, frame id, truth flag, and for camera streams
the image size; then the calibration the reader found (cameras, IMU noise, extrinsics).
"""

from __future__ import annotations

import contextlib
import heapq
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fusionkit.core.config import parse_pipeline
from fusionkit.core.types import CameraFrame
from fusionkit.errors import InputError
from fusionkit.io.recording import summarize_times

__all__ = ["inspect_recording"]


def _calibration_dict(cal: Any) -> dict[str, Any]:
    cams = {n: {"model": f"pinhole+{c.distortion_model}", "resolution": [c.width, c.height],
                "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "distortion": list(c.distortion),
                "rate_hz": c.rate_hz} for n, c in cal.cameras.items()}
    imus = {n: {"gyro_noise_density": i.gyro_noise_density, "gyro_random_walk": i.gyro_random_walk,
                "accel_noise_density": i.accel_noise_density, "accel_random_walk": i.accel_random_walk,
                "rate_hz": i.rate_hz} for n, i in cal.imus.items()}
    return {"cameras": cams, "imus": imus}


def inspect_recording(source: str, reader: str = "auto", params: Mapping[str, Any] | None = None,
                      registry: Any = None) -> dict[str, Any]:
    """Open ``source`` with ``reader`` (or the one whose probe accepts it) and describe every stream."""
    from fusionkit.plugin import make_registry
    from fusionkit.runner import open_reader

    if not source.startswith("synthetic:") and not Path(source).exists():
        raise InputError(f"{source}: no such file or folder")
    registry = registry if registry is not None else make_registry()
    cfg = parse_pipeline({"input": {"reader": reader, "params": dict(params or {})}}, source="<inspect>")
    rec = open_reader(source, cfg, registry)
    try:
        out: dict[str, Any] = {"source": source, "reader": type(rec).reader_name, "streams": {}}
        infos = dict(rec.streams())
        times: dict[str, list[int]] = {n: [] for n in infos}
        frame_ids: dict[str, str | None] = {n: i.frame_id for n, i in infos.items()}
        sizes: dict[str, list[int]] = {}
        # every stream is opened at once and read in time order (as the scheduler does), so a bag is read
        # in one pass and no stream's records pile up while another is read
        its = {n: iter(rec.iter_stream(n)) for n in infos}
        heap: list[tuple[int, int, str, Any]] = []
        order = {n: k for k, n in enumerate(infos)}

        def advance(name: str) -> None:
            r = next(its[name], None)
            if r is not None:
                heapq.heappush(heap, (r.t_ns, order[name], name, r))

        for name in infos:
            advance(name)
        while heap:
            _, _, name, r = heapq.heappop(heap)
            times[name].append(r.t_ns)
            if frame_ids[name] is None:
                frame_ids[name] = getattr(r, "frame_id", None)
            if name not in sizes and isinstance(r, CameraFrame):
                sizes[name] = [int(r.image.shape[1]), int(r.image.shape[0])] + (
                    [int(r.image.shape[2])] if r.image.ndim == 3 else [])
            advance(name)
        for name, info in infos.items():
            entry = {"type": info.type_name, "truth": info.is_truth, "frame_id": frame_ids[name],
                     "description": info.description,
                     **summarize_times(np.asarray(times[name], dtype=np.int64)).as_dict()}
            if name in sizes:
                entry["image_size"] = sizes[name]
            out["streams"][name] = entry
        span = [s for s in out["streams"].values() if s["count"]]
        if span:
            out["t0_ns"] = min(s["t0_ns"] for s in span)
            out["t1_ns"] = max(s["t1_ns"] for s in span)
        out["skipped"] = dict(getattr(rec, "skipped", {}) or {})
        out["extrinsics"] = [{"parent": p, "child": c, "translation_m": np.asarray(T)[:3, 3].tolist()}
                             for p, c, T in rec.frames()]
        cal_fn = getattr(rec, "calibration", None)
        if callable(cal_fn):
            out["calibration"] = _calibration_dict(cal_fn())
        unsupported = getattr(rec, "unsupported", None)
        if unsupported:
            out["unsupported_topics"] = dict(unsupported)
        other = getattr(rec, "other_topics", None)
        if other:
            out["other_topics"] = {t: {"type": mt, "count": n} for t, (mt, n) in other.items()}
        return out
    finally:
        with contextlib.suppress(Exception):
            rec.close()

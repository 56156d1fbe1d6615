"""Map storage for ``orb_tracker``: save and load a map (format ``fusionkit-orb-map``, version 1).

A map file is one NumPy ``.npz`` archive (compressed) written atomically.  Its ``header`` entry is a
JSON string::

    {"format": "fusionkit-orb-map", "version": 1,
     "camera": {"model": ..., "intrinsics": [fx, fy, cx, cy], "distortion": [...]},
     "features": {"n_features": ..., "scale_factor": ..., "n_levels": ...},
     "units": "map", "n_keyframes": K, "n_points": M, "n_observations": E, "n_keypoints": F}

The other entries are arrays (``K`` keyframes, ``F`` keypoints of all keyframes in keyframe order,
``M`` map points, ``E`` observations, ``C`` covisibility links); poses are ``T_c_w`` (world -> camera)
in map units (metres only when the map was made metric by ``init_baseline_m`` or a rescale):

==================  ============  ==========================================================
entry               shape, dtype  meaning
==================  ============  ==========================================================
kf_id               (K,) int64    keyframe id (unique)
kf_t_ns             (K,) int64    time stamp of the keyframe's image, ns
kf_T_c_w            (K,4,4) f64   pose of the keyframe's camera
kf_offset           (K+1,) int64  keypoints of keyframe k are rows kf_offset[k]:kf_offset[k+1]
kp_px, kp_un        (F,2) f64     raw and undistorted (ideal pinhole) pixel positions
kp_octave           (F,) int32    pyramid level
kp_response         (F,) f32      corner response
kp_angle            (F,) f32      orientation, degrees
kp_desc             (F,32) uint8  ORB descriptor (256 bits)
kp_point            (F,) int64    map point of the keypoint (row of pt_*), -1: none
pt_pos              (M,3) f64     position in the world (map units)
pt_desc             (M,32) uint8  representative descriptor
pt_visible          (M,) int64    frames the point was predicted visible in
pt_found            (M,) int64    frames it was matched in
pt_first_kf         (M,) int64    id of the keyframe that created it
pt_ref_dist         (M,) f64      distance from which it was first seen (map units)
pt_ref_octave       (M,) int64    octave of the keypoint that created it
obs_point           (E,) int64    observation e: point obs_point[e] is seen by keyframe
obs_kf              (E,) int64    obs_kf[e] (an id) at its keypoint obs_kp[e]
obs_kp              (E,) int64    (index within that keyframe's keypoints)
covis_a, covis_b    (C,) int64    covisible keyframe ids (a < b)
covis_w             (C,) int64    points they share
==================  ============  ==========================================================

Only good keyframes (not culled) and valid points are written; the point rows are renumbered.  Bag-of-
words vectors are not stored: they are recomputed from the keypoint descriptors on loading with the
tracker's vocabulary.  A newer or unknown format is refused with an :class:`~fusionkit.errors.InputError`
naming the file and the entry.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from fusionkit.errors import InputError
from fusionkit.io.atomic import atomic_open
from fusionkit.plugins.orb_tracker.features import Features
from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap

__all__ = ["FORMAT", "VERSION", "load_map", "read_header", "save_map"]

FORMAT = "fusionkit-orb-map"
VERSION = 1

_ARRAYS = ("kf_id", "kf_t_ns", "kf_T_c_w", "kf_offset", "kp_px", "kp_un", "kp_octave", "kp_response", "kp_angle",
           "kp_desc", "kp_point", "pt_pos", "pt_desc", "pt_visible", "pt_found", "pt_first_kf", "pt_ref_dist",
           "pt_ref_octave", "obs_point", "obs_kf", "obs_kp", "covis_a", "covis_b", "covis_w")


def save_map(smap: SlamMap, path: str | Path, *, camera: dict[str, Any] | None = None,
             features: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write the map to ``path`` (atomically); returns the header written."""
    with smap.lock:
        kfs = sorted(smap.good_keyframes(), key=lambda k: k.id)
        valid = np.flatnonzero(smap.valid[: smap.n])
        row = np.full(smap.n, -1, dtype=np.int64)
        row[valid] = np.arange(len(valid))
        offsets = np.zeros(len(kfs) + 1, dtype=np.int64)
        offsets[1:] = np.cumsum([len(k.feats) for k in kfs])
        kf_ids = {k.id for k in kfs}

        def cat(get: Any, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
            parts = [np.asarray(get(k), dtype=dtype).reshape(-1, *shape) for k in kfs]
            return np.concatenate(parts) if parts else np.zeros((0, *shape), dtype)

        kp_point = cat(lambda k: np.where(k.point_ids >= 0, row[np.maximum(k.point_ids, 0)], -1), (), np.int64)
        obs_point: list[int] = []
        obs_kf: list[int] = []
        obs_kp: list[int] = []
        for pid in valid.tolist():
            for kid, i in smap.obs[pid].items():
                if kid in kf_ids:
                    obs_point.append(int(row[pid]))
                    obs_kf.append(kid)
                    obs_kp.append(i)
        covis = sorted({(min(k.id, o), max(k.id, o), w) for k in kfs for o, w in k.covis.items() if o in kf_ids})
        arrays: dict[str, np.ndarray] = {
            "kf_id": np.array([k.id for k in kfs], dtype=np.int64),
            "kf_t_ns": np.array([k.t_ns for k in kfs], dtype=np.int64),
            "kf_T_c_w": np.stack([k.T_c_w for k in kfs]) if kfs else np.zeros((0, 4, 4)),
            "kf_offset": offsets,
            "kp_px": cat(lambda k: k.feats.px, (2,), np.float64),
            "kp_un": cat(lambda k: k.feats.un, (2,), np.float64),
            "kp_octave": cat(lambda k: k.feats.octave, (), np.int32),
            "kp_response": cat(lambda k: k.feats.response, (), np.float32),
            "kp_angle": cat(lambda k: k.feats.angle if k.feats.angle is not None else np.zeros(len(k.feats)), (),
                            np.float32),
            "kp_desc": cat(lambda k: k.feats.desc, (32,), np.uint8),
            "kp_point": kp_point,
            "pt_pos": smap.pos[valid].copy(),
            "pt_desc": smap.desc[valid].copy(),
            "pt_visible": smap.visible[valid].copy(),
            "pt_found": smap.found[valid].copy(),
            "pt_first_kf": smap.first_kf[valid].copy(),
            "pt_ref_dist": smap.ref_dist[valid].copy(),
            "pt_ref_octave": smap.ref_octave[valid].copy(),
            "obs_point": np.asarray(obs_point, dtype=np.int64),
            "obs_kf": np.asarray(obs_kf, dtype=np.int64),
            "obs_kp": np.asarray(obs_kp, dtype=np.int64),
            "covis_a": np.asarray([c[0] for c in covis], dtype=np.int64),
            "covis_b": np.asarray([c[1] for c in covis], dtype=np.int64),
            "covis_w": np.asarray([c[2] for c in covis], dtype=np.int64),
        }
    header = {"format": FORMAT, "version": VERSION, "camera": camera, "features": features, "units": "map",
              "n_keyframes": len(kfs), "n_points": len(valid), "n_observations": len(obs_point),
              "n_keypoints": int(offsets[-1])}
    with atomic_open(path, "wb") as f:
        np.savez_compressed(f, header=np.array(json.dumps(header)), **arrays)  # type: ignore[arg-type]
    return header


def read_header(path: str | Path) -> dict[str, Any]:
    """The JSON header of a map file (format and version checked)."""
    header, _ = _read(path, arrays=False)
    return header


def _read(path: str | Path, *, arrays: bool) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: map file not found")
    try:
        with np.load(p, allow_pickle=False) as z:
            if "header" not in z.files:
                raise InputError(f"{p}: not an orb_tracker map (no 'header' entry)")
            header = json.loads(str(z["header"]))
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                fmt = header.get("format") if isinstance(header, dict) else None
                raise InputError(f"{p}: header.format is {fmt!r}, expected {FORMAT!r}")
            if header.get("version") != VERSION:
                raise InputError(f"{p}: header.version is {header.get('version')!r}; this fusionkit reads "
                                 f"version {VERSION}")
            out: dict[str, np.ndarray] = {}
            if arrays:
                missing = [k for k in _ARRAYS if k not in z.files]
                if missing:
                    raise InputError(f"{p}: map entries missing: {', '.join(missing)}")
                out = {k: z[k] for k in _ARRAYS}
    except (OSError, ValueError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: not a readable orb_tracker map ({exc})") from exc
    return header, out


def load_map(path: str | Path) -> tuple[SlamMap, dict[str, Any]]:
    """Read a map file; returns the map and the header."""
    header, a = _read(path, arrays=True)
    p = Path(path)
    K = len(a["kf_id"])
    F = int(a["kf_offset"][-1]) if len(a["kf_offset"]) else 0
    M = len(a["pt_pos"])

    def check(ok: bool, what: str) -> None:
        if not ok:
            raise InputError(f"{p}: inconsistent map: {what}")

    check(a["kf_T_c_w"].shape == (K, 4, 4) and len(a["kf_t_ns"]) == K and len(a["kf_offset"]) == K + 1,
          "kf_* entries disagree on the number of keyframes")
    check(all(len(a[k]) == F for k in ("kp_px", "kp_un", "kp_octave", "kp_response", "kp_angle", "kp_desc",
                                       "kp_point")), f"kp_* entries must have kf_offset[-1] = {F} rows")
    check(a["kp_desc"].shape[1:] == (32,) and a["pt_desc"].shape[1:] == (32,), "descriptors must be 32 bytes")
    check(all(len(a[k]) == M for k in ("pt_desc", "pt_visible", "pt_found", "pt_first_kf", "pt_ref_dist",
                                       "pt_ref_octave")), f"pt_* entries must have {M} rows")
    check(bool(np.all(a["kp_point"] < M)), "kp_point refers to a point past pt_pos")
    check(len(a["obs_point"]) == len(a["obs_kf"]) == len(a["obs_kp"]), "obs_* entries differ in length")
    smap = SlamMap(capacity=max(M, 16))
    off = a["kf_offset"]
    by_id: dict[int, Keyframe] = {}
    for k in range(K):
        s, e = int(off[k]), int(off[k + 1])
        feats = Features(a["kp_px"][s:e].astype(np.float64), a["kp_un"][s:e].astype(np.float64),
                         a["kp_octave"][s:e].astype(np.int32), a["kp_response"][s:e].astype(np.float32),
                         np.ascontiguousarray(a["kp_desc"][s:e], dtype=np.uint8),
                         a["kp_angle"][s:e].astype(np.float32))
        kf = Keyframe(int(a["kf_id"][k]), int(a["kf_t_ns"][k]), a["kf_T_c_w"][k].astype(np.float64), feats,
                      a["kp_point"][s:e].astype(np.int64).copy())
        by_id[kf.id] = kf
        smap.keyframes[kf.id] = kf
    check(len(by_id) == K, "kf_id has duplicates")
    smap._next_kf = max(by_id) + 1 if by_id else 0
    smap._grow(M)
    smap.n = M
    smap.pos[:M] = a["pt_pos"]
    smap.desc[:M] = a["pt_desc"]
    smap.valid[:M] = True
    smap.visible[:M] = a["pt_visible"]
    smap.found[:M] = a["pt_found"]
    smap.first_kf[:M] = a["pt_first_kf"]
    smap.ref_dist[:M] = a["pt_ref_dist"]
    smap.ref_octave[:M] = a["pt_ref_octave"]
    smap.obs = [{} for _ in range(M)]
    for pt, kid, kp in zip(a["obs_point"].tolist(), a["obs_kf"].tolist(), a["obs_kp"].tolist(), strict=True):
        owner = by_id.get(kid)
        check(owner is not None and 0 <= pt < M and 0 <= kp < len(owner.feats),
              f"observation ({pt}, {kid}, {kp}) names no keyframe keypoint")
        smap.obs[pt][kid] = kp
    for ka, kb, w in zip(a["covis_a"].tolist(), a["covis_b"].tolist(), a["covis_w"].tolist(), strict=True):
        if ka in by_id and kb in by_id:
            by_id[ka].covis[kb] = w
            by_id[kb].covis[ka] = w
    return smap, header

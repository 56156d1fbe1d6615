"""KITTI odometry sequences: ``image_0/NNNNNN.png`` (or ``image_l``, ``image_2``), ``calib.txt``,
``times.txt`` and ground-truth poses.

Streams:

* ``cam0`` (``camera``): one ``CameraFrame`` per frame index from 0 to the last image found; frame k
  is at ``times[k]`` seconds (or ``k / rate_hz`` without a times file); images are decoded with
  ``cv2.imread`` only when the record is produced;
* ``truth`` (``pose``, truth), where a poses file is found: the pose of camera 0 at frame k in the frame
  of camera 0 at frame 0 (KITTI's OXTS RTK GPS/INS ground truth).

Calibration (``calib.txt``, lines ``P0: ...`` or unlabelled): ``P0`` gives the rectified pinhole
intrinsics of ``cam0`` (no distortion: KITTI images are rectified); ``P1`` the right camera ``cam1``
and its baseline (``T_cam0_cam1`` translates by ``-P1[0,3] / fx`` along x); ``Tr`` (velodyne to camera 0)
where present.

Bad input: unreadable calib/times/poses files, a row with the wrong number of values, or fewer times
or poses than frames are an ``InputError`` naming the file and line.  A frame whose image is missing
(a gap in the numbering) or cannot be decoded is skipped with a warning and counted (``on_bad_record:
skip``, the default), or is an ``InputError`` naming the file (``error``).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.frames import se3
from fusionkit.core.node import StreamInfo
from fusionkit.core.types import CameraFrame, PoseEstimate, Record
from fusionkit.errors import InputError
from fusionkit.io.calibration import Calibration, CameraModel
from fusionkit.io.recording import RecordGuard
from fusionkit.io.trajectory import Trajectory, read_kitti, read_kitti_times
from fusionkit.plugins.kitti.config import KittiConfig

log = logging.getLogger(__name__)

_IMAGE_DIRS = ("image_0", "image_l", "image_2")
_FRAME_RE = re.compile(r"^(\d+)\.(png|jpg|jpeg)$", re.IGNORECASE)


def read_kitti_calib(path: Path) -> dict[str, NDArray[np.float64]]:
    """``calib.txt``: named (``P0: ...``) or unlabelled 3x4 matrices; unlabelled lines are P0, P1, ..."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    out: dict[str, NDArray[np.float64]] = {}
    unnamed = 0
    for lineno, line in enumerate(lines, 1):
        s = line.strip()
        if not s:
            continue
        name, sep, rest = s.partition(":")
        if not sep:
            name, rest = f"P{unnamed}", s
            unnamed += 1
        try:
            vals = [float(v) for v in rest.split()]
        except ValueError:
            raise InputError(f"{path}:{lineno}: expected numbers, got {s[:60]!r}") from None
        if len(vals) != 12:
            if name.strip().startswith(("P", "Tr")):
                raise InputError(f"{path}:{lineno}: {name.strip()}: expected 12 numbers (3x4), got {len(vals)}")
            continue  # other KITTI calib entries (R0_rect, S_0x, ...) are not used here
        out[name.strip()] = np.array(vals).reshape(3, 4)
    if "P0" not in out:
        raise InputError(f"{path}: no P0 projection matrix (expected 'P0: 12 numbers' or an unlabelled line)")
    return out


def _find(root: Path, given: str | None, default: str, what: str) -> Path | None:
    if given is not None:
        p = Path(given) if Path(given).is_absolute() else root / given
        if not p.exists():
            raise InputError(f"{root}: input.params.{what} {given!r}: no such file or folder")
        return p
    p = root / default
    return p if p.exists() else None


class KittiReader:
    """Reader protocol implementation for KITTI odometry sequence folders."""

    reader_name: ClassVar[str] = "kitti"
    Config: ClassVar[type[KittiConfig]] = KittiConfig
    priority: ClassVar[int] = 10

    @classmethod
    def probe(cls, source: str) -> bool:
        p = Path(source)
        return p.is_dir() and (p / "calib.txt").is_file() and any((p / d).is_dir() for d in _IMAGE_DIRS)

    def __init__(self, source: str, config: KittiConfig) -> None:
        root = Path(source)
        if not root.is_dir():
            raise InputError(f"{source}: not a KITTI sequence folder")
        self.source, self.root, self.config = source, root, config
        self.guard = RecordGuard(config.on_bad_record)
        image_dir = _find(root, config.image_dir, "", "image_dir") if config.image_dir else next(
            (root / d for d in _IMAGE_DIRS if (root / d).is_dir()), None)
        if image_dir is None:
            raise InputError(f"{source}: no image folder (expected one of {', '.join(_IMAGE_DIRS)})")
        self.image_dir = image_dir
        frames: dict[int, Path] = {}
        for p in image_dir.iterdir():
            m = _FRAME_RE.match(p.name)
            if m:
                frames[int(m.group(1))] = p
        if not frames:
            raise InputError(f"{image_dir}: no NNNNNN.png frames")
        self._files = frames
        self._n = max(frames) + 1
        calib_path = root / "calib.txt"
        if not calib_path.is_file():
            raise InputError(f"{source}: no calib.txt")
        self._calib_path = calib_path
        self._P = read_kitti_calib(calib_path)
        times_path = _find(root, config.times_file, "times.txt", "times_file")
        if times_path is not None:
            t = read_kitti_times(times_path)
            if len(t) < self._n:
                raise InputError(f"{times_path}: {len(t)} times for {self._n} frames")
            self._t_ns = t[: self._n]
        else:
            log.info("%s: no times.txt; frames are spaced 1/%g s apart", source, config.rate_hz)
            self._t_ns = np.round(np.arange(self._n) / config.rate_hz * 1e9).astype(np.int64)
        self._truth: Trajectory | None = None
        poses_path = _find(root, config.poses_file, "poses.txt", "poses_file")
        if poses_path is not None:
            traj = read_kitti(poses_path)
            if len(traj) < self._n:
                raise InputError(f"{poses_path}: {len(traj)} poses for {self._n} frames")
            self._truth = Trajectory(self._t_ns.copy(), traj.p_m[: self._n], traj.quat_xyzw[: self._n])
        self._size: tuple[int, int] | None = None

    def _image_size(self) -> tuple[int, int]:
        if self._size is None:
            import cv2

            first = self._files[min(self._files)]
            img = cv2.imread(str(first), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise InputError(f"{first}: cannot decode the first frame")
            self._size = (int(img.shape[1]), int(img.shape[0]))
        return self._size

    # -- protocol ----------------------------------------------------------------------------------

    def streams(self) -> Mapping[str, StreamInfo]:
        cam = self.config.camera_frame
        out = {"cam0": StreamInfo("cam0", "camera", self._n, cam,
                                  description=f"{self.image_dir.name}/NNNNNN.png, decoded lazily")}
        if self._truth is not None:
            out["truth"] = StreamInfo("truth", "pose", len(self._truth), cam, is_truth=True,
                                      description="camera 0 in the first camera 0 frame (KITTI poses)")
        return out

    def span_ns(self) -> tuple[int, int]:
        return int(self._t_ns[0]), int(self._t_ns[-1])

    def calibration(self) -> Calibration:
        """cam0 (and cam1) from calib.txt, undistorted pinhole, with the stereo baseline."""
        w, h = self._image_size()
        cal = Calibration()
        cam0 = self.config.camera_frame
        for name, key in ((cam0, "P0"), ("cam1", "P1")):
            P = self._P.get(key)
            if P is None:
                continue
            T = None
            if key == "P1":
                T = se3(np.eye(3), [-P[0, 3] / P[0, 0], 0.0, 0.0])
                cal.extrinsics.append((cam0, "cam1", T))
            cal.cameras[name] = CameraModel(name, w, h, float(P[0, 0]), float(P[1, 1]), float(P[0, 2]),
                                            float(P[1, 2]), "none", (), None, T)
        if "Tr" in self._P:
            cal.extrinsics.append((cam0, "velodyne", np.vstack([self._P["Tr"], [0.0, 0.0, 0.0, 1.0]])))
        return cal

    def frames(self) -> list[tuple[str, str, Any]]:
        return list(self.calibration().extrinsics)

    def iter_stream(self, name: str) -> Iterator[Record]:
        if name == "cam0":
            return self.guard.filter(name, self._camera_items())
        if name == "truth" and self._truth is not None:
            return self.guard.filter(name, self._truth_items(), lambda k: f"{self.source}: pose {k}")
        raise InputError(f"{self.source}: no stream {name!r} (streams: {', '.join(self.streams())})")

    def close(self) -> None:
        pass

    def _camera_items(self) -> Iterator[tuple[str, Record]]:
        import cv2

        flag = {"unchanged": cv2.IMREAD_UNCHANGED, "grayscale": cv2.IMREAD_GRAYSCALE,
                "color": cv2.IMREAD_COLOR}[self.config.image_mode]
        cam = self.config.camera_frame
        for k in range(self._n):
            path = self._files.get(k)
            if path is None:
                self.guard.bad("cam0", "missing_image", f"{self.image_dir}/{k:06d}.png", "frame image is missing")
                continue
            img = cv2.imread(str(path), flag)
            if img is None:
                self.guard.bad("cam0", "missing_image", str(path), "frame image cannot be decoded")
                continue
            yield str(path), CameraFrame(int(self._t_ns[k]), "cam0", img, cam)

    def _truth_items(self) -> Iterator[tuple[int, Record]]:
        assert self._truth is not None
        tr, c = self._truth, self.config
        for k in range(len(tr)):
            yield k, PoseEstimate(int(tr.t_ns[k]), tr.p_m[k], tr.quat_xyzw[k], c.world_frame, c.camera_frame)

    @property
    def skipped(self) -> dict[str, dict[str, int]]:
        """Records skipped so far, per stream and reason."""
        return self.guard.skipped

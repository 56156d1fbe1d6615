"""Calibration files as they are: EuRoC ``sensor.yaml``, Kalibr camchain / imu / imucam YAML, URDF joints.

Everything ends up in one :class:`CameraModel` per camera (pinhole with radial-tangential, equidistant
(fisheye) or no distortion), one :class:`ImuNoise` per IMU, and a list of static extrinsics
``(parent, child, T_parent_child)`` for the transform tree (see :mod:`fusionkit.core.frames`).

Conventions of the source formats, converted here once:

* EuRoC ``T_BS`` maps sensor coordinates into the body frame: ``T_body_sensor``.
* Kalibr ``T_cam_imu`` maps IMU coordinates into the camera: the tree gets ``T_imu_cam = inv(T_cam_imu)``.
  ``T_cn_cnm1`` maps camera n-1 into camera n: the tree gets ``T_cam{n-1}_cam{n}``.
* URDF ``<origin xyz rpy>`` of a fixed joint is ``T_parent_child`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

Distortion coefficients keep their source order: radtan ``(k1, k2, p1, p2[, k3])`` as OpenCV's
``distCoeffs``, equidistant ``(k1, k2, k3, k4)`` as OpenCV's fisheye model.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import inv_se3, se3
from fusionkit.errors import InputError

__all__ = [
    "Calibration",
    "CameraModel",
    "DistortionModel",
    "Extrinsic",
    "ImuNoise",
    "load_yaml_file",
    "read_calibration",
    "read_euroc_sensor_yaml",
    "read_kalibr_camchain",
    "read_kalibr_imu",
    "read_urdf_fixed_joints",
]

Mat = NDArray[np.float64]
DistortionModel = Literal["none", "radtan", "equidistant"]
Extrinsic = tuple[str, str, Mat]

_DISTORTION_NAMES: Mapping[str, DistortionModel] = {
    "radtan": "radtan", "radial-tangential": "radtan", "plumb_bob": "radtan",
    "radial_tangential": "radtan", "equidistant": "equidistant", "equi": "equidistant",
    "fisheye": "equidistant", "kannala_brandt": "equidistant",
    "none": "none", "": "none",
}
_N_COEFFS: Mapping[str, tuple[int, ...]] = {"radtan": (4, 5, 8), "equidistant": (4,), "none": (0,)}


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera: intrinsics in pixels, distortion, image size, and where it sits on the body.

    ``T_body_cam`` maps camera (optical frame: x right, y down, z forward) coordinates into the body
    frame, or is None when the file gives no extrinsic.
    """

    camera_id: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: DistortionModel = "none"
    distortion: tuple[float, ...] = ()
    rate_hz: float | None = None
    T_body_cam: Mat | None = None

    def __post_init__(self) -> None:
        if self.distortion_model not in _N_COEFFS:
            raise ValueError(f"unknown distortion model {self.distortion_model!r}")
        if len(self.distortion) not in _N_COEFFS[self.distortion_model]:
            raise ValueError(f"{self.distortion_model} distortion takes {_N_COEFFS[self.distortion_model]} "
                             f"coefficients, got {len(self.distortion)}")

    @property
    def K(self) -> Mat:
        """The 3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> Mat:
        """Distortion coefficients as OpenCV takes them (empty for an undistorted camera)."""
        return np.asarray(self.distortion, dtype=float)

    def project(self, p_cam: ArrayLike) -> Mat:
        """Pixels (N, 2) of points (N, 3) given in the camera frame (z > 0)."""
        import cv2

        pts = np.asarray(p_cam, dtype=float).reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.distortion_model == "equidistant":
            uv, _ = cv2.fisheye.projectPoints(pts, zero, zero, self.K, self.dist_coeffs)
        else:
            uv, _ = cv2.projectPoints(pts, zero, zero, self.K, self.dist_coeffs)
        return np.asarray(uv, dtype=float).reshape(-1, 2)

    def undistort_points(self, uv: ArrayLike) -> Mat:
        """Normalized image coordinates (x/z, y/z), shape (N, 2), of distorted pixels (N, 2)."""
        import cv2

        pts = np.asarray(uv, dtype=float).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)  # iterate to convergence
        if self.distortion_model == "equidistant":
            out = cv2.fisheye.undistortPoints(pts, self.K, self.dist_coeffs, criteria=crit)
        else:
            out = cv2.undistortPoints(pts, self.K, self.dist_coeffs, criteria=crit)
        return np.asarray(out, dtype=float).reshape(-1, 2)


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise (Kalibr / EuRoC convention) and the IMU's place on the body.

    Densities: gyro rad/s/sqrt(Hz), accel m/s^2/sqrt(Hz); random walks: gyro rad/s^2/sqrt(Hz), accel
    m/s^3/sqrt(Hz).
    """

    imu_id: str
    gyro_noise_density: float
    gyro_random_walk: float
    accel_noise_density: float
    accel_random_walk: float
    rate_hz: float | None = None
    T_body_imu: Mat | None = None


@dataclass
class Calibration:
    """What one or more calibration files say: cameras, IMUs, and static extrinsics for the tree."""

    cameras: dict[str, CameraModel] = field(default_factory=dict)
    imus: dict[str, ImuNoise] = field(default_factory=dict)
    extrinsics: list[Extrinsic] = field(default_factory=list)
    topics: dict[str, str] = field(default_factory=dict)

    def merge(self, other: Calibration) -> Calibration:
        """Both calibrations; ``other`` wins where both name the same sensor or frame pair."""
        pairs = {(p, c) for p, c, _ in other.extrinsics}
        return Calibration(
            {**self.cameras, **other.cameras}, {**self.imus, **other.imus},
            [e for e in self.extrinsics if (e[0], e[1]) not in pairs] + list(other.extrinsics),
            {**self.topics, **other.topics},
        )


# -- YAML helpers -----------------------------------------------------------------------------------------


def load_yaml_file(path: str | Path) -> Any:
    """YAML as written by OpenCV (``%YAML:1.0`` first line) or plain; errors name the file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if text.startswith("%YAML:"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise InputError(f"{path}{where}: not valid YAML ({getattr(exc, 'problem', exc)})") from None


def _matrix(value: Any, where: str, shape: tuple[int, int] = (4, 4)) -> Mat:
    """A matrix from a list of rows, a flat list, or OpenCV's ``{rows, cols, data}``."""
    data = value
    if isinstance(value, Mapping) and "data" in value:
        data = value["data"]
    try:
        M = np.asarray(data, dtype=float).reshape(shape)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected a {shape[0]}x{shape[1]} matrix, got {value!r}") from None
    if not np.isfinite(M).all():
        raise InputError(f"{where}: matrix has non-finite values")
    if shape == (4, 4):
        R = M[:3, :3]
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise InputError(f"{where}: not a rigid transform (rotation not orthonormal or last row "
                             "not 0 0 0 1)")
    return M


def _numbers(value: Any, where: str, n: int | tuple[int, ...]) -> tuple[float, ...]:
    ns = (n,) if isinstance(n, int) else n
    try:
        vals = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected {' or '.join(map(str, ns))} numbers, got {value!r}") from None
    if len(vals) not in ns or not all(math.isfinite(v) for v in vals):
        raise InputError(f"{where}: expected {' or '.join(map(str, ns))} finite numbers, got {value!r}")
    return vals


def _float(d: Mapping[str, Any], key: str, where: str) -> float:
    if key not in d:
        raise InputError(f"{where}: missing {key!r}")
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        raise InputError(f"{where}.{key}: expected a number, got {d[key]!r}") from None
    if not math.isfinite(v) or v < 0:
        raise InputError(f"{where}.{key}: expected a finite number >= 0, got {d[key]!r}")
    return v


def _camera(cam_id: str, d: Mapping[str, Any], where: str, dist_key: str,
            T_body_cam: Mat | None) -> CameraModel:
    model = str(d.get("camera_model", "pinhole")).lower()
    if model != "pinhole":
        raise InputError(f"{where}.camera_model: {model!r} is not supported (expected 'pinhole')")
    fx, fy, cx, cy = _numbers(d.get("intrinsics"), f"{where}.intrinsics", 4)
    dname = str(d.get("distortion_model", "none")).lower()
    if dname not in _DISTORTION_NAMES:
        raise InputError(f"{where}.distortion_model: unknown {dname!r} "
                         "(expected radtan, equidistant or none)")
    dmodel = _DISTORTION_NAMES[dname]
    dist = _numbers(d.get(dist_key, []), f"{where}.{dist_key}", _N_COEFFS[dmodel])
    w, h = (int(v) for v in _numbers(d.get("resolution"), f"{where}.resolution", 2))
    rate = d.get("rate_hz")
    return CameraModel(cam_id, w, h, fx, fy, cx, cy, dmodel, dist,
                       float(rate) if rate is not None else None, T_body_cam)


# -- EuRoC ---------------------------------------------------------------------------------------------


def read_euroc_sensor_yaml(path: str | Path, sensor_id: str | None = None,
                           body_frame: str = "base_link") -> Calibration:
    """One EuRoC ``mav0/<sensor>/sensor.yaml`` (camera, imu, or any sensor with a ``T_BS``).

    ``sensor_id`` defaults to the folder name (``cam0``, ``imu0``, ...).
    """
    path = Path(path)
    sid = sensor_id or path.parent.name
    d = load_yaml_file(path)
    if not isinstance(d, Mapping):
        raise InputError(f"{path}: expected a mapping of sensor settings")
    cal = Calibration()
    T = _matrix(d["T_BS"], f"{path}: T_BS") if "T_BS" in d else None
    if T is not None:
        cal.extrinsics.append((body_frame, sid, T))
    kind = str(d.get("sensor_type", "")).lower()
    if kind == "camera":
        cal.cameras[sid] = _camera(sid, d, f"{path}: {sid}", "distortion_coefficients", T)
    elif kind == "imu":
        where = f"{path}: {sid}"
        cal.imus[sid] = ImuNoise(
            sid, _float(d, "gyroscope_noise_density", where), _float(d, "gyroscope_random_walk", where),
            _float(d, "accelerometer_noise_density", where), _float(d, "accelerometer_random_walk", where),
            float(d["rate_hz"]) if "rate_hz" in d else None, T)
    return cal


# -- Kalibr --------------------------------------------------------------------------------------------


def read_kalibr_camchain(path: str | Path, imu_frame: str = "imu0") -> Calibration:
    """A Kalibr ``camchain.yaml`` or ``camchain-imucam.yaml`` (``cam0``, ``cam1``, ... blocks).

    With ``T_cam_imu`` each camera hangs under ``imu_frame``; otherwise ``T_cn_cnm1`` chains each
    camera to the previous one, with ``cam0`` the root.
    """
    path = Path(path)
    d = load_yaml_file(path)
    if not isinstance(d, Mapping) or not any(str(k).startswith("cam") for k in d):
        raise InputError(f"{path}: not a Kalibr camchain (expected cam0, cam1, ... blocks)")
    cal = Calibration()
    names = sorted((str(k) for k in d if str(k).startswith("cam")), key=lambda s: (len(s), s))
    prev: str | None = None
    for name in names:
        block = d[name]
        where = f"{path}: {name}"
        if not isinstance(block, Mapping):
            raise InputError(f"{where}: expected a mapping")
        T_imu_cam: Mat | None = None
        if "T_cam_imu" in block:
            T_imu_cam = inv_se3(_matrix(block["T_cam_imu"], f"{where}.T_cam_imu"))
            cal.extrinsics.append((imu_frame, name, T_imu_cam))
        elif "T_cn_cnm1" in block and prev is not None:
            cal.extrinsics.append((prev, name, inv_se3(_matrix(block["T_cn_cnm1"], f"{where}.T_cn_cnm1"))))
        cal.cameras[name] = _camera(name, block, where, "distortion_coeffs", T_imu_cam)
        if "rostopic" in block:
            cal.topics[name] = str(block["rostopic"])
        prev = name
    return cal


def read_kalibr_imu(path: str | Path, body_frame: str = "base_link") -> Calibration:
    """A Kalibr ``imu.yaml`` (flat, or with ``imu0``, ``imu1``, ... blocks)."""
    path = Path(path)
    d = load_yaml_file(path)
    if not isinstance(d, Mapping):
        raise InputError(f"{path}: expected a mapping")
    blocks = {str(k): v for k, v in d.items() if str(k).startswith("imu") and isinstance(v, Mapping)}
    if not blocks:
        blocks = {"imu0": d}
    cal = Calibration()
    for name, b in sorted(blocks.items()):
        where = f"{path}: {name}"
        T = None
        if "T_i_b" in b:
            T = inv_se3(_matrix(b["T_i_b"], f"{where}.T_i_b"))  # T_i_b maps body into imu
            cal.extrinsics.append((body_frame, name, T))
        rate = b.get("update_rate")
        cal.imus[name] = ImuNoise(
            name, _float(b, "gyroscope_noise_density", where), _float(b, "gyroscope_random_walk", where),
            _float(b, "accelerometer_noise_density", where), _float(b, "accelerometer_random_walk", where),
            float(rate) if rate is not None else None, T)
        if "rostopic" in b:
            cal.topics[name] = str(b["rostopic"])
    return cal


# -- URDF ----------------------------------------------------------------------------------------------


def read_urdf_fixed_joints(path: str | Path) -> Calibration:
    """The fixed joints of a URDF as static extrinsics (moving joints are left out)."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except ET.ParseError as exc:
        raise InputError(f"{path}: not valid XML ({exc})") from None
    if root.tag != "robot":
        raise InputError(f"{path}: not a URDF (root element is <{root.tag}>, expected <robot>)")
    cal = Calibration()
    for joint in root.iter("joint"):
        if joint.get("type") != "fixed":
            continue
        name = joint.get("name", "?")
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None or not parent.get("link") or not child.get("link"):
            raise InputError(f"{path}: joint {name!r}: expected <parent link=...> and <child link=...>")
        origin = joint.find("origin")
        xyz: tuple[float, ...] = (0.0, 0.0, 0.0)
        rpy: tuple[float, ...] = (0.0, 0.0, 0.0)
        if origin is not None:
            xyz = _numbers(origin.get("xyz", "0 0 0").split(), f"{path}: joint {name!r} origin xyz", 3)
            rpy = _numbers(origin.get("rpy", "0 0 0").split(), f"{path}: joint {name!r} origin rpy", 3)
        R = Rotation.from_euler("xyz", rpy).as_matrix()  # extrinsic x, y, z: Rz(yaw) Ry(pitch) Rx(roll)
        cal.extrinsics.append((str(parent.get("link")), str(child.get("link")), se3(R, xyz)))
    return cal


# -- any -----------------------------------------------------------------------------------------------


def read_calibration(path: str | Path) -> Calibration:
    """A calibration file of any supported kind, told apart by its content."""
    path = Path(path)
    if path.suffix.lower() in (".urdf", ".xml"):
        return read_urdf_fixed_joints(path)
    d = load_yaml_file(path)
    if isinstance(d, Mapping):
        if "sensor_type" in d or "T_BS" in d:
            return read_euroc_sensor_yaml(path)
        if any(str(k).startswith("cam") for k in d):
            return read_kalibr_camchain(path)
        if any(str(k).startswith("imu") for k in d) or "gyroscope_noise_density" in d:
            return read_kalibr_imu(path)
    raise InputError(f"{path}: not a calibration file fusionkit knows (EuRoC sensor.yaml, Kalibr camchain "
                     "or imu YAML, URDF)")

"""Write a simulated recording in the EuRoC / ASL layout, plus its truth as TUM.

``DIR/mav0/`` gets exactly the files EuRoC MAV recordings have:

* ``cam0/data.csv`` (``#timestamp [ns],filename``), ``cam0/data/<t_ns>.png`` (8-bit grey),
  ``cam0/sensor.yaml`` (``T_BS`` = ``T_body_cam``, intrinsics, distortion);
* ``imu0/data.csv`` (``#timestamp [ns],w_RS_S_x [rad s^-1],...,a_RS_S_z [m s^-2]``), ``imu0/sensor.yaml``
  (noise densities and random walks);
* ``state_groundtruth_estimate0/data.csv`` (position, quaternion w x y z, velocity, gyro and accel
  biases, EuRoC's 17 columns) and its ``sensor.yaml``; ``body.yaml``.

Sensors EuRoC does not have get folders of the same shape (``sensor.yaml`` with ``T_BS`` and a
``data.csv``): ``vicon0`` (mocap, y-up world, EuRoC's vicon columns), ``ins0`` (t, w, a, q w x y z),
``scan0`` (t, then one range per beam; ``inf`` for no return), ``gps0`` (t, lat, lon, alt, sigma).
``DIR/truth.tum`` is the body truth in TUM format, ``DIR/simulation.yaml`` the settings used.

The recording is written into a temporary sibling folder and renamed into place at the end, so a
reader never sees half a recording.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from fusionkit.core.types import PoseEstimate
from fusionkit.errors import InputError
from fusionkit.io.trajectory import TumStreamWriter
from fusionkit.sim.recording import Recording

__all__ = ["prepare_output", "write_euroc", "write_truth_tum"]

IMU_HEADER = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
              "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
TRUTH_HEADER = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], "
                "q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
                "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
                "b_a_RS_S_z [m s^-2]")
VICON_HEADER = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"


def _t_bs(T: NDArray[np.float64]) -> str:
    rows = [", ".join(repr(float(v)) for v in T[i]) for i in range(4)]
    return ("T_BS:\n  cols: 4\n  rows: 4\n  data: [" + ",\n         ".join(rows) + "]\n")


def _yaml_value(v: Any) -> str:
    """A value as EuRoC's files write it: bare words, numbers, flow lists."""
    if isinstance(v, str) and v.replace("-", "").replace("_", "").isalnum():
        return v
    if isinstance(v, float) and v.is_integer():
        return str(int(v))  # EuRoC writes "rate_hz: 200"
    return json.dumps(v)


def _sensor_yaml(sensor_type: str, comment: str, T: NDArray[np.float64], extra: dict[str, Any]) -> str:
    body = "".join(f"{k}: {_yaml_value(v)}\n" for k, v in extra.items())
    return (f"%YAML:1.0\n# General sensor definitions.\nsensor_type: {sensor_type}\ncomment: {_yaml_value(comment)}\n\n"
            f"# Sensor extrinsics wrt. the body-frame.\n{_t_bs(T)}\n{body}")


def _write_csv(path: Path, header: str, t_ns: NDArray[np.int64], cols: Sequence[NDArray[Any]],
               digits: int = 17) -> None:
    """``t_ns,v1,...`` rows; ``digits`` significant digits (17 round-trips a double exactly)."""
    data = np.column_stack([np.asarray(c, float).reshape(len(t_ns), -1) for c in cols])
    row = "%d" + f",%.{digits}g" * data.shape[1] + "\n"
    with open(path, "w", encoding="utf-8") as f:
        f.write(header + "\n")
        f.writelines(row % (int(t), *vals) for t, vals in zip(t_ns, data.tolist(), strict=True))


def prepare_output(out: str | Path, overwrite: bool) -> tuple[Path, Path]:
    """The final folder and a fresh temporary sibling to write into.

    An existing non-empty ``out`` is an InputError unless ``overwrite`` (then it is replaced at the end)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InputError(f"{out}: folder exists and is not empty (pass --overwrite to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    return out, tmp


def finish_output(tmp: Path, out: Path) -> None:
    """Move the finished temporary folder into place (replacing ``out``)."""
    if out.exists():
        old = out.with_name(f".{out.name}.old")
        if old.exists():
            shutil.rmtree(old)
        out.rename(old)
        tmp.rename(out)
        shutil.rmtree(old)
    else:
        tmp.rename(out)


def write_truth_tum(rec: Recording, path: str | Path) -> int:
    """The body truth at ``rec.truth_t_ns`` as a TUM file; returns the number of poses."""
    t_ns, p, q, _ = rec.truth()
    with TumStreamWriter(path) as w:
        for k in range(len(t_ns)):
            w.write(PoseEstimate(int(t_ns[k]), p[k], q[k]))
        return w.count


def write_euroc(rec: Recording, out: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``rec`` under ``out`` (see the module docstring); returns ``out``."""
    final, tmp = prepare_output(out, overwrite)
    try:
        _write_all(rec, tmp)
        finish_output(tmp, final)
    except BaseException:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp)
        raise
    return final


def _write_all(rec: Recording, root: Path) -> None:
    cfg = rec.config
    ext = rec.extrinsics
    mav0 = root / "mav0"
    mav0.mkdir(parents=True)
    (mav0 / "body.yaml").write_text("%YAML:1.0\ncomment: fusionkit simulated helmet rig "
                                    f"({cfg.scenario}, {cfg.pattern}, {cfg.mode}, seed {cfg.seed})\n")
    # imu0
    d = mav0 / "imu0"
    d.mkdir()
    m = cfg.imu
    (d / "sensor.yaml").write_text(_sensor_yaml("imu", "simulated helmet IMU", ext["imu0"], {
        "rate_hz": m.rate_hz,
        "gyroscope_noise_density": m.gyro_noise_density, "gyroscope_random_walk": m.gyro_random_walk,
        "accelerometer_noise_density": m.accel_noise_density, "accelerometer_random_walk": m.accel_random_walk,
        "gyroscope_saturation_rad_s": m.gyro_limit_rad_s}))
    _write_csv(d / "data.csv", IMU_HEADER, rec.imu.t_ns, [rec.imu.gyro_rad_s, rec.imu.accel_m_s2])
    # truth, with the biases the IMU had at those times
    d = mav0 / "state_groundtruth_estimate0"
    d.mkdir()
    (d / "sensor.yaml").write_text(_sensor_yaml("visual-inertial", "exact simulated truth of the body (IMU) "
                                                "frame in the z-up world", np.eye(4), {}))
    t_ns, p, q, v = rec.truth()
    bg = np.column_stack([np.interp(t_ns, rec.imu.t_ns, rec.imu.gyro_bias_rad_s[:, k]) for k in range(3)])
    ba = np.column_stack([np.interp(t_ns, rec.imu.t_ns, rec.imu.accel_bias_m_s2[:, k]) for k in range(3)])
    q_wxyz = q[:, [3, 0, 1, 2]]
    _write_csv(d / "data.csv", TRUTH_HEADER, t_ns, [p, q_wxyz, v, bg, ba])
    # cam0
    if cfg.camera.enabled:
        d = mav0 / "cam0"
        (d / "data").mkdir(parents=True)
        cam = rec.camera
        (d / "sensor.yaml").write_text(_sensor_yaml("camera", "simulated helmet camera (ray cast)", ext["cam0"], {
            "rate_hz": cfg.camera.rate_hz, "resolution": [cam.width, cam.height], "camera_model": "pinhole",
            "intrinsics": [cam.fx, cam.fy, cam.cx, cam.cy],
            "distortion_model": "equidistant" if cam.distortion_model == "equidistant" else "radial-tangential",
            "distortion_coefficients": [float(x) for x in cam.distortion]}))
        with open(d / "data.csv", "w", encoding="utf-8") as f:
            f.write("#timestamp [ns],filename\n")
            for t, img in rec.iter_images():
                ok, buf = cv2.imencode(".png", img)
                if not ok:
                    raise RuntimeError("PNG encoding failed")
                (d / "data" / f"{t}.png").write_bytes(buf.tobytes())
                f.write(f"{t},{t}.png\n")
    if rec.mocap is not None:
        d = mav0 / "vicon0"
        d.mkdir()
        mc = rec.mocap
        (d / "sensor.yaml").write_text(_sensor_yaml(
            "vicon", "simulated motion capture: marker body in the mocap's y-up world (T_BS: marker in body)",
            mc.T_body_marker, {"rate_hz": cfg.mocap.rate_hz,
                               "T_world_mocap": mc.T_world_mocap.round(12).tolist()}))
        _write_csv(d / "data.csv", VICON_HEADER, mc.t_ns, [mc.p_m, mc.quat_xyzw[:, [3, 0, 1, 2]]])
    if rec.ins is not None:
        d = mav0 / "ins0"
        d.mkdir()
        ins = rec.ins
        (d / "sensor.yaml").write_text(_sensor_yaml("ins", "simulated INS: attitude of the IMU in the INS world",
                                                    ext["ins0"], {"rate_hz": cfg.ins.rate_hz}))
        _write_csv(d / "data.csv", IMU_HEADER + ",q_w [],q_x [],q_y [],q_z []", ins.t_ns,
                   [ins.gyro_rad_s, ins.accel_m_s2, ins.quat_xyzw[:, [3, 0, 1, 2]]])
    if rec.laser is not None:
        d = mav0 / "scan0"
        d.mkdir()
        la = rec.laser
        (d / "sensor.yaml").write_text(_sensor_yaml("lidar", "simulated 2D LIDAR (Hokuyo UTM-30LX like)",
                                                    ext["scan0"], {
            "rate_hz": cfg.lidar.rate_hz, "beams": int(la.ranges_m.shape[1]), "angle_min_rad": la.angle_min_rad,
            "angle_increment_rad": la.angle_increment_rad, "range_min_m": la.range_min_m,
            "range_max_m": la.range_max_m}))
        header = "#timestamp [ns]," + ",".join(f"r{k} [m]" for k in range(la.ranges_m.shape[1]))
        _write_csv(d / "data.csv", header, la.t_ns, [la.ranges_m], digits=7)
    if rec.gps is not None:
        d = mav0 / "gps0"
        d.mkdir()
        g = rec.gps
        (d / "sensor.yaml").write_text(_sensor_yaml("gps", "simulated GPS antenna fixes (WGS-84)", ext["gps0"], {
            "rate_hz": cfg.gps.rate_hz, "origin_lla": list(g.origin_lla)}))
        _write_csv(d / "data.csv", "#timestamp [ns],latitude [deg],longitude [deg],altitude [m],sigma_h [m]",
                   g.t_ns, [g.latitude_deg, g.longitude_deg, g.altitude_m, np.full(len(g.t_ns), g.sigma_m)])
    write_truth_tum(rec, root / "truth.tum")
    (root / "simulation.yaml").write_text(yaml.safe_dump(
        {"config": cfg.model_dump(mode="json"),
         "extrinsics_T_base_link_child": {k: v.round(12).tolist() for k, v in ext.items()}}, sort_keys=False))

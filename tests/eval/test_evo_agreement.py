"""ATE and RPE agree with evo: with the results evo stored in evo_test_data/res_files and with evo's API.

evo is a test baseline only; the library never imports it.
"""

from __future__ import annotations

import copy
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fusionkit.eval import DeltaSpec, EvalOptions, Poses, evaluate, rpe_pairs
from fusionkit.io.trajectory import Trajectory, read_trajectory

TOL = 1e-6
STATS = ("rmse", "mean", "median", "std", "min", "max")


@pytest.fixture(scope="module")
def evo_data(shared_data) -> Path:  # type: ignore[no-untyped-def]
    return shared_data("evo_test_data")


def _stored(evo_data: Path, name: str) -> tuple[dict[str, float], dict[str, str], np.ndarray]:
    with zipfile.ZipFile(evo_data / "res_files" / f"{name}.zip") as z:
        stats = json.loads(z.read("stats.json"))
        info = json.loads(z.read("info.json"))
        with z.open("error_array.npz") as f:
            arr = np.load(f)
            arr = np.asarray(arr if isinstance(arr, np.ndarray) else arr[arr.files[0]])
    return stats, info, arr


def _slice(t: Trajectory, i0: int) -> Trajectory:
    return Trajectory(t.t_ns[i0:], t.p_m[i0:], t.quat_xyzw[i0:])


@pytest.mark.parametrize("name", ["orb", "sptam"])
def test_kitti_ape_se3_equals_stored_evo_result(evo_data: Path, name: str) -> None:
    stats, info, arr = _stored(evo_data, f"{name}_ape")
    assert "SE(3) Umeyama" in info["title"]
    ref = read_trajectory(evo_data / "KITTI_00_gt.txt", "kitti")
    est = read_trajectory(evo_data / f"KITTI_00_{name.upper()}.txt", "kitti")
    res = evaluate(est, ref, EvalOptions(align="se3", deltas=()))
    got = res.ate.as_dict()
    for k in STATS:
        assert got[k] == pytest.approx(stats[k], abs=TOL), k
    assert np.max(np.abs(res.ate_m - arr)) < TOL
    if name == "orb":
        assert round(got["rmse"], 5) == 1.30345  # the figure SOURCE.md quotes


@pytest.mark.parametrize("name", ["orb", "sptam"])
def test_kitti_rpe_10m_equals_stored_evo_result(evo_data: Path, name: str) -> None:
    """The 2018 evo that wrote these archives started the first 10 m segment where the estimate had
    travelled 10 m (today's evo, and we, start it at the first pose); slicing the trajectories there
    reproduces its pairs exactly."""
    stats, info, arr = _stored(evo_data, f"{name}_rpe")
    assert "delta = 10.0 (m)" in info["title"] and "not aligned" in info["title"]
    ref = read_trajectory(evo_data / "KITTI_00_gt.txt", "kitti")
    est = read_trajectory(evo_data / f"KITTI_00_{name.upper()}.txt", "kitti")
    first = int(rpe_pairs(Poses.from_quat(est.t_ns, est.p_m, est.quat_xyzw), DeltaSpec(10, "m"))[0, 1])
    res = evaluate(_slice(est, first), _slice(ref, first), EvalOptions(align="none", deltas=(DeltaSpec(10, "m"),)))
    r = res.rpes[0]
    assert len(r.pairs) == len(arr)
    got = r.trans.as_dict()
    for k in STATS:
        assert got[k] == pytest.approx(stats[k], abs=TOL), k
    # per pair within 2e-6 m: the KITTI file's 7-digit rotations are re-orthonormalised when read
    assert np.max(np.abs(r.trans_m - arr)) < 2e-6


@pytest.mark.parametrize(("name", "topic"), [("orb", "ORB-SLAM"), ("sptam", "S-PTAM")])
def test_rpe_for_each_equals_stored_evo_result(evo_data: Path, name: str, topic: str) -> None:
    """Mean RPE over all 10..50 m sub-sequences of ROS_example.bag (segments cut on the reference)."""
    with zipfile.ZipFile(evo_data / "res_files" / f"{name}_rpe-for-each.zip") as z:
        stats = json.loads(z.read("stats.json"))
        assert json.loads(z.read("info.json"))["ref_name"] == "groundtruth"
    ref = read_trajectory(evo_data / "ROS_example.bag", "bag", topic="groundtruth")
    est = read_trajectory(evo_data / "ROS_example.bag", "bag", topic=topic)
    deltas = tuple(DeltaSpec(float(d), "m") for d in (10, 20, 30, 40, 50))
    res = evaluate(est, ref, EvalOptions(align="none", deltas=deltas, pairs_from="ref", all_pairs=True))
    for r in res.rpes:
        assert r.trans.mean == pytest.approx(stats[f"{r.delta.value:.1f}"], abs=TOL), str(r.delta)


# -- against evo's API ---------------------------------------------------------------------------------

evo = pytest.importorskip("evo", reason="evo (a test dependency) is not installed")


def _evo_read(path: Path):  # type: ignore[no-untyped-def]
    from evo.tools import file_interface

    if path.suffix == ".csv":
        return file_interface.read_euroc_csv_trajectory(str(path))
    return file_interface.read_tum_trajectory_file(str(path))


def _evo_metrics(ref, est, align: str, deltas):  # type: ignore[no-untyped-def]
    from evo.core import metrics, sync

    r, e = sync.associate_trajectories(ref, est, max_diff=0.01)
    if align == "se3":
        e.align(r)
    elif align == "sim3":
        e.align(r, correct_scale=True)
    elif align == "first":
        e.align_origin(r)
    out = {}
    for rel, key in ((metrics.PoseRelation.translation_part, "t"), (metrics.PoseRelation.rotation_angle_deg, "r")):
        a = metrics.APE(rel)
        a.process_data((r, e))
        out[f"ape_{key}"] = a.error
        for value, unit in deltas:
            u = metrics.Unit.meters if unit == "m" else metrics.Unit.frames
            rp = metrics.RPE(rel, value if unit == "m" else int(value), u, 0.1, False)
            rp.process_data((r, e))
            out[f"rpe_{key}_{value}{unit}"] = rp.error
    return out


@pytest.mark.parametrize(("est_file", "ref_file", "align"), [
    ("fr2_desk_ORB.txt", "fr2_desk_groundtruth.txt", "se3"),
    ("fr2_desk_ORB_kf_mono.txt", "fr2_desk_groundtruth.txt", "sim3"),
    ("freiburg1_xyz-rgbdslam.txt", "freiburg1_xyz-groundtruth.txt", "se3"),
    ("freiburg1_xyz-ORB_kf_mono.txt", "freiburg1_xyz-groundtruth.txt", "sim3"),
    ("V102.txt", "V102_groundtruth.csv", "sim3"),
    ("freiburg1_xyz-rgbdslam_drift.txt", "freiburg1_xyz-groundtruth.txt", "first"),
])
def test_tum_euroc_files_equal_evo_api(evo_data: Path, est_file: str, ref_file: str, align: str) -> None:
    ref = read_trajectory(evo_data / ref_file)
    est = read_trajectory(evo_data / est_file)
    deltas = [(1, "f"), (0.5, "m")]
    want = _evo_metrics(_evo_read(evo_data / ref_file), _evo_read(evo_data / est_file), align, deltas)
    res = evaluate(est, ref, EvalOptions(align=align, deltas=tuple(DeltaSpec(v, u) for v, u in deltas)))  # type: ignore[arg-type]
    assert len(res.ate_m) == len(want["ape_t"])
    np.testing.assert_allclose(res.ate_m, want["ape_t"], rtol=0, atol=TOL)
    np.testing.assert_allclose(np.degrees(res.ate_rot_rad), want["ape_r"], rtol=0, atol=TOL)
    for k, (v, u) in enumerate(deltas):
        r = res.rpes[k]
        assert len(r.trans_m) == len(want[f"rpe_t_{v}{u}"]) > 0
        np.testing.assert_allclose(r.trans_m, want[f"rpe_t_{v}{u}"], rtol=0, atol=TOL)
        np.testing.assert_allclose(np.degrees(r.rot_rad), want[f"rpe_r_{v}{u}"], rtol=0, atol=TOL)
    assert res.ate.rmse == pytest.approx(float(np.sqrt(np.mean(want["ape_t"] ** 2))), abs=TOL)


@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_kitti_equals_evo_api_on_the_same_poses(evo_data: Path, align: str) -> None:
    """evo fed the poses exactly as we read them (orthonormal rotations): ATE and 10 m RPE agree."""
    ref = read_trajectory(evo_data / "KITTI_00_gt.txt", "kitti")
    est = read_trajectory(evo_data / "KITTI_00_ORB.txt", "kitti")
    from evo.core import metrics
    from evo.core.trajectory import PosePath3D

    r_ev = PosePath3D(poses_se3=list(ref.matrices()))
    e_ev = PosePath3D(poses_se3=list(est.matrices()))
    e_ev.align(r_ev, correct_scale=align == "sim3")
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((r_ev, e_ev))
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, 10.0, metrics.Unit.meters)
    rpe.process_data((r_ev, e_ev))
    res = evaluate(est, ref, EvalOptions(align=align, deltas=(DeltaSpec(10, "m"),)))
    np.testing.assert_allclose(res.ate_m, ape.error, rtol=0, atol=TOL)
    np.testing.assert_allclose(res.rpes[0].trans_m, rpe.error, rtol=0, atol=TOL)
    if align == "sim3":
        assert res.sim3_scale is not None


@pytest.mark.parametrize("pairs_from", ["est", "ref"])
def test_all_pairs_by_path_equals_evo_api(evo_data: Path, pairs_from: str) -> None:
    from evo.core import metrics, sync

    r, e = sync.associate_trajectories(_evo_read(evo_data / "fr2_desk_groundtruth.txt"),
                                       _evo_read(evo_data / "fr2_desk_ORB.txt"), max_diff=0.01)
    want = metrics.RPE(metrics.PoseRelation.translation_part, 0.5, metrics.Unit.meters, 0.1, True,
                       pairs_from == "ref")
    want.process_data((r, e))
    est = read_trajectory(evo_data / "fr2_desk_ORB.txt")
    res = evaluate(est, read_trajectory(evo_data / "fr2_desk_groundtruth.txt"),
                   EvalOptions(align="none", deltas=(DeltaSpec(0.5, "m"),), all_pairs=True,
                               pairs_from=pairs_from))  # type: ignore[arg-type]
    assert len(res.rpes[0].trans_m) == len(want.error) > 1000
    np.testing.assert_allclose(res.rpes[0].trans_m, want.error, rtol=0, atol=TOL)


def test_planar_equals_evo_projection(evo_data: Path) -> None:
    from evo.core import metrics, sync
    from evo.core.trajectory import Plane

    ref = read_trajectory(evo_data / "fr2_desk_groundtruth.txt")
    est = read_trajectory(evo_data / "fr2_desk_ORB.txt")
    r, e = sync.associate_trajectories(_evo_read(evo_data / "fr2_desk_groundtruth.txt"),
                                       _evo_read(evo_data / "fr2_desk_ORB.txt"), max_diff=0.01)
    r, e = copy.deepcopy(r), copy.deepcopy(e)
    r.project(Plane.XY)
    e.project(Plane.XY)
    e.align(r)
    a = metrics.APE(metrics.PoseRelation.translation_part)
    a.process_data((r, e))
    ar = metrics.APE(metrics.PoseRelation.rotation_angle_deg)
    ar.process_data((r, e))
    res = evaluate(est, ref, EvalOptions(align="se3", planar=True, deltas=()))
    np.testing.assert_allclose(res.ate_m, a.error, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.degrees(res.ate_rot_rad), ar.error, rtol=0, atol=TOL)
    assert np.all(res.est.p[:, 2] == pytest.approx(res.ref.p[:, 2]))  # both on the plane

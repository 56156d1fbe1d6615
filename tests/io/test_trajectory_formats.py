"""Every trajectory format written by fusionkit and read back by evo (an independent reader) to 1e-9."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.errors import InputError
from fusionkit.io.trajectory import (
    TRAJECTORY_FORMATS,
    Trajectory,
    read_kitti,
    read_trajectory,
    read_tum,
    write_trajectory,
)

EXT = {"tum": "traj.tum", "kitti": "traj.kitti", "euroc": "traj.csv", "bag": "traj.bag",
       "ros2bag": "traj_ros2", "mcap": "traj.mcap"}


def _traj(n: int = 50, seed: int = 7) -> Trajectory:
    rng = np.random.default_rng(seed)
    t_ns = 1_403_715_273_262_142_976 + np.cumsum(rng.integers(4_000_000, 6_000_000, n))
    p = np.cumsum(rng.normal(0, 0.3, (n, 3)), axis=0) * 10.0
    q = Rotation.random(n, random_state=seed).as_quat()
    q[q[:, 3] < 0] *= -1
    return Trajectory.from_arrays(t_ns, p, q)


def _evo_read(path: Path, fmt: str):  # type: ignore[no-untyped-def]
    from evo.tools import file_interface as fi

    if fmt == "tum":
        return fi.read_tum_trajectory_file(str(path))
    if fmt == "kitti":
        return fi.read_kitti_poses_file(str(path))
    if fmt == "euroc":
        return fi.read_euroc_csv_trajectory(str(path))
    if fmt == "bag":
        from rosbags.rosbag1 import Reader

        with Reader(path) as r:
            return fi.read_bag_trajectory(r, "/pose")
    from rosbags.rosbag2 import Reader as Reader2

    with Reader2(path) as r2:
        return fi.read_bag_trajectory(r2, "/pose")


@pytest.mark.parametrize("fmt", TRAJECTORY_FORMATS)
def test_written_trajectory_reads_back_with_evo(tmp_path: Path, fmt: str) -> None:
    traj = _traj()
    path = tmp_path / EXT[fmt]
    write_trajectory(path, traj, fmt)
    ev = _evo_read(path, fmt)
    T_ours = traj.matrices()
    T_evo = np.array(ev.poses_se3)
    assert T_evo.shape == T_ours.shape
    np.testing.assert_allclose(T_evo, T_ours, atol=1e-9, rtol=0)
    if fmt != "kitti":  # KITTI pose files carry no times
        np.testing.assert_allclose(ev.timestamps, traj.t_ns / 1e9, atol=1e-6, rtol=0)
    # our own reader gives back the exact nanoseconds and the same poses
    back = read_trajectory(path, fmt)
    np.testing.assert_allclose(back.matrices(), T_ours, atol=1e-9, rtol=0)
    if fmt != "kitti":
        np.testing.assert_array_equal(back.t_ns, traj.t_ns)


def test_format_is_guessed_from_name_and_content(tmp_path: Path) -> None:
    traj = _traj(5)
    write_trajectory(tmp_path / "a.csv", traj)
    write_trajectory(tmp_path / "a.txt", traj, "kitti")
    write_trajectory(tmp_path / "b.txt", traj)  # TUM by default
    assert np.array_equal(read_trajectory(tmp_path / "a.csv").t_ns, traj.t_ns)
    assert len(read_trajectory(tmp_path / "a.txt")) == 5  # 12 columns -> KITTI
    assert np.array_equal(read_trajectory(tmp_path / "b.txt").t_ns, traj.t_ns)


def test_evo_reference_files_read(shared_data) -> None:  # type: ignore[no-untyped-def]
    d = shared_data("evo_test_data")
    gt = read_kitti(  # stored rotations are orthonormal to ~1e-10; ours are re-orthonormalised
        d / "KITTI_00_gt.txt", d / "KITTI_00_gt_times.txt")
    assert len(gt) == 4541  # SOURCE.md
    first = (d / "KITTI_00_gt.txt").read_text().split("\n", 1)[0].split()
    np.testing.assert_allclose(gt.matrices()[0, :3, :].reshape(-1), [float(v) for v in first], atol=1e-9)
    euroc = read_trajectory(d / "V102_groundtruth.csv")
    assert len(euroc) == 16702
    row = (d / "V102_groundtruth.csv").read_text().splitlines()[1].split(",")
    assert euroc.t_ns[0] == int(row[0])
    q_wxyz = [float(v) for v in row[4:8]]
    np.testing.assert_allclose(euroc.quat_xyzw[0], [*q_wxyz[1:], q_wxyz[0]])
    tum = read_tum(d / "fr2_desk_groundtruth.txt")
    assert len(tum) == 20957


def test_nan_pose_is_refused_and_nothing_is_written(tmp_path: Path) -> None:
    traj = _traj(4)
    p = traj.p_m.copy()
    p[2, 1] = np.nan
    bad = Trajectory.from_arrays(traj.t_ns, p, traj.quat_xyzw)
    for fmt in TRAJECTORY_FORMATS:
        path = tmp_path / EXT[fmt]
        with pytest.raises(InputError, match=r"pose 2 .*non-finite"):
            write_trajectory(path, bad, fmt)
        assert not path.exists()
    assert list(tmp_path.iterdir()) == []


def test_bad_rows_name_file_and_line(tmp_path: Path) -> None:
    f = tmp_path / "gt.csv"
    f.write_text("#t,x,y,z,qw,qx,qy,qz\n1,0,0,0,1,0,0,0\n2,0,nan,0,1,0,0,0\n")
    with pytest.raises(InputError, match=r"gt\.csv:3: non-finite"):
        read_trajectory(f)
    k = tmp_path / "k.txt"
    k.write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(InputError, match=r"k\.txt:1: expected 12 numbers"):
        read_trajectory(k, "kitti")
    with pytest.raises(InputError, match="unknown trajectory format 'g2o'"):
        read_trajectory(k, "g2o")


def test_rewriting_a_bag_replaces_it(tmp_path: Path) -> None:
    path = tmp_path / "traj_ros2"
    write_trajectory(path, _traj(10), "ros2bag")
    write_trajectory(path, _traj(3, seed=1), "ros2bag")
    assert len(read_trajectory(path, "ros2bag", topic="/pose")) == 3
    tf = read_trajectory(path, "ros2bag", topic="/tf:world.base_link")
    np.testing.assert_allclose(tf.p_m, _traj(3, seed=1).p_m, atol=1e-12)

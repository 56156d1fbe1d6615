"""OctoMap files through the real OctoMap library: the OctoMap project's own geb079.bt, round trips,
and bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusionkit.errors import InputError
from fusionkit.maps import (
    OccupancyParams,
    OctoMapBuilder,
    extract_leaves,
    map_stats,
    new_octree,
    read_octree,
    write_octree,
)

# geb079's counts as its SOURCE.md gives them (read there with octomap-python 1.10)
GEB079 = {"num_nodes": 532566, "num_leaves": 428144, "occupied": 143729, "free": 284415, "res": 0.08}


@pytest.fixture(scope="module")
def geb079(shared_data):  # type: ignore[no-untyped-def]
    return shared_data("octomap_samples") / "geb079.bt"


def test_geb079_counts_match_source_and_header(geb079: Path) -> None:
    tree = read_octree(geb079)
    st = map_stats(tree)
    # the header's own node count, independent of the library and of SOURCE.md
    header = geb079.read_bytes()[:200].split(b"\n")
    size_line = next(line for line in header if line.startswith(b"size "))
    assert st.num_nodes == int(size_line.split()[1])
    assert st.resolution_m == pytest.approx(GEB079["res"])
    assert (st.num_nodes, st.num_leaves) == (GEB079["num_nodes"], GEB079["num_leaves"])
    assert (st.occupied_leaves, st.free_leaves) == (GEB079["occupied"], GEB079["free"])
    # a second, independent count from our numpy leaf arrays (log-odds against the threshold)
    leaves = extract_leaves(tree, with_log_odds=True)
    assert len(leaves) == st.num_leaves and leaves.log_odds is not None
    assert int((leaves.log_odds >= tree.getOccupancyThresLog()).sum()) == st.occupied_leaves
    assert int(leaves.occupied.sum()) == st.occupied_leaves
    assert st.metric_min_m == pytest.approx((-8.00, -7.52, -0.32), abs=1e-4)
    assert st.metric_max_m == pytest.approx((30.96, 7.44, 2.80), abs=1e-4)


@pytest.mark.parametrize("suffix", [".bt", ".ot"])
def test_geb079_write_and_read_again(geb079: Path, tmp_path: Path, suffix: str) -> None:
    tree = read_octree(geb079)
    before = map_stats(tree)
    out = write_octree(tree, tmp_path / f"copy{suffix}")
    again = read_octree(out)
    after = map_stats(again)
    assert after == before
    # the same occupied voxels, not just the same counts
    a, b = extract_leaves(tree, with_log_odds=True), extract_leaves(again, with_log_odds=True)
    ka = np.unique(a.keys()[a.occupied], axis=0)
    kb = np.unique(b.keys()[b.occupied], axis=0)
    assert np.array_equal(ka, kb)
    if suffix == ".bt":  # the binary format is canonical: OctoMap writes the same bytes back
        assert out.read_bytes() == geb079.read_bytes()
    else:  # .ot keeps the log-odds values exactly
        assert a.log_odds is not None and b.log_odds is not None
        assert np.array_equal(np.sort(a.log_odds), np.sort(b.log_odds))
        assert np.array_equal(a.occupied, a.log_odds >= tree.getOccupancyThresLog())


def test_params_applied_and_clamped() -> None:
    p = OccupancyParams(resolution_m=0.2, prob_hit=0.8, prob_miss=0.3, clamping_min=0.2, clamping_max=0.9)
    tree = new_octree(p)
    assert tree.getResolution() == pytest.approx(0.2)
    assert tree.getProbHit() == pytest.approx(0.8)
    assert tree.getProbMiss() == pytest.approx(0.3)
    b = OctoMapBuilder(p)
    for _ in range(20):  # many hits on one voxel: its probability stops at the clamping maximum
        b.insert_points(np.array([[1.0, 1.0, 1.0]]))
    node = b.tree().search(np.array([1.0, 1.0, 1.0]))
    assert node.getOccupancy() == pytest.approx(0.9, abs=1e-3)


def test_not_an_octomap_file(tmp_path: Path) -> None:
    bad = tmp_path / "map.bt"
    bad.write_text("ply\nformat ascii 1.0\n")
    with pytest.raises(InputError, match=r"map\.bt: not an OctoMap file: expected a first line"):
        read_octree(bad)
    with pytest.raises(InputError, match="no such OctoMap file"):
        read_octree(tmp_path / "missing.bt")


def test_truncated_bt(geb079: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.bt"
    cut.write_bytes(geb079.read_bytes()[:5000])
    with pytest.raises(InputError, match=r"cut\.bt: OctoMap could not read this binary tree"):
        read_octree(cut)


def test_empty_map_round_trip(tmp_path: Path) -> None:
    tree = new_octree(OccupancyParams(resolution_m=0.05))
    out = write_octree(tree, tmp_path / "empty.bt")
    again = read_octree(out)
    st = map_stats(again)
    assert (st.num_nodes, st.num_leaves, st.occupied_leaves) == (0, 0, 0)
    assert len(extract_leaves(again)) == 0


def test_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"unknown OctoMap suffix '\.txt'"):
        write_octree(new_octree(), tmp_path / "map.txt")

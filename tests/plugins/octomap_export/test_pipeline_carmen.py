"""``octomap_export`` in a real pipeline run: the Freiburg 079 CARMEN laser log, placed by its corrected
poses, through ``run_pipeline``; the map files land in the run directory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusionkit.io.trajectory import read_trajectory
from fusionkit.maps import map_stats, read_octree, read_point_cloud
from fusionkit.runner import run_pipeline

PIPELINE = """
name: carmen_octomap
input:
  reader: carmen
  streams:
    laser: {type: laser, source: laser}
    truth: {type: pose, source: scan_pose, allow_truth: true}
nodes:
  mapper:
    plugin: octomap_export
    inputs: {pose: truth, laser: laser}
    params: {resolution_m: 0.1, max_range_m: 15.0, world_frame: map, scan_decimation: 10}
output:
  trajectory: null
"""


@pytest.fixture(scope="module")
def run_dir(shared_data, tmp_path_factory: pytest.TempPathFactory) -> Path:  # type: ignore[no-untyped-def]
    log = shared_data("carmen_2d_laser") / "freiburg-079-corrected.log.gz"
    out = tmp_path_factory.mktemp("carmen")
    cfg = out / "pipeline.yaml"
    cfg.write_text(PIPELINE)
    res = run_pipeline(cfg, str(log), out / "run")
    assert res.summary["status"] == "ok"
    return out / "run"


def test_map_files_in_run_directory(run_dir: Path) -> None:
    tree = read_octree(run_dir / "map.bt")
    st = map_stats(tree)
    assert st.occupied_leaves > 2000 and st.free_leaves > st.occupied_leaves
    assert len(read_point_cloud(run_dir / "map.ply")) == st.occupied_leaves
    # the robot drove through free space: the voxel at every 50th pose is known and free
    truth = read_trajectory(run_dir / "truth.tum", "tum")
    free = 0
    for p in truth.p_m[::50]:
        node = tree.search(np.array([p[0], p[1], 0.05]))
        free += node is not None and not tree.isNodeOccupied(node)
    assert free >= 0.95 * len(truth.p_m[::50])

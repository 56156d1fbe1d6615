"""Point clouds through open3d and the ENU datum file beside a map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusionkit.errors import InputError
from fusionkit.maps import EnuDatum, datum_path, read_datum, read_point_cloud, write_datum, write_point_cloud


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_point_cloud_round_trip(tmp_path: Path, suffix: str) -> None:
    pts = np.random.default_rng(0).uniform(-50, 50, (1000, 3))
    out = write_point_cloud(tmp_path / f"cloud{suffix}", pts)
    back = read_point_cloud(out)
    assert back.shape == pts.shape
    assert np.abs(back - pts).max() < 1e-5  # .pcd stores float32
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left behind


def test_point_cloud_bad_files(tmp_path: Path) -> None:
    bad = tmp_path / "scan.ply"
    bad.write_text("hello, not a cloud\n")
    with pytest.raises(InputError, match=r"scan\.ply: not a \.ply point cloud"):
        read_point_cloud(bad)
    with pytest.raises(InputError, match=r"unknown point cloud suffix '\.xyz'"):
        write_point_cloud(tmp_path / "scan.xyz", np.zeros((1, 3)))
    with pytest.raises(InputError, match="no such point cloud file"):
        read_point_cloud(tmp_path / "missing.pcd")


def test_datum_round_trip_and_rotation(tmp_path: Path) -> None:
    d = EnuDatum(42.5, -71.2, 120.0, heading_deg=0.0)  # map x points north
    path = write_datum(tmp_path / "map.bt", d)
    assert path == datum_path(tmp_path / "map.bt") and path.name == "map.bt.datum.json"
    assert read_datum(tmp_path / "map.bt") == d
    # x (north) goes to ENU (0, 1, 0); y (west) to (-1, 0, 0)
    assert d.R_enu_map() @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0])
    assert d.R_enu_map() @ np.array([0.0, 1.0, 0.0]) == pytest.approx([-1.0, 0.0, 0.0])
    assert EnuDatum(0.0, 0.0, 0.0).R_enu_map() == pytest.approx(np.eye(3))  # heading 90: x east, an ENU map


def test_datum_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="latitude/longitude out of range"):
        EnuDatum(95.0, 0.0, 0.0)
    (tmp_path / "map.bt.datum.json").write_text("{broken")
    with pytest.raises(InputError, match=r"map\.bt\.datum\.json: not a datum file"):
        read_datum(tmp_path / "map.bt")
    assert read_datum(tmp_path / "other.bt") is None

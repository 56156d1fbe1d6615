"""``hud_overlay`` in a real pipeline run on EuRoC V1_01 (20 real cam0 frames, ground-truth poses, the
recording's own camera calibration): markers placed in front of the camera land where OpenCV projects
them, and the overlay frames are drawn over the recording's images."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from fusionkit.core.frames import inv_se3, se3_from_pq
from fusionkit.plugin import make_registry
from fusionkit.runner import run_pipeline

K = np.array([[458.654, 0.0, 367.215], [0.0, 457.296, 248.375], [0.0, 0.0, 1.0]])
DIST = np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
PIPELINE = """
name: euroc_hud
input:
  reader: euroc
  params: {{truth_file: groundtruth_openvins/V1_01_easy.csv}}
  streams:
    cam0: {{type: camera, source: cam0}}
    truth: {{type: pose, source: truth, allow_truth: true}}
  frames: [cam0]
nodes:
  hud:
    plugin: hud_overlay
    inputs: {{pose: truth, camera: cam0}}
    params:
      display: {{width_px: 752, height_px: 480, fx: 458.654, fy: 457.296, cx: 367.215, cy: 248.375,
                dist_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]}}
      display_frame: cam0
      overlay: png
      markers: {markers}
output:
  trajectory: null
"""


def test_markers_on_real_frames(shared_data, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    rec = shared_data("euroc_v101_micro")
    reg = make_registry()
    reader_cls = reg.readers["euroc"].cls
    reader = reader_cls(str(rec), reader_cls.Config(truth_file="groundtruth_openvins/V1_01_easy.csv"))
    first = next(iter(reader.iter_stream("truth")))
    T_base_cam = next(T for parent, child, T in reader.frames() if (parent, child) == ("base_link", "cam0"))
    reader.close()
    T_world_cam = se3_from_pq(first.p_m, first.quat_xyzw) @ T_base_cam
    in_cam = np.array([[0.0, 0.0, 3.0], [0.8, 0.4, 3.0], [-1.0, -0.5, 4.0]])
    world = in_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    markers = [{"id": f"m{i}", "position_m": [float(v) for v in p]} for i, p in enumerate(world)]
    cfg = tmp_path / "hud.yaml"
    cfg.write_text(PIPELINE.format(markers=json.dumps(markers)))
    res = run_pipeline(cfg, str(rec), tmp_path / "run")
    assert res.summary["status"] == "ok"
    lines = [json.loads(s) for s in (tmp_path / "run" / "hud_diffs.jsonl").read_text().splitlines()]
    assert lines[0]["t_ns"] == first.t_ns
    got = {it["id"]: (it["u_px"], it["v_px"]) for it in lines[0]["added"]}
    T_cw = inv_se3(T_world_cam)
    ref, _ = cv2.projectPoints(world.reshape(-1, 1, 3), cv2.Rodrigues(T_cw[:3, :3])[0], T_cw[:3, 3], K, DIST)
    for i, uv in enumerate(ref.reshape(-1, 2)):
        assert np.abs(np.array(got[f"m{i}"]) - uv).max() < 1.0
    assert np.abs(np.array(got["m0"]) - K[:2, 2]).max() < 1.0  # on the optical axis: the principal point
    frames = sorted((tmp_path / "run" / "hud_overlay").glob("*.png"))
    assert len(frames) == 20
    img = cv2.imread(str(frames[0]))
    assert img.shape == (480, 752, 3)
    u, v = (round(x) for x in got["m0"])
    ring = img[v - 30:v + 31, u - 30:u + 31].astype(int)  # the circle: radius size_px / 2, ~23 px here
    assert (ring[..., 2] - ring[..., 1] > 100).any()  # the red target circle is drawn on the real image

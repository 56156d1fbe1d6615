"""``synthetic:room`` / ``synthetic:trail`` sources stream the simulator's sensors on the fly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusionkit.core.types import CameraFrame, ImuSample, LaserScan, PoseEstimate
from fusionkit.errors import InputError
from fusionkit.plugins.synthetic.config import SyntheticConfig
from fusionkit.plugins.synthetic.reader import SyntheticReader
from fusionkit.sim import simulate

SMALL = "camera.width=188&camera.height=120"


def test_room_source_streams_every_sensor_and_matches_the_api() -> None:
    r = SyntheticReader(f"synthetic:room?pattern=square_cw&seconds=2&seed=4&{SMALL}", SyntheticConfig())
    s = r.streams()
    assert set(s) == {"imu", "cam0", "truth", "ins", "mocap", "scan"}
    assert s["truth"].is_truth and s["mocap"].is_truth and not s["imu"].is_truth
    assert (s["imu"].count, s["cam0"].count, s["scan"].count) == (401, 40, 81)
    rec = simulate("room", "square_cw", 2.0, 4, start_time_ns=0, **{"camera.width": 188, "camera.height": 120})
    frames = list(r.iter_stream("cam0"))
    assert isinstance(frames[9], CameraFrame) and np.array_equal(frames[9].image, rec.image(9))
    imu = list(r.iter_stream("imu"))
    assert isinstance(imu[0], ImuSample) and imu[0].t_ns == 0
    assert np.array_equal(np.array([x.gyro_rad_s for x in imu]), rec.imu.gyro_rad_s)
    assert isinstance(next(iter(r.iter_stream("scan"))), LaserScan)
    assert isinstance(next(iter(r.iter_stream("truth"))), PoseEstimate)
    assert ("base_link", "cam0") in {(p, c) for p, c, _ in r.frames()}


def test_trail_source_has_gps_and_no_mocap() -> None:
    r = SyntheticReader("synthetic:trail?seconds=3&camera.enabled=false", SyntheticConfig())
    assert {"gps", "scan", "imu", "truth"} <= set(r.streams()) and "mocap" not in r.streams()


def test_walk_source_is_unchanged() -> None:
    r = SyntheticReader("synthetic:walk?seconds=2", SyntheticConfig())
    assert set(r.streams()) == {"imu", "truth"}


@pytest.mark.parametrize(("source", "match"), [
    ("synthetic:room?pattern=moonwalk", "pattern: unknown value 'moonwalk'"),
    ("synthetic:room?imu.rate_hz=-1", r"imu\.rate_hz: input should be greater than 0"),
    ("synthetic:attic", "unknown synthetic scenario 'attic'"),
])
def test_bad_sources_are_one_line_input_errors(source: str, match: str) -> None:
    with pytest.raises(InputError, match=match) as exc:
        SyntheticReader(source, SyntheticConfig())
    assert "\n" not in str(exc.value)


def test_a_pipeline_runs_on_a_simulated_room(tmp_path: Path) -> None:
    from fusionkit.commands.pipeline import demo_config_path
    from fusionkit.io.trajectory import read_tum
    from fusionkit.runner import run_pipeline

    run_pipeline(demo_config_path(), "synthetic:room?seconds=6&camera.enabled=false&lidar.enabled=false",
                 tmp_path, progress=False)
    traj = read_tum(tmp_path / "trajectory.tum")
    assert len(traj) > 50


def test_mocap_world_is_in_the_frames_and_maps_mocap_poses_onto_truth() -> None:
    r = SyntheticReader("synthetic:room?seconds=2&camera.enabled=false&mocap.jitter_m=0&mocap.jitter_rad=0",
                        SyntheticConfig())
    frames = {(p, c): T for p, c, T in r.frames()}
    T_world_mocap, T_body_marker = frames[("world", "mocap")], frames[("base_link", "vicon0")]
    mocap = list(r.iter_stream("mocap"))[50]
    truth = {x.t_ns: x for x in r.iter_stream("truth")}[mocap.t_ns]
    assert isinstance(mocap, PoseEstimate) and isinstance(truth, PoseEstimate)
    assert np.allclose(T_world_mocap @ mocap.matrix(), truth.matrix() @ T_body_marker, atol=1e-9)

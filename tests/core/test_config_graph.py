"""Pipeline validation: every mistake is caught before data flows, with a pointed message."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest
from pydantic import Field

from fusionkit.core.config import StrictModel, load_pipeline
from fusionkit.core.graph import Router, build_graph
from fusionkit.core.types import PoseEstimate, ResetCommand
from fusionkit.errors import ConfigError, GraphError, PluginError
from fusionkit.hookspecs import hookimpl
from fusionkit.plugin import make_plugin_manager, make_registry

GOOD = """\
name: t
input:
  streams:
    imu: {type: imu}
frames:
  - {parent: base_link, child: imu}
nodes:
  dr:
    plugin: imu_deadreckoning
    inputs: {imu: imu}
    outputs: {pose: dr_pose}
    params:
      init_static_samples: 50
output:
  trajectory: dr_pose
"""


@pytest.fixture(scope="module")
def registry():  # type: ignore[no-untyped-def]
    return make_registry()


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "pipe.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def build(tmp_path: Path, text: str, registry):  # type: ignore[no-untyped-def]
    return build_graph(load_pipeline(write(tmp_path, text)), registry)


def test_good_pipeline_builds(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    g = build(tmp_path, GOOD, registry)
    assert g.input_streams == {"imu": "imu"}
    assert g.stream_types["dr_pose"] == "pose"
    assert g.subscribers["imu"] == [("dr", "imu")]


def test_misspelled_param_has_did_you_mean_with_file_and_line(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    bad = GOOD.replace("init_static_samples: 50", "init_static_sampels: 50")
    with pytest.raises(ConfigError) as ei:
        build(tmp_path, bad, registry)
    msg = str(ei.value)
    assert "pipe.yaml:13: nodes.dr.params.init_static_sampels: unknown key" in msg
    assert "did you mean 'init_static_samples'?" in msg
    assert "\n" not in msg


def test_misspelled_top_level_key(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match=r"pipe.yaml:\d+: ouptut: unknown key \(did you mean 'output'\?\)"):
        build(tmp_path, GOOD.replace("output:", "ouptut:"), registry)


def test_wrong_type_and_range(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match=r"nodes.dr.params.init_static_samples: .*got 'many'"):
        build(tmp_path, GOOD.replace("init_static_samples: 50", "init_static_samples: many"), registry)
    with pytest.raises(ConfigError, match=r"nodes.dr.params.init_static_samples: .*greater than or equal to 1"):
        build(tmp_path, GOOD.replace("init_static_samples: 50", "init_static_samples: 0"), registry)


def test_unknown_plugin(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(PluginError, match=r"nodes.dr.plugin: unknown plugin 'imu_deadrekoning' "
                                          r"\(did you mean 'imu_deadreckoning'\?\)"):
        build(tmp_path, GOOD.replace("plugin: imu_deadreckoning", "plugin: imu_deadrekoning"), registry)


def test_input_nobody_produces(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(GraphError, match=r"nodes.dr.inputs.imu: no node or input produces stream 'imu0'"):
        build(tmp_path, GOOD.replace("inputs: {imu: imu}", "inputs: {imu: imu0}"), registry)


def test_unknown_port(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(GraphError, match=r"has no output port 'poses' \(did you mean 'pose'\?\)"):
        build(tmp_path, GOOD.replace("outputs: {pose: dr_pose}", "outputs: {poses: dr_pose}"), registry)


def test_mismatched_stream_type(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    bad = GOOD.replace("imu: {type: imu}", "imu: {type: gps}")
    with pytest.raises(GraphError, match=r"stream 'imu' carries 'gps' records but port 'imu' expects 'imu'"):
        build(tmp_path, bad, registry)


def test_unknown_stream_type(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(GraphError, match=r"input.streams.imu.type: unknown stream type 'imus' "
                                         r"\(did you mean 'imu'\?\)"):
        build(tmp_path, GOOD.replace("imu: {type: imu}", "imu: {type: imus}"), registry)


class _RelayConfig(StrictModel):
    gain: float = Field(1.0, description="Unused, dimensionless")


class _Relay:
    """pose in, pose out, and a control side channel: enough to build cycles."""

    plugin_name = "relay"
    kind = "source"
    Config = _RelayConfig
    inputs = {"pose": "pose", "control": "control"}
    optional_inputs = ("pose", "control")
    outputs = {"pose": "pose", "control": "control"}

    def __init__(self, name, config, ctx):  # type: ignore[no-untyped-def]
        self.ctx = ctx

    def process(self, port, record):  # type: ignore[no-untyped-def]
        if port == "pose":
            self.ctx.emit("pose", record)
            self.ctx.emit("control", ResetCommand(record.t_ns, "relay"))

    def close(self) -> None:
        pass


class _RelayPlugin:
    @hookimpl
    def fusionkit_register_sources(self):  # type: ignore[no-untyped-def]
        return [_Relay]


@pytest.fixture(scope="module")
def relay_registry():  # type: ignore[no-untyped-def]
    return make_registry(make_plugin_manager(plugins=[("relay_plugin", _RelayPlugin())]))


def test_cycle_is_rejected(tmp_path: Path, relay_registry) -> None:  # type: ignore[no-untyped-def]
    bad = """\
    input: {streams: {p: {type: pose}}}
    nodes:
      a: {plugin: relay, inputs: {pose: b_out}, outputs: {pose: a_out}}
      b: {plugin: relay, inputs: {pose: a_out}, outputs: {pose: b_out}}
    """
    with pytest.raises(GraphError, match=r"nodes.a: cycle a -> b -> a: only 'control' streams may feed back"):
        build(tmp_path, bad, relay_registry)


def test_control_feedback_is_allowed_and_delivered_after_dispatch(tmp_path: Path, relay_registry) -> None:  # type: ignore[no-untyped-def]
    ok = """\
    input: {streams: {p: {type: pose}}}
    nodes:
      a: {plugin: relay, inputs: {pose: p, control: b_ctl}, outputs: {pose: a_out, control: a_ctl}}
      b: {plugin: relay, inputs: {pose: a_out, control: a_ctl}, outputs: {control: b_ctl}}
    """
    g = build(tmp_path, ok, relay_registry)
    assert {"a_ctl", "b_ctl"} <= g.feedback_streams
    router = Router(g)
    seen: list[str] = []
    router.tap("a_out", lambda r: seen.append("a_out"))
    router.tap("b_ctl", lambda r: seen.append("b_ctl"))
    router.tap("a_ctl", lambda r: seen.append("a_ctl"))
    router.publish("p", PoseEstimate(5, np.zeros(3), np.array([0, 0, 0, 1.0])))
    # the pose travels first, depth-first through a and b; the control messages are queued and
    # delivered after it, in the order they were sent (b sent during a's dispatch, before a's own)
    assert seen == ["a_out", "b_ctl", "a_ctl"]
    assert router.calls == {"a": 2, "b": 2}


def test_unknown_frame(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    bad = GOOD.replace("init_static_samples: 50", "world_frame: wrold")
    with pytest.raises(GraphError, match=r"nodes.dr.params.world_frame: unknown frame 'wrold' "
                                         r"\(did you mean 'world'\?\)"):
        build(tmp_path, bad, registry)


def test_bad_quaternion_and_trajectory_stream(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match=r"frames.0.quat_xyzw: .*quaternion norm"):
        build(tmp_path, GOOD.replace("{parent: base_link, child: imu}",
                                     "{parent: base_link, child: imu, quat_xyzw: [0, 0, 0, 2]}"), registry)
    with pytest.raises(GraphError, match=r"output.trajectory: stream 'imu' carries 'imu', expected 'pose'"):
        build(tmp_path, GOOD.replace("trajectory: dr_pose", "trajectory: imu"), registry)


def test_two_producers(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    bad = GOOD.replace("outputs: {pose: dr_pose}", "outputs: {pose: imu}")
    with pytest.raises(GraphError, match="stream 'imu' is already produced by the input"):
        build(tmp_path, bad, registry)


def test_yaml_syntax_error_names_line(tmp_path: Path, registry) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match=r"pipe.yaml:\d+: invalid YAML"):
        build(tmp_path, GOOD + "  : [\n", registry)

"""The plugin system: documented hooks, built-ins through entry points, environment switches, and the
contract every registered plugin satisfies."""

from __future__ import annotations

import inspect
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from fusionkit import hookspecs
from fusionkit.errors import PluginError
from fusionkit.hookspecs import hookimpl
from fusionkit.plugin import BUILTIN_PLUGINS, make_plugin_manager, make_registry
from fusionkit.testing import check_node_contract

REPO = Path(__file__).resolve().parents[1]


def test_every_hook_has_a_docstring() -> None:
    hooks = [f for name, f in inspect.getmembers(hookspecs, inspect.isfunction) if name.startswith("fusionkit_")]
    assert len(hooks) >= 6
    for f in hooks:
        assert f.__doc__ and len(f.__doc__.strip()) > 40, f"hook {f.__name__} lacks a docstring"
        assert f.__name__.startswith(("fusionkit_register_", "fusionkit_on_"))


def test_builtins_are_published_as_entry_points() -> None:
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    eps = pyproject["project"]["entry-points"]["fusionkit"]
    assert eps == dict(BUILTIN_PLUGINS)


def test_registry_has_builtins_and_contributed() -> None:
    reg = make_registry()
    for name in ("imu_deadreckoning",):
        assert reg.nodes[name].builtin
    assert reg.readers["synthetic"].builtin
    assert not reg.nodes["wheel_odometry"].builtin


@pytest.mark.parametrize("name", sorted(make_registry().nodes))
def test_node_contract(name: str) -> None:
    reg = make_registry()
    check_node_contract(reg.nodes[name].cls, record_types=reg.record_types)


@pytest.mark.parametrize("name", sorted(make_registry().readers))
def test_reader_schema_defaults_validate(name: str) -> None:
    cls = make_registry().readers[name].cls
    cls.Config()
    assert cls.Config.model_config.get("extra") == "forbid"
    assert cls.probe("definitely/not/a/recording/anywhere.xyz") is False


def _names(env: dict[str, str]) -> set[str]:
    code = "from fusionkit.plugin import make_registry; r = make_registry(); print(sorted(r.nodes) + sorted(r.readers))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return set(eval(out.stdout))  # a printed list of names


def test_env_switches(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    base = {k: v for k, v in os.environ.items() if not k.startswith("FUSIONKIT_")}
    all_names = _names(base)
    assert "wheel_odometry" in all_names
    no_auto = _names({**base, "FUSIONKIT_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert "wheel_odometry" not in no_auto and "imu_deadreckoning" in no_auto
    blocked = _names({**base, "FUSIONKIT_BLOCK_PLUGINS": "wheelodom,imu_deadreckoning"})
    assert "wheel_odometry" not in blocked and "imu_deadreckoning" not in blocked and "synthetic" in blocked


def test_bad_plugins_are_refused() -> None:
    class NoConfig:
        plugin_name = "broken"
        kind = "source"
        inputs: dict[str, str] = {}
        outputs: dict[str, str] = {}

        def process(self, port, record):  # type: ignore[no-untyped-def]
            pass

        def close(self) -> None:
            pass

    class P:
        @hookimpl
        def fusionkit_register_sources(self):  # type: ignore[no-untyped-def]
            return [NoConfig]

    with pytest.raises(PluginError, match="lacks 'Config'"):
        make_registry(make_plugin_manager(plugins=[("p", P())]))

    class Dup:
        @hookimpl
        def fusionkit_register_sources(self):  # type: ignore[no-untyped-def]
            from fusionkit.plugins.imu_deadreckoning.node import ImuDeadReckoning

            return [ImuDeadReckoning]

    with pytest.raises(PluginError, match="already registered"):
        make_registry(make_plugin_manager(plugins=[("dup", Dup())]))

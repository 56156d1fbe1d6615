"""pytest fixtures for fusionkit and its plugin authors (auto-loaded through the ``pytest11`` entry point).

* ``fk_plugin_manager``: a fresh plugin manager with every installed plugin loaded.
* ``fk_registry``: the registry of every installed plugin.
* ``fk_pipeline``: build a validated graph from YAML text: ``fk_pipeline(yaml_text) -> Graph``.
* ``shared_data``: ``shared_data("euroc_v101_micro") -> Path`` under ``../shared/data`` (or
  ``$FUSIONKIT_SHARED_DATA``); skips the test with a clear reason when the recording is absent.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pluggy
import pytest
import yaml

from fusionkit.core.config import parse_pipeline
from fusionkit.core.graph import Graph, build_graph
from fusionkit.plugin import Registry, make_plugin_manager, make_registry


def shared_data_root() -> Path:
    """``$FUSIONKIT_SHARED_DATA``, else ``../shared/data`` beside the checkout or the working directory."""
    env = os.environ.get("FUSIONKIT_SHARED_DATA")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for base in [Path.cwd(), *here.parents]:
        cand = base.parent / "shared" / "data"
        if cand.is_dir():
            return cand
    return Path.cwd().parent / "shared" / "data"


@pytest.fixture
def fk_plugin_manager() -> pluggy.PluginManager:
    return make_plugin_manager()


@pytest.fixture(scope="session")
def fk_registry() -> Registry:
    return make_registry(make_plugin_manager())


@pytest.fixture
def fk_pipeline(fk_registry: Registry) -> Callable[[str], Graph]:
    def build(text: str, source: str = "<test>") -> Graph:
        return build_graph(parse_pipeline(yaml.safe_load(text), source=source, text=text), fk_registry)

    return build


@pytest.fixture(scope="session")
def shared_data() -> Callable[[str], Path]:
    def get(name: str) -> Path:
        path = shared_data_root() / name
        if not path.exists():
            pytest.skip(f"recording {name!r} not found under {shared_data_root()} (../shared/data is absent)")
        return path

    return get


def pytest_report_header(config: Any) -> str:
    root = shared_data_root()
    return f"fusionkit shared data: {'found' if root.is_dir() else 'absent'} ({root.name})"

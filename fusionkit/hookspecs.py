"""Every hook of fusionkit, grouped by lifecycle.

Hooks *register* and *announce*; they are never the data path.  Registration hooks are called once
when a plugin manager's registry is built; announcement hooks once per run.  The classes a plugin
registers satisfy the protocols in :mod:`fusionkit.core.node`, and the pipeline calls their methods
directly for every record.

A plugin is a module (or object) with functions decorated by :data:`hookimpl`, published in the
``fusionkit`` entry-point group of its distribution::

    [project.entry-points.fusionkit]
    wheelodom = "fusionkit_wheelodom"
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pluggy

__all__ = ["PROJECT_NAME", "hookimpl", "hookspec"]

PROJECT_NAME = "fusionkit"

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)


# -- registration: called once, when the registry is built -----------------------------------------


@hookspec
def fusionkit_register_record_types() -> Mapping[str, type]:
    """Add record types that streams may carry.

    Fires once while the registry is built, before any node class is registered.

    :return: a mapping from the stream type name used in pipeline YAML (``"pressure"``) to a frozen
        dataclass deriving from :class:`fusionkit.core.types.Record`.  Names must not clash with the
        built-in ones or another plugin's.
    """


@hookspec
def fusionkit_register_sources() -> Sequence[type]:
    """Register source nodes: sensor models that turn raw streams into estimates.

    Fires once while the registry is built.  Examples: IMU dead reckoning, a pedometer, GPS, the ORB
    tracker, a LIDAR scan matcher.

    :return: node classes satisfying :class:`fusionkit.core.node.Node` with ``kind = "source"``.
    """


@hookspec
def fusionkit_register_estimators() -> Sequence[type]:
    """Register estimator nodes: filters that fuse several streams (EKF, UKF, ...).

    Fires once while the registry is built.

    :return: node classes satisfying :class:`fusionkit.core.node.Node` with ``kind = "estimator"``.
    """


@hookspec
def fusionkit_register_sinks() -> Sequence[type]:
    """Register sink nodes: exporters and displays (OctoMap export, HUD overlay, ...).

    Fires once while the registry is built.

    :return: node classes satisfying :class:`fusionkit.core.node.Node` with ``kind = "sink"``.
    """


@hookspec
def fusionkit_register_readers() -> Sequence[type]:
    """Register recording readers (EuRoC folders, ROS bags, CARMEN logs, ...).

    Fires once while the registry is built.

    :return: reader classes satisfying :class:`fusionkit.core.node.RecordingReader`.
    """


# -- announcements: called once per run --------------------------------------------------------------


@hookspec
def fusionkit_on_pipeline_start(pipeline: Any, output_dir: Path | None) -> None:
    """A validated pipeline is about to receive its first record.

    :param pipeline: the built :class:`fusionkit.core.graph.Graph`.
    :param output_dir: where the run writes its files, or None for an in-memory run.
    """


@hookspec
def fusionkit_on_pipeline_end(pipeline: Any, output_dir: Path | None, summary: dict[str, Any]) -> None:
    """A run ended (normally or by an error); ``summary`` is about to be written as ``run.json``.

    :param pipeline: the built :class:`fusionkit.core.graph.Graph`.
    :param output_dir: where the run wrote its files, or None.
    :param summary: the run summary; a plugin may add its own key (its plugin name) to it.
    """

"""The contracts a plugin's classes satisfy: processing nodes and recording readers.

A plugin *registers* classes through hooks (see :mod:`fusionkit.hookspecs`); the pipeline then
creates instances and calls their methods directly for every record.  No hook is ever called per
sample.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal, Protocol, runtime_checkable

from pydantic import BaseModel

from fusionkit.core.frames import TransformTree
from fusionkit.core.profiling import Profiler
from fusionkit.core.types import Record

__all__ = [
    "NODE_KINDS",
    "Node",
    "NodeContext",
    "NodeKind",
    "RecordingReader",
    "StreamInfo",
]

NodeKind = Literal["source", "estimator", "sink"]
NODE_KINDS: tuple[str, ...] = ("source", "estimator", "sink")


class NodeContext:
    """What a node instance gets from the pipeline: a way to emit, the frames, a logger, counters.

    ``emit(port, record)`` publishes on the stream wired to that output port.  ``counters`` is a
    plain dict the node may fill with integers (saturated samples, rejected updates, ...); the
    pipeline copies it into ``run.json``.  ``output_dir`` is the run directory (None for in-memory
    runs): sinks write their files there.  ``calibration`` is what the recording's reader says about
    its sensors (a :class:`fusionkit.io.calibration.Calibration`: camera intrinsics, IMU noise), or
    None when the reader has none; a node configured without a calibration may take it from there.
    """

    __slots__ = ("_emit", "calibration", "counters", "log", "name", "output_dir", "profiler", "tree")

    def __init__(
        self,
        name: str,
        emit: Callable[[str, Record], None],
        tree: TransformTree | None = None,
        profiler: Profiler | None = None,
        output_dir: Path | None = None,
        calibration: Any = None,
    ) -> None:
        self.name = name
        self.output_dir = output_dir
        self.calibration = calibration
        self._emit = emit
        self.tree = tree if tree is not None else TransformTree()
        self.profiler = profiler if profiler is not None else Profiler(enabled=False)
        self.log = logging.getLogger(f"fusionkit.node.{name}")
        self.counters: dict[str, int] = {}

    def emit(self, port: str, record: Record) -> None:
        """Publish ``record`` on output ``port``."""
        self._emit(port, record)

    def count(self, key: str, n: int = 1) -> None:
        """Add ``n`` to the counter ``key`` (reported in run.json)."""
        self.counters[key] = self.counters.get(key, 0) + n

    def task(self, name: str) -> Any:
        """A context manager timing a named task of this node (cheap when profiling is off)."""
        return self.profiler.task(self.name, name)


@runtime_checkable
class Node(Protocol):
    """A processing node: a source (sensor model), an estimator, or a sink/exporter.

    Class attributes declare the contract the graph validates before any data flows:

    * ``plugin_name``: the name pipelines use in ``plugin:``.
    * ``kind``: ``"source"``, ``"estimator"`` or ``"sink"``.
    * ``Config``: a frozen pydantic model with ``extra="forbid"``; every field has a description
      with units and a default where one is sensible.
    * ``inputs`` / ``outputs``: port name -> stream type name (``"imu"``, ``"pose"``, ...).  A port
      name ending in ``*`` accepts any port with that prefix (``"pose*"``).
    """

    plugin_name: ClassVar[str]
    kind: ClassVar[NodeKind]
    Config: ClassVar[type[BaseModel]]
    inputs: ClassVar[Mapping[str, str]]
    outputs: ClassVar[Mapping[str, str]]

    def __init__(self, name: str, config: Any, ctx: NodeContext) -> None: ...

    def process(self, port: str, record: Record) -> None:
        """Handle one record that arrived on input ``port``; emit results through the context."""
        ...

    def close(self) -> None:
        """The stream has ended: flush, emit what is left, release resources."""
        ...


@dataclass(frozen=True)
class StreamInfo:
    """One stream a reader offers: its record type, and what is known before reading it."""

    name: str
    type_name: str
    count: int | None = None
    frame_id: str | None = None
    is_truth: bool = False
    description: str = ""


@runtime_checkable
class RecordingReader(Protocol):
    """Reads one recording (a folder, a bag, a log) into the core's records.

    * ``reader_name``: the name pipelines use in ``input.reader``.
    * ``Config``: its strict schema (``input.params``).
    * ``probe(source)``: whether this reader recognises the input's shape (used by ``reader: auto``).
    * ``streams()``: every stream with its type; truth streams are marked ``is_truth``.
    * ``iter_stream(name)``: the records of one stream, in (nearly) increasing time.
    * ``frames()``: static extrinsics found in the recording's calibration, as
      ``(parent, child, T_parent_child)``.
    """

    reader_name: ClassVar[str]
    Config: ClassVar[type[BaseModel]]

    @classmethod
    def probe(cls, source: str) -> bool: ...

    def __init__(self, source: str, config: Any) -> None: ...

    def streams(self) -> Mapping[str, StreamInfo]: ...

    def iter_stream(self, name: str) -> Iterator[Record]: ...

    def frames(self) -> list[tuple[str, str, Any]]: ...

    def close(self) -> None: ...

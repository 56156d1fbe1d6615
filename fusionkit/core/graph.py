"""Build and validate the fusion graph before any data flows, then route records through it.

Validation covers: unknown plugins, plugin parameters (each plugin's strict schema), unknown ports,
inputs no one produces, two producers of one stream, mismatched stream types, cycles, unknown frames
and the output stream.  Routing is synchronous and depth-first: a record published on a stream is
handed to every subscriber (in node declaration order) before ``publish`` returns.

Cycles are allowed only through streams of type ``control`` (a reset or a velocity sync sent back
upstream).  Records on such *feedback* streams are queued and delivered after the record being
dispatched has been fully processed, so a feedback loop can never recurse.
"""

from __future__ import annotations

import difflib
import fnmatch
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from fusionkit.core.config import FrameRef, PipelineConfig, source_of, validate_params
from fusionkit.core.frames import NAMED_FRAMES, TransformTree, se3_from_pq
from fusionkit.core.node import Node, NodeContext
from fusionkit.core.profiling import Profiler
from fusionkit.core.types import ControlMessage, Record
from fusionkit.errors import GraphError, PluginError

__all__ = ["INPUT", "Graph", "NodeInstance", "Router", "build_graph"]

#: The producer name of streams that come from the recording.
INPUT = "<input>"


@dataclass
class NodeInstance:
    """One validated node of the graph (not yet instantiated)."""

    name: str
    plugin: str
    cls: Any
    config: BaseModel
    inputs: dict[str, str]
    outputs: dict[str, str]


@dataclass
class Graph:
    """A validated pipeline: nodes, typed streams, who produces and who consumes each stream."""

    config: PipelineConfig
    nodes: list[NodeInstance]
    stream_types: dict[str, str]
    producers: dict[str, str]
    subscribers: dict[str, list[tuple[str, str]]]
    feedback_streams: set[str]
    tree: TransformTree
    record_types: dict[str, type[Record]]
    known_frames: set[str] = field(default_factory=set)

    @property
    def input_streams(self) -> dict[str, str]:
        """Streams taken from the recording: name -> type."""
        return {s: t for s, t in self.stream_types.items() if self.producers.get(s) == INPUT}

    def node(self, name: str) -> NodeInstance:
        return next(n for n in self.nodes if n.name == name)


def _near(name: str, choices: Iterable[str]) -> str:
    choices = sorted(set(choices))
    close = difflib.get_close_matches(name, choices, n=1, cutoff=0.6)
    if close:
        return f" (did you mean {close[0]!r}?)"
    return f"; expected one of: {', '.join(choices)}" if choices else "; none are declared"


def _port_type(ports: dict[str, str], port: str) -> str | None:
    if port in ports:
        return ports[port]
    for pattern, tname in ports.items():
        if pattern.endswith("*") and fnmatch.fnmatchcase(port, pattern):
            return tname
    return None


def build_graph(cfg: PipelineConfig, registry: Any) -> Graph:
    """Validate ``cfg`` against the plugins in ``registry``; raise the first problem found."""
    source, located = source_of(cfg)

    def err(loc: list[str | int], msg: str, cls: type[Exception] = GraphError) -> Exception:
        line = located.line(loc) if located is not None else None
        where = f"{source}:{line}" if line else source
        return cls(f"{where}: {'.'.join(str(p) for p in loc)}: {msg}")

    record_types: dict[str, type[Record]] = dict(registry.record_types)

    # frames ------------------------------------------------------------------------------------------
    tree = TransformTree()
    for i, fr in enumerate(cfg.frames):
        try:
            tree.set_static(fr.parent, fr.child, se3_from_pq(np.array(fr.translation_m), np.array(fr.quat_xyzw)))
        except GraphError as exc:
            raise err(["frames", i], str(exc)) from None
    known_frames = set(NAMED_FRAMES) | tree.frames | set(cfg.input.frames)

    # input streams -------------------------------------------------------------------------------------
    stream_types: dict[str, str] = {}
    producers: dict[str, str] = {}
    for sname, decl in cfg.input.streams.items():
        if decl.type not in record_types:
            raise err(["input", "streams", sname, "type"],
                      f"unknown stream type {decl.type!r}{_near(decl.type, record_types)}")
        stream_types[sname] = decl.type
        producers[sname] = INPUT

    # nodes ---------------------------------------------------------------------------------------------
    nodes: list[NodeInstance] = []
    for nname, nd in cfg.nodes.items():
        try:
            info = registry.node(nd.plugin)
        except PluginError as exc:
            raise err(["nodes", nname, "plugin"], str(exc), PluginError) from None
        cls = info.cls
        conf = validate_params(cls.Config, nd.params, source=source, prefix=["nodes", nname, "params"],
                               located=located)

        def frame_error(key: str, m: str, nname: str = nname) -> Exception:
            return err(["nodes", nname, "params", key], m)

        _check_frames(conf, known_frames, frame_error)
        for port in nd.inputs:
            if _port_type(dict(cls.inputs), port) is None:
                raise err(["nodes", nname, "inputs", port],
                          f"plugin {nd.plugin!r} has no input port {port!r}{_near(port, cls.inputs)}")
        for port, sname in nd.outputs.items():
            tname = _port_type(dict(cls.outputs), port)
            if tname is None:
                raise err(["nodes", nname, "outputs", port],
                          f"plugin {nd.plugin!r} has no output port {port!r}{_near(port, cls.outputs)}")
            if sname in producers:
                who = "the input" if producers[sname] == INPUT else f"node {producers[sname]!r}"
                raise err(["nodes", nname, "outputs", port], f"stream {sname!r} is already produced by {who}")
            producers[sname] = nname
            stream_types[sname] = tname
        required = [p for p in cls.inputs if not p.endswith("*")]
        optional = set(getattr(cls, "optional_inputs", ()) or ())
        missing = [p for p in required if p not in nd.inputs and p not in optional]
        if missing:
            raise err(["nodes", nname, "inputs"], f"plugin {nd.plugin!r} needs input port {missing[0]!r} wired")
        nodes.append(NodeInstance(nname, nd.plugin, cls, conf, dict(nd.inputs), dict(nd.outputs)))

    # wiring and types ------------------------------------------------------------------------------
    subscribers: dict[str, list[tuple[str, str]]] = {}
    for n in nodes:
        for port, sname in n.inputs.items():
            if sname not in producers:
                raise err(["nodes", n.name, "inputs", port], f"no node or input produces stream {sname!r}"
                          f"{_near(sname, producers)}")
            want = _port_type(dict(n.cls.inputs), port)
            have = stream_types[sname]
            if want != have and not _is_subtype(record_types, have, want):
                raise err(["nodes", n.name, "inputs", port],
                          f"stream {sname!r} carries {have!r} records but port {port!r} expects {want!r}")
            subscribers.setdefault(sname, []).append((n.name, port))

    feedback = {s for s, t in stream_types.items() if issubclass(record_types[t], ControlMessage)}
    _check_acyclic(nodes, producers, feedback, lambda cyc: err(["nodes", cyc[0]],
                   f"cycle {' -> '.join(cyc)}: only 'control' streams may feed back upstream"))

    if cfg.output.trajectory is not None:
        t = cfg.output.trajectory
        if t not in stream_types:
            raise err(["output", "trajectory"], f"no node or input produces stream {t!r}{_near(t, stream_types)}")
        if stream_types[t] != "pose":
            raise err(["output", "trajectory"], f"stream {t!r} carries {stream_types[t]!r}, expected 'pose'")

    return Graph(cfg, nodes, stream_types, producers, subscribers, feedback, tree, record_types, known_frames)


def _is_subtype(record_types: dict[str, type[Record]], have: str, want: str | None) -> bool:
    if want is None:
        return False
    return issubclass(record_types[have], record_types[want])


def _check_frames(conf: BaseModel, known: set[str], fail: Callable[[str, str], Exception]) -> None:
    for key, finfo in type(conf).model_fields.items():
        if any(isinstance(m, FrameRef) for m in finfo.metadata):
            value = getattr(conf, key)
            if value is not None and value not in known:
                raise fail(key, f"unknown frame {value!r}{_near(value, known)}")


def _check_acyclic(nodes: list[NodeInstance], producers: dict[str, str], feedback: set[str],
                   fail: Callable[[list[str]], Exception]) -> None:
    edges: dict[str, list[str]] = {n.name: [] for n in nodes}
    for n in nodes:
        for sname in n.inputs.values():
            src = producers.get(sname)
            if src is not None and src in edges and sname not in feedback:
                edges[src].append(n.name)
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(u: str) -> None:
        state[u] = 1
        stack.append(u)
        for v in edges[u]:
            if state.get(v) == 1:
                raise fail([*stack[stack.index(v):], v])
            if v not in state:
                visit(v)
        stack.pop()
        state[u] = 2

    for n in nodes:
        if n.name not in state:
            visit(n.name)


class Router:
    """Instantiates the graph's nodes and carries records between them.

    ``taps`` are plain callables subscribed to a stream (the trajectory writer, tests).  The router
    measures each node's own time (excluding downstream nodes it triggered) and call count.
    """

    def __init__(self, graph: Graph, *, profiler: Profiler | None = None,
                 tree: TransformTree | None = None, output_dir: Path | None = None,
                 calibration: Any = None) -> None:
        self.graph = graph
        self.profiler = profiler if profiler is not None else Profiler(enabled=False)
        self.tree = tree if tree is not None else graph.tree
        self.time_s: dict[str, float] = {n.name: 0.0 for n in graph.nodes}
        self.calls: dict[str, int] = {n.name: 0 for n in graph.nodes}
        self.published: dict[str, int] = {s: 0 for s in graph.stream_types}
        self.taps: dict[str, list[Callable[[Record], None]]] = {}
        self._child: list[float] = []
        self._feedback: deque[tuple[str, Record]] = deque()
        self._depth = 0
        self.contexts: dict[str, NodeContext] = {}
        self.instances: dict[str, Node] = {}
        self._subs: dict[str, list[tuple[str, Node, str]]] = {}
        for n in graph.nodes:
            ctx = NodeContext(n.name, self._emitter(n), self.tree, self.profiler, output_dir, calibration)
            self.contexts[n.name] = ctx
            self.instances[n.name] = n.cls(n.name, n.config, ctx)
        for sname, subs in graph.subscribers.items():
            self._subs[sname] = [(nn, self.instances[nn], port) for nn, port in subs]

    def _emitter(self, n: NodeInstance) -> Callable[[str, Record], None]:
        outputs = n.outputs
        declared = dict(n.cls.outputs)
        record_types = self.graph.record_types
        stream_types = self.graph.stream_types

        def emit(port: str, record: Record) -> None:
            sname = outputs.get(port)
            if sname is None:
                if _port_type(declared, port) is None:
                    raise PluginError(f"node {n.name!r} emitted on undeclared port {port!r}")
                return  # declared but not wired: nobody listens
            if not isinstance(record, record_types[stream_types[sname]]):
                raise PluginError(f"node {n.name!r} emitted a {type(record).__name__} on {sname!r}, "
                                  f"which carries {stream_types[sname]!r}")
            self.publish(sname, record)

        return emit

    def tap(self, stream: str, fn: Callable[[Record], None]) -> None:
        """Call ``fn(record)`` for every record published on ``stream``."""
        if stream not in self.graph.stream_types:
            raise GraphError(f"cannot tap unknown stream {stream!r}{_near(stream, self.graph.stream_types)}")
        self.taps.setdefault(stream, []).append(fn)

    def publish(self, stream: str, record: Record) -> None:
        """Deliver ``record`` to every subscriber of ``stream`` (feedback streams: after this dispatch)."""
        if self._depth and stream in self.graph.feedback_streams:
            self._feedback.append((stream, record))
            return
        self.published[stream] += 1
        for fn in self.taps.get(stream, ()):
            fn(record)
        subs = self._subs.get(stream)
        if not subs:
            return
        perf = time.perf_counter
        child = self._child
        prof = self.profiler
        for nname, node, port in subs:
            t0 = perf()
            child.append(0.0)
            self._depth += 1
            try:
                node.process(port, record)
            finally:
                self._depth -= 1
                dt = perf() - t0
                self.time_s[nname] += dt - child.pop()
                self.calls[nname] += 1
                if child:
                    child[-1] += dt
                if prof.enabled:
                    prof.add_cycle(nname, t0, dt)
        if not self._depth:
            self._drain()

    def _drain(self) -> None:
        while self._feedback:
            stream, record = self._feedback.popleft()
            self.publish(stream, record)

    def close(self) -> None:
        """Close every node in declaration order (nodes may still emit while closing)."""
        for n in self.graph.nodes:
            self._depth += 1
            try:
                self.instances[n.name].close()
            finally:
                self._depth -= 1
            self._drain()

    def counters(self) -> dict[str, dict[str, int]]:
        """Each node's own counters (saturations, rejections, ...)."""
        return {name: dict(ctx.counters) for name, ctx in self.contexts.items() if ctx.counters}

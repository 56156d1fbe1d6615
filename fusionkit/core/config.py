"""YAML pipeline -> validated configuration, with errors that point at the mistake.

A pipeline file has these sections (``configs/`` holds commented examples)::

    name: imu_demo
    input:                      # the recording and the streams the pipeline takes from it
      reader: auto              # a reader's name, or auto: chosen from the input's shape
      params: {}                # the reader's own schema
      streams:                  # pipeline stream name -> {type, source stream in the recording}
        imu: {type: imu, source: imu0}
    frames:                     # static extrinsics, T_parent_child
      - {parent: base_link, child: imu, translation_m: [0, 0, 0], quat_xyzw: [0, 0, 0, 1]}
    nodes:                      # instance name -> plugin, port wiring, parameters
      dr:
        plugin: imu_deadreckoning
        inputs: {imu: imu}      # input port -> stream
        outputs: {pose: dr_pose}
        params: {}
    output:
      trajectory: dr_pose       # the pose stream written to trajectory.tum
    scheduler: {mode: offline}

Errors read ``FILE:LINE: dotted.key: problem (did you mean 'x'?)``.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin

import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator

from fusionkit.errors import ConfigError

__all__ = [
    "FrameDecl",
    "FrameId",
    "FrameRef",
    "InputConfig",
    "NodeDecl",
    "OutputConfig",
    "PipelineConfig",
    "SchedulerConfig",
    "StreamDecl",
    "StrictModel",
    "format_validation_error",
    "load_pipeline",
    "load_yaml",
    "parse_pipeline",
    "validate_params",
]


class StrictModel(BaseModel):
    """Base of every schema: frozen, unknown keys rejected, no silent coercion of strings to numbers."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=False, validate_default=True)


class StreamDecl(StrictModel):
    type: str = Field(description="Stream type name: imu, camera, gps, laser, pose, twist, step, control, ...")
    source: str | list[str] | None = Field(None, description="The recording's stream (topic, sensor folder) it "
                                           "comes from, or a list: the first of them the recording has (one "
                                           "pipeline for several readers); default: the same name")
    allow_truth: bool = Field(False, description="Experiments only: let nodes see a ground-truth stream "
                                                 "(as the 2016 study injected mocap)")

    def source_in(self, offered: Any, name: str) -> str:
        """The recording stream this declaration takes from ``offered`` (names a recording has): ``source``,
        the first of its list that is offered (else its first), or ``name``."""
        if not self.source:
            return name
        if isinstance(self.source, str):
            return self.source
        return next((s for s in self.source if s in offered), self.source[0])


class InputConfig(StrictModel):
    reader: str = Field("auto", description="Reader plugin name, or 'auto' to choose from the input's shape")
    params: dict[str, Any] = Field(default_factory=dict, description="The reader's own parameters")
    streams: dict[str, StreamDecl] = Field(default_factory=dict, description="Streams taken from the recording")
    frames: list[str] = Field(default_factory=list, description="Frame ids the recording's calibration provides "
                                                                "(checked when it is opened)")


class FrameRef:
    """Marks a schema field whose value must name a frame of the pipeline's transform tree."""


#: A frame id field: ``camera_frame: FrameId = Field("cam0", description=...)``.
FrameId = Annotated[str, FrameRef()]


class FrameDecl(StrictModel):
    parent: str = Field(description="Parent frame id")
    child: str = Field(description="Child frame id; the transform maps child coordinates into the parent")
    translation_m: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="p_parent_child, metres")
    quat_xyzw: tuple[float, float, float, float] = Field((0.0, 0.0, 0.0, 1.0),
                                                         description="Rotation R_parent_child, x y z w")

    @field_validator("quat_xyzw")
    @classmethod
    def _unit(cls, q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        n = math.sqrt(sum(c * c for c in q))
        if not 0.99 < n < 1.01:
            raise ValueError(f"quaternion norm is {n:.4f}, expected 1")
        return q


class NodeDecl(StrictModel):
    plugin: str = Field(description="Registered plugin name (see `fusionkit plugins`)")
    inputs: dict[str, str] = Field(default_factory=dict, description="Input port -> stream name")
    outputs: dict[str, str] = Field(default_factory=dict, description="Output port -> stream name")
    params: dict[str, Any] = Field(default_factory=dict, description="The plugin's parameters (its schema)")


class OutputConfig(StrictModel):
    trajectory: str | None = Field(None, description="Pose stream written to DIR/trajectory.tum as it is produced")


class SchedulerConfig(StrictModel):
    mode: Literal["offline", "live"] = Field("offline", description="offline: as fast as possible; "
                                                                    "live: paced to the recording's clock")
    speed: float = Field(1.0, gt=0, description="Live pacing factor (2.0 plays twice as fast)")
    reorder_window_ms: float = Field(50.0, ge=0, description="How far out of order a stream may arrive, ms")
    max_lag_ms: float = Field(100.0, ge=0, description="Live: a droppable record later than this is dropped, ms")
    droppable: list[str] = Field(default_factory=list, description="Live: streams whose records may be "
                                                                   "dropped when the consumer is slower")


class PipelineConfig(StrictModel):
    name: str = Field("pipeline", description="A name for reports")
    description: str = Field("", description="What the pipeline is for")
    input: InputConfig = Field(default_factory=InputConfig)
    frames: list[FrameDecl] = Field(default_factory=list)
    nodes: dict[str, NodeDecl] = Field(default_factory=dict)
    output: OutputConfig = Field(default_factory=OutputConfig)
    scheduler: SchedulerConfig = Field(default_factory=SchedulerConfig)

    _source: str = PrivateAttr("<pipeline>")
    _text: str | None = PrivateAttr(None)


# -- YAML with line numbers --------------------------------------------------------------------------


class _Located:
    """Line lookup for dotted paths in a YAML document (from PyYAML's node tree)."""

    def __init__(self, text: str) -> None:
        try:
            self._root: yaml.Node | None = yaml.compose(text, Loader=yaml.SafeLoader)
        except yaml.YAMLError:
            self._root = None

    def line(self, loc: Sequence[str | int]) -> int | None:
        node = self._root
        best = None
        for part in loc:
            if node is None:
                break
            best = node.start_mark.line + 1
            if isinstance(node, yaml.MappingNode):
                nxt = None
                for k, v in node.value:
                    if str(k.value) == str(part):
                        best = k.start_mark.line + 1
                        nxt = v
                        break
                node = nxt
            elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value):
                node = node.value[part]
                best = node.start_mark.line + 1
            else:
                node = None
        return best


def load_yaml(path: Path) -> tuple[Any, str]:
    """Parse a YAML file; a syntax error becomes a ConfigError naming file and line."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}{where}: invalid YAML: {problem}") from None
    return data, text


def _fields_at(model: type[BaseModel], loc: Sequence[str | int]) -> list[str]:
    """Field names of the (sub)model the last element of ``loc`` belongs to."""
    current: Any = model
    for part in loc[:-1]:
        if isinstance(current, type) and issubclass(current, BaseModel):
            f = current.model_fields.get(str(part))
            if f is None:
                return []
            current = f.annotation
        else:
            # containers: dict[str, M] / list[M] -> M, skipping the key or index
            args = [a for a in get_args(current) if a is not type(None)]
            origin = get_origin(current)
            if origin in (dict, Mapping) and len(args) == 2:
                current = args[1]
            elif origin in (list, tuple, Sequence) and args:
                current = args[0]
            else:
                return []
        while get_origin(current) is not None and not isinstance(current, type):
            args = [a for a in get_args(current) if a is not type(None)]
            models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
            if models and get_origin(current) not in (dict, Mapping, list, tuple, Sequence):
                current = models[0]
            else:
                break
    if isinstance(current, type) and issubclass(current, BaseModel):
        return list(current.model_fields)
    return []


def format_validation_error(
    err: ValidationError,
    model: type[BaseModel],
    *,
    source: str,
    prefix: Sequence[str | int] = (),
    located: _Located | None = None,
) -> str:
    """One line per problem: ``FILE:LINE: dotted.key: problem (did you mean ...)``; the first first."""
    lines = []
    for e in err.errors():
        loc = [p for p in e["loc"] if not (isinstance(p, str) and p.startswith("function-"))]
        full = [*prefix, *loc]
        key = ".".join(str(p) for p in full) or "<document>"
        etype = e["type"]
        if etype == "extra_forbidden":
            names = _fields_at(model, loc)
            close = difflib.get_close_matches(str(loc[-1]), names, n=1, cutoff=0.6) if loc else []
            if close:
                msg = f"unknown key (did you mean {close[0]!r}?)"
            else:
                msg = "unknown key" + (f"; allowed: {', '.join(names)}" if names else "")
        elif etype == "missing":
            msg = "required key is missing"
        else:
            value = e.get("input")
            msg = f"{e['msg'].rstrip('.')}, got {value!r}" if not isinstance(value, dict) else e["msg"]
        line = located.line(full) if located is not None else None
        where = f"{source}:{line}" if line else source
        lines.append(f"{where}: {key}: {msg}")
    extra = f" (and {len(lines) - 1} more)" if len(lines) > 1 else ""
    return lines[0] + extra


def parse_pipeline(data: Any, *, source: str = "<pipeline>", text: str | None = None) -> PipelineConfig:
    """Validate a parsed YAML document as a :class:`PipelineConfig` (plugin params checked later)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top of the pipeline, got {type(data).__name__}")
    try:
        cfg = PipelineConfig.model_validate(data)
    except ValidationError as exc:
        located = _Located(text) if text is not None else None
        raise ConfigError(format_validation_error(exc, PipelineConfig, source=source, located=located)) from None
    cfg._source = source
    cfg._text = text
    return cfg


def load_pipeline(path: str | Path) -> PipelineConfig:
    """Read and validate a pipeline YAML file (structure only; :func:`build_graph` checks the rest)."""
    p = Path(path)
    data, text = load_yaml(p)
    return parse_pipeline(data, source=str(path), text=text)


def source_of(cfg: PipelineConfig) -> tuple[str, _Located | None]:
    """The file a config came from and a line locator for it."""
    text = cfg._text
    return cfg._source, (_Located(text) if text is not None else None)


def validate_params(
    model: type[BaseModel], params: Mapping[str, Any], *, source: str, prefix: Sequence[str | int],
    located: _Located | None = None,
) -> BaseModel:
    """Validate a plugin's params against its schema, errors prefixed with their dotted path."""
    try:
        return model.model_validate(dict(params))
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, model, source=source, prefix=prefix, located=located)) from None

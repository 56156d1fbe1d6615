"""ROS 1 ``.bag`` files and ROS 2 bags (a sqlite3 folder with ``metadata.yaml``, or an ``.mcap`` file).

Opened with rosbags' ``AnyReader``: ROS 1 bags and ROS 2 bags carry their own message definitions;
where a ROS 2 bag has none, the definitions of the latest ROS 2 distribution are used.  Those are parsed
once per reader; each pass over the bag then reads it with rosbags' ROS 1 or ROS 2 ``Reader`` and
deserializes with them.  sensor_msgs/Imu in the standard little-endian CDR layout is unpacked directly
(bit for bit what rosbags gives); every other message is deserialized by rosbags.

Streams (see :class:`~fusionkit.plugins.rosbag.config.RosbagConfig`): ``input.params.topics`` maps
stream names to topics; without it every topic of a readable type is a stream named after its topic.
Readable types (see :data:`~fusionkit.plugins.rosbag.convert.CONVERTERS`): sensor_msgs Imu, Image,
CompressedImage, NavSatFix, LaserScan, MagneticField; nav_msgs/Odometry (a pose stream, plus a twist
stream ``<name>.twist``); geometry_msgs PoseStamped, PoseWithCovarianceStamped, TransformStamped.
``tf2_msgs/TFMessage``: ``/tf_static`` gives the static extrinsics (``frames()``); one transform on
``/tf`` becomes a pose stream with ``input.params.tf_poses``.  Calibration files named in
``input.params.calibration`` (Kalibr, EuRoC sensor.yaml, URDF) add cameras, IMU noise and extrinsics.
Record times are header stamps (``time_source: header``) or the bag's receive times (``bag``).

Bad input:

* the bag cannot be opened, or breaks off while read (a truncated file): ``InputError`` naming the bag
  (and the topic and message number where reading stopped);
* a mapped topic that is not in the bag, or whose message type fusionkit does not read:
  ``InputError`` naming the bag, the topic, and what it has / what is readable;
* a message that cannot be deserialized: ``InputError`` naming bag, topic and message number;
* a NaN/infinite value, a time older than the previous message of the stream, an image that cannot be
  decoded: skipped with a warning and counted in ``skipped`` (``on_bad_record: skip``, the default), or
  an ``InputError`` naming bag, topic and message number (``on_bad_record: error``).
"""

from __future__ import annotations

import logging
import weakref
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from fusionkit.core.node import StreamInfo
from fusionkit.core.types import PoseEstimate, Record
from fusionkit.errors import InputError
from fusionkit.io.calibration import Calibration, read_calibration
from fusionkit.io.recording import RecordGuard
from fusionkit.plugins.rosbag.config import RosbagConfig
from fusionkit.plugins.rosbag.convert import (
    CONVERTERS,
    EXTRA_STREAMS,
    IMU_CDR_TYPES,
    IMU_TYPE,
    TF_TYPE,
    BadMessageError,
    ConvertContext,
    Converter,
    ImuFields,
    frame,
    imu_fields,
    imu_fields_cdr,
    imu_record,
    stamp_ns,
    transform_matrix,
)

log = logging.getLogger(__name__)

_BAG_SUFFIXES = (".bag", ".mcap", ".db3")


@dataclass(frozen=True)
class _Stream:
    name: str
    topic: str
    msgtype: str
    type_name: str
    convert: Converter | None
    count: int | None
    tf_pair: tuple[str, str] | None = None


class _Token:
    """One stream iterator's place in a shared pass."""

    __slots__ = ("__weakref__", "shared", "topic")

    def __init__(self, topic: str) -> None:
        self.topic = topic
        self.shared: _SharedPass | None = None


class _SharedPass:
    """One read of a bag for several stream iterators: each message is queued for every iterator of its topic.

    The scheduler pulls streams in time order, so the queues stay short; a stream iterator that is
    created but left unread while others are read buffers its messages until it is dropped.
    """

    def __init__(self, source: Iterator[tuple[str, int, int, Any]], tokens: list[_Token]) -> None:
        self._source = source
        self._subs: dict[str, list[_Token]] = {}
        for t in tokens:
            self._subs.setdefault(t.topic, []).append(t)
        self._queues: dict[_Token, deque[tuple[int, int, Any]]] = {t: deque() for t in tokens}
        self._done = False
        self._error: InputError | None = None

    def forget(self, token: _Token) -> None:
        self._queues.pop(token, None)
        subs = self._subs.get(token.topic, [])
        if token in subs:
            subs.remove(token)

    def pull(self, token: _Token) -> Iterator[tuple[int, int, Any]]:
        q = self._queues[token]
        while True:
            while q:
                yield q.popleft()
            if self._error is not None:
                raise self._error
            if self._done:
                return
            try:
                topic, t_bag, k, msg = next(self._source)
            except StopIteration:
                self._done = True
                continue
            except InputError as exc:
                self._error = exc
                raise
            for t in self._subs.get(topic, ()):
                self._queues[t].append((t_bag, k, msg))


def _forget(pending: list[_Token], token: _Token) -> None:
    if token in pending:
        pending.remove(token)
    if token.shared is not None:
        token.shared.forget(token)


def _bag_path(source: str) -> Path:
    p = Path(source)
    if p.suffix == ".db3" and p.is_file():
        return p.parent  # a ROS 2 sqlite3 bag is its folder
    return p


class RosbagReader:
    """Reader protocol implementation for ROS 1 and ROS 2 bags."""

    reader_name: ClassVar[str] = "rosbag"
    Config: ClassVar[type[RosbagConfig]] = RosbagConfig
    priority: ClassVar[int] = 10

    @classmethod
    def probe(cls, source: str) -> bool:
        p = Path(source)
        if p.is_file():
            return p.suffix.lower() in _BAG_SUFFIXES
        return p.is_dir() and (p / "metadata.yaml").is_file()

    def __init__(self, source: str, config: RosbagConfig) -> None:
        self.source = source
        self.path = _bag_path(source)
        self.config = config
        self.guard = RecordGuard(config.on_bad_record)
        reader = self._open_any()
        try:
            self._topics: dict[str, tuple[str, int]] = {}
            for c in reader.connections:
                mt, n = self._topics.get(c.topic, (c.msgtype, 0))
                self._topics[c.topic] = (mt, n + int(c.msgcount))
            self._span = (int(reader.start_time), int(reader.end_time)) if reader.message_count else None
            self.is_ros2 = bool(getattr(reader, "is2", False))
            # the bag's message definitions, parsed once: every later pass deserializes with them (and
            # keeps the deserializers rosbags generates for them) instead of parsing them again
            self._typestore = reader.typestore
        finally:
            reader.close()
        #: topic -> message type of the topics no stream can be read from
        self.unsupported: dict[str, str] = {}
        self._streams = self._build_streams()
        for name in config.truth:
            if name not in self._streams:
                raise InputError(f"{self.path}: input.params.truth names {name!r}, which is not a stream "
                                 f"(streams: {', '.join(self._streams) or 'none'})")
        #: iterators created but not started yet: they join the next shared pass over the bag
        self._pending: list[_Token] = []
        self._static = self._read_static()
        self._calib = Calibration()
        for f in config.calibration:
            cp = Path(f) if Path(f).is_absolute() else self.path.parent / f
            if not cp.is_file():
                raise InputError(f"{self.path}: input.params.calibration: no such file {f!r}")
            self._calib = self._calib.merge(read_calibration(cp))

    # -- opening -----------------------------------------------------------------------------------

    def _open_any(self) -> Any:
        """rosbags' ``AnyReader``, open: connections, times and the bag's message definitions."""
        from rosbags.highlevel import AnyReader

        if not self.path.exists():
            raise InputError(f"{self.path}: no such bag")
        try:
            reader = AnyReader([self.path], default_typestore=_default_typestore())
            reader.open()
        except Exception as exc:  # rosbags raises several types (ReaderError, struct.error, ...)
            raise InputError(f"{self.path}: cannot open as a ROS bag: {_one_line(exc)}") from None
        return reader

    def _open(self) -> Any:
        """rosbags' ROS 1 or ROS 2 reader, open, for one pass (messages are deserialized with ``_typestore``)."""
        from rosbags.rosbag1 import Reader as Reader1
        from rosbags.rosbag2 import Reader as Reader2

        if not self.path.exists():
            raise InputError(f"{self.path}: no such bag")
        try:
            reader = (Reader2 if self.is_ros2 else Reader1)(self.path)
            reader.open()
        except Exception as exc:
            raise InputError(f"{self.path}: cannot open as a ROS bag: {_one_line(exc)}") from None
        return reader

    def _resolve(self, topic: str) -> str | None:
        if topic in self._topics:
            return topic
        alt = topic[1:] if topic.startswith("/") else "/" + topic
        return alt if alt in self._topics else None

    def _build_streams(self) -> dict[str, _Stream]:
        c = self.config
        out: dict[str, _Stream] = {}

        def add(name: str, topic: str) -> None:
            mt, n = self._topics[topic]
            type_name, conv = CONVERTERS[mt]
            out[name] = _Stream(name, topic, mt, type_name, conv, n)
            if mt in EXTRA_STREAMS:
                suffix, tname, conv2 = EXTRA_STREAMS[mt]
                out[name + suffix] = _Stream(name + suffix, topic, mt, tname, conv2, n)

        if c.topics:
            for name, want in c.topics.items():
                topic = self._resolve(want)
                if topic is None:
                    raise InputError(f"{self.path}: input.params.topics.{name}: no topic {want!r} in the bag "
                                     f"(topics: {', '.join(sorted(self._topics)) or 'none'})")
                mt = self._topics[topic][0]
                if mt == TF_TYPE:
                    raise InputError(f"{self.path}: input.params.topics.{name}: {topic!r} carries {mt}; "
                                     "read one transform of it with input.params.tf_poses")
                if mt not in CONVERTERS:
                    raise InputError(f"{self.path}: input.params.topics.{name}: topic {topic!r} carries {mt}, "
                                     f"a message type fusionkit does not read (readable: "
                                     f"{', '.join(sorted(CONVERTERS))})")
                add(name, topic)
        else:
            for topic, (mt, _) in sorted(self._topics.items()):
                if mt in CONVERTERS:
                    add(topic, topic)
                elif mt != TF_TYPE:
                    self.unsupported[topic] = mt
            if self.unsupported:
                log.warning("%s: topics of types fusionkit does not read are left out: %s", self.path,
                            ", ".join(f"{t} ({m})" for t, m in sorted(self.unsupported.items())))
        if c.tf_poses:
            tf_topic = self._resolve("/tf")
            if tf_topic is None:
                raise InputError(f"{self.path}: input.params.tf_poses needs a /tf topic, and the bag has none")
            for name, decl in c.tf_poses.items():
                out[name] = _Stream(name, tf_topic, TF_TYPE, "pose", None, None,
                                    (frame(decl.parent), frame(decl.child)))
        return out

    def _read_static(self) -> list[tuple[str, str, Any]]:
        topic = self._resolve("/tf_static")
        if topic is None:
            return []
        found: dict[tuple[str, str], Any] = {}
        for k, (_, _, msg) in enumerate(self._messages(topic), 1):
            for tf in msg.transforms:
                try:
                    found[(frame(tf.header.frame_id), frame(tf.child_frame_id))] = transform_matrix(tf.transform)
                except BadMessageError as exc:
                    self.guard.bad("/tf_static", "bad_message", f"{self.path}: {topic} message {k}", str(exc))
        return [(p, c, T) for (p, c), T in found.items()]

    # -- reading -----------------------------------------------------------------------------------

    def _messages(self, topic: str) -> Iterator[tuple[int, int, Any]]:
        """``(bag time ns, message number, deserialized message)`` of one topic, with errors named."""
        for _, t_bag, k, msg in self._messages_multi({topic}):
            yield t_bag, k, msg

    def _messages_multi(self, topics: set[str]) -> Iterator[tuple[str, int, int, Any]]:
        """``(topic, bag time ns, message number in its topic, message)`` of several topics in bag order.

        A message is what rosbags deserializes, except on sensor_msgs/Imu topics: there it is the
        :data:`~fusionkit.plugins.rosbag.convert.ImuFields` tuple (see :func:`_decoder`).
        """
        reader = self._open()
        try:
            conns = [c for c in reader.connections if c.topic in topics]
            decoders = {id(c): _decoder(self._typestore, self.is_ros2, c) for c in conns}
            it = reader.messages(connections=conns)
            counts = dict.fromkeys(topics, 0)
            while True:
                try:
                    conn, t_bag, raw = next(it)
                except StopIteration:
                    return
                except Exception as exc:
                    done = ", ".join(f"{t} {n}" for t, n in sorted(counts.items()))
                    raise InputError(f"{self.path}: reading stopped after messages {done} "
                                     f"(truncated or corrupt bag?): {_one_line(exc)}") from None
                k = counts[conn.topic] = counts[conn.topic] + 1
                try:
                    msg = decoders[id(conn)](raw)
                except Exception as exc:
                    raise InputError(f"{self.path}: {conn.topic} message {k}: cannot deserialize {conn.msgtype}: "
                                     f"{_one_line(exc)}") from None
                yield conn.topic, t_bag, k, msg
        finally:
            reader.close()

    def _demuxed(self, token: _Token) -> Iterator[tuple[int, int, Any]]:
        """The messages of ``token``'s stream, from one pass shared by every stream opened before it starts."""
        if token.shared is None:
            group = [t for t in self._pending if t.shared is None]
            self._pending.clear()
            shared = _SharedPass(self._messages_multi({t.topic for t in group}), group)
            for t in group:
                t.shared = shared
        assert token.shared is not None
        yield from token.shared.pull(token)

    def _records(self, s: _Stream, messages: Iterator[tuple[int, int, Any]]) -> Iterator[tuple[int, Record]]:
        if s.msgtype == IMU_TYPE:
            return self._imu_records(messages)
        return self._converted(s, messages)

    def _imu_records(self, messages: Iterator[tuple[int, int, ImuFields]]) -> Iterator[tuple[int, Record]]:
        # the high-rate case: no converter context, no per-message branches
        if self.config.time_source == "header":
            for _, k, f in messages:
                yield k, imu_record(f, f[0])
        else:
            for t_bag, k, f in messages:
                yield k, imu_record(f, t_bag)

    def _converted(self, s: _Stream, messages: Iterator[tuple[int, int, Any]]) -> Iterator[tuple[int, Record]]:
        ctx = ConvertContext(s.name, self.config.body_frame, self.config.image_mode)
        header_time = self.config.time_source == "header"
        conv = s.convert
        assert conv is not None
        for t_bag, k, msg in messages:
            t_ns = stamp_ns(msg.header.stamp) if header_time else t_bag
            try:
                rec = conv(msg, t_ns, ctx)
            except BadMessageError as exc:
                self.guard.bad(s.name, "bad_message", f"{self.path}: {s.topic} message {k}", str(exc))
                continue
            yield k, rec

    def _tf_records(self, s: _Stream, messages: Iterator[tuple[int, int, Any]]) -> Iterator[tuple[int, Record]]:
        assert s.tf_pair is not None
        parent, child = s.tf_pair
        header_time = self.config.time_source == "header"
        for t_bag, k, msg in messages:
            for tf in msg.transforms:
                if frame(tf.header.frame_id) != parent or frame(tf.child_frame_id) != child:
                    continue
                tr, rot = tf.transform.translation, tf.transform.rotation
                t_ns = stamp_ns(tf.header.stamp) if header_time else t_bag
                yield k, PoseEstimate(t_ns, np.array([tr.x, tr.y, tr.z]), np.array([rot.x, rot.y, rot.z, rot.w]),
                                      parent, child)

    # -- protocol ----------------------------------------------------------------------------------

    def streams(self) -> Mapping[str, StreamInfo]:
        truth = set(self.config.truth)
        return {
            n: StreamInfo(n, s.type_name, s.count, None, is_truth=n in truth,
                          description=f"{s.topic} ({s.msgtype})" if s.tf_pair is None
                          else f"{s.topic}: {s.tf_pair[0]} -> {s.tf_pair[1]}")
            for n, s in self._streams.items()
        }

    def iter_stream(self, name: str) -> Iterator[Record]:
        s = self._streams.get(name)
        if s is None:
            raise InputError(f"{self.path}: no stream {name!r} (streams: {', '.join(self._streams) or 'none'})")
        token = _Token(s.topic)
        self._pending.append(token)
        messages = self._demuxed(token)
        weakref.finalize(messages, _forget, self._pending, token)  # an iterator dropped unread stops buffering
        items = self._tf_records(s, messages) if s.tf_pair is not None else self._records(s, messages)
        topic = s.topic
        return self.guard.filter(name, items, lambda k: f"{self.path}: {topic} message {k}")

    def frames(self) -> list[tuple[str, str, Any]]:
        pairs = {(p, c) for p, c, _ in self._calib.extrinsics}
        return [e for e in self._static if (e[0], e[1]) not in pairs] + list(self._calib.extrinsics)

    def calibration(self) -> Calibration:
        """What the ``calibration`` files say (cameras, IMU noise, extrinsics)."""
        return self._calib

    def span_ns(self) -> tuple[int, int] | None:
        return self._span

    def close(self) -> None:
        pass  # every iteration opens and closes its own rosbags reader

    @property
    def skipped(self) -> dict[str, dict[str, int]]:
        """Records skipped so far, per stream and reason."""
        return self.guard.skipped

    @property
    def topics(self) -> dict[str, tuple[str, int]]:
        """Every topic of the bag: message type and count."""
        return dict(self._topics)

    @property
    def other_topics(self) -> dict[str, tuple[str, int]]:
        """The topics no stream reads (/tf, /tf_static, unreadable types, unmapped topics)."""
        used = {s.topic for s in self._streams.values()}
        return {t: v for t, v in sorted(self._topics.items()) if t not in used}


_TYPESTORE: list[Any] = []


def _default_typestore() -> Any:
    """The latest ROS 2 distribution's message definitions, built once (building takes ~0.2 s)."""
    if not _TYPESTORE:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE.append(get_typestore(Stores.LATEST))
    return _TYPESTORE[0]


def _decoder(typestore: Any, ros2: bool, conn: Any) -> Callable[[bytes], Any]:
    """How the messages of ``conn`` are decoded: rosbags' deserializer, except for sensor_msgs/Imu.

    Imu messages become :data:`~fusionkit.plugins.rosbag.convert.ImuFields`.  In a ROS 2 CDR bag whose
    Imu, Header, Time, Quaternion and Vector3 definitions are those of rosbags' default store, the
    fields are unpacked straight from the bytes (:func:`~fusionkit.plugins.rosbag.convert.imu_fields_cdr`,
    several times faster than building rosbags' nested objects); any message that does not fit that
    layout exactly, and every other bag, goes through rosbags.
    """
    deserialize = typestore.deserialize_cdr if ros2 else typestore.deserialize_ros1
    msgtype = conn.msgtype
    if msgtype != IMU_TYPE:
        return lambda raw: deserialize(raw, msgtype)
    if ros2 and _standard_cdr_imu(typestore, conn):
        return lambda raw: imu_fields_cdr(raw) or imu_fields(deserialize(raw, msgtype))
    return lambda raw: imu_fields(deserialize(raw, msgtype))


def _standard_cdr_imu(typestore: Any, conn: Any) -> bool:
    if getattr(conn.ext, "serialization_format", None) != "cdr":
        return False
    have, want = typestore.fielddefs, _default_typestore().fielddefs
    return all(t in want and have.get(t) == want[t] for t in IMU_CDR_TYPES)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__

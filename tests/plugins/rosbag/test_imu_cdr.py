"""The sensor_msgs/Imu CDR fast path: bit for bit what rosbags' ``deserialize_cdr`` gives, or rosbags itself."""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Reader2
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import fusionkit.plugins.rosbag.reader as reader_mod
from fusionkit.core.types import ImuSample
from fusionkit.errors import InputError
from fusionkit.plugins.rosbag.config import RosbagConfig
from fusionkit.plugins.rosbag.convert import IMU_TYPE, imu_fields, imu_fields_cdr
from fusionkit.plugins.rosbag.reader import RosbagReader

ROS2 = get_typestore(Stores.LATEST)


def _bits(f: Any) -> tuple[Any, ...]:
    """ImuFields with every float as its 8 bytes (so -0.0 != 0.0 and NaN == NaN)."""
    t, fid, g, a, o = f
    return (t, fid, struct.pack("<3d", *g), struct.pack("<3d", *a), None if o is None else struct.pack("<4d", *o))


def _rec_bits(r: Any) -> tuple[Any, ...]:
    o = r.orientation_quat_xyzw
    return (r.t_ns, r.frame_id, r.gyro_rad_s.dtype, r.gyro_rad_s.tobytes(), r.accel_m_s2.tobytes(),
            None if o is None else o.tobytes())


def _to_ros2(src: Path, out: Path, plugin: Any, *, little_endian: bool = True) -> Path:
    """The /imu/data topic of a real ROS 1 bag, re-serialized as CDR into a ROS 2 bag."""
    with AnyReader([src]) as r:
        conns = [c for c in r.connections if c.topic == "/imu/data"]
        msgs = [(t, r.deserialize(raw, c.msgtype)) for c, t, raw in r.messages(connections=conns)]
    with Writer(out, version=8, storage_plugin=plugin) as w:
        conn = w.add_connection("/imu/data", IMU_TYPE, typestore=ROS2)
        for t, msg in msgs:
            w.write(conn, t, ROS2.serialize_cdr(msg, IMU_TYPE, little_endian=little_endian))
    return out


def _count_fallbacks(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = reader_mod.imu_fields

    def counted(msg: Any) -> Any:
        calls.append(1)
        return real(msg)

    monkeypatch.setattr(reader_mod, "imu_fields", counted)
    return calls


@pytest.mark.parametrize("bag", ["test1.bag", "test2.bag"])
def test_fast_path_equals_rosbags_on_every_real_imu_message(shared_data: Callable[[str], Path], tmp_path: Path,
                                                          bag: str, monkeypatch: pytest.MonkeyPatch) -> None:
    src = shared_data("robot_localization_bags") / bag
    fallbacks = _count_fallbacks(monkeypatch)
    for name, plugin in (("sqlite3", StoragePlugin.SQLITE3), ("mcap", StoragePlugin.MCAP)):
        path = _to_ros2(src, tmp_path / name, plugin)
        with Reader2(path) as r:
            raws = [raw for _, _, raw in r.messages()]
        msgs = [ROS2.deserialize_cdr(raw, IMU_TYPE) for raw in raws]
        assert len(raws) == {"test1.bag": 11865, "test2.bag": 3061}[bag]  # SOURCE.md
        # every message: the hand decoder gives rosbags' values, bit for bit
        for raw, msg in zip(raws, msgs, strict=True):
            f = imu_fields_cdr(raw)
            assert f is not None and _bits(f) == _bits(imu_fields(msg))
        # and the reader, which takes that path (no rosbags fallback), gives the records rosbags' messages give
        got: list[Any] = list(RosbagReader(str(path), RosbagConfig(topics={"imu": "/imu/data"})).iter_stream("imu"))
        assert fallbacks == []
        want = [ImuSample(f[0], np.array(f[2]), np.array(f[3]), f[1], None if f[4] is None else np.array(f[4]))
                for f in map(imu_fields, msgs)]
        assert [_rec_bits(r) for r in got] == [_rec_bits(w) for w in want]
        first: Any = msgs[0]
        assert got[0].frame_id == first.header.frame_id.lstrip("/") != ""


def test_anything_else_goes_through_rosbags(shared_data: Callable[[str], Path], tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    src = shared_data("robot_localization_bags") / "test2.bag"
    little = _to_ros2(src, tmp_path / "le", StoragePlugin.SQLITE3)
    big = _to_ros2(src, tmp_path / "be", StoragePlugin.SQLITE3, little_endian=False)
    with Reader2(big) as r:
        raw_be = next(r.messages())[2]
    assert raw_be[:2] == b"\x00\x00" and imu_fields_cdr(raw_be) is None
    fallbacks = _count_fallbacks(monkeypatch)
    cfg = RosbagConfig(topics={"imu": "/imu/data"})
    got_be = [_rec_bits(r) for r in RosbagReader(str(big), cfg).iter_stream("imu")]
    assert len(fallbacks) == 3061  # every big-endian message went through rosbags
    assert got_be == [_rec_bits(r) for r in RosbagReader(str(little), cfg).iter_stream("imu")]

    with Reader2(little) as r:
        raw = bytes(next(r.messages())[2])
    assert imu_fields_cdr(raw) is not None
    n = struct.unpack_from("<I", raw, 12)[0]
    no_nul = bytearray(raw)
    no_nul[16 + n - 1] = ord("x")
    bad_utf8 = bytearray(raw)
    bad_utf8[16] = 0xFF
    for odd in (raw[:-8], raw + b"\x00" * 4, raw[:12], bytes(no_nul), bytes(bad_utf8), b"\x01\x01" + raw[2:]):
        assert imu_fields_cdr(odd) is None
    assert imu_fields_cdr(raw + b"\x00" * 3) is not None  # rosbags allows up to 3 bytes of padding too

    # a damaged message: the fast path declines it and rosbags' error is reported as before
    cut = tmp_path / "cut"
    with Writer(cut, version=8) as w:
        conn = w.add_connection("/imu/data", IMU_TYPE, typestore=ROS2)
        w.write(conn, 1, raw)
        w.write(conn, 2, raw[:-40])
    with pytest.raises(InputError, match=r"cut: /imu/data message 2: cannot deserialize sensor_msgs/msg/Imu"):
        list(RosbagReader(str(cut), cfg).iter_stream("imu"))


def test_ros1_bags_are_read_by_rosbags(shared_data: Callable[[str], Path], monkeypatch: pytest.MonkeyPatch) -> None:
    fallbacks = _count_fallbacks(monkeypatch)
    bag = shared_data("robot_localization_bags") / "test2.bag"
    n = sum(1 for _ in RosbagReader(str(bag), RosbagConfig(topics={"imu": "/imu/data"})).iter_stream("imu"))
    assert n == len(fallbacks) == 3061

"""Reader throughput against the bare library loop on the same data, side by side in one run.

* IMU messages per second from a ROS 2 bag (sqlite3 and mcap): ``RosbagReader.iter_stream`` (rosbags
  deserialization + ImuSample + bad-record checks) against a bare rosbags ``AnyReader`` loop that only
  deserializes.  The ROS 2 bags are made at start from the real Husky IMU of
  ``robot_localization_bags/test1.bag`` (11865 messages), re-serialized as CDR with rosbags.
* Frames per second from an EuRoC folder: ``EurocReader.iter_stream("cam0")`` against a bare
  ``cv2.imread(..., IMREAD_GRAYSCALE)`` loop over the same ``data.csv`` rows (euroc_v101_micro).

"open + read" includes opening the recording (sensor.yaml files, bag metadata); "read" times only the
iteration of an already opened reader (the baseline loops still open their file: the rosbags loop its
bag, the imread loop its data.csv).

Run: ``.venv/bin/python benchmarks/bench_io.py [--repeats 5]``.  Each figure is the median over the
repeats; ours and the baseline alternate, so machine load hits both alike.  Ratio = ours / baseline
throughput (1.0 = no overhead).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _shared() -> Path:
    from fusionkit.testing.pytest_plugin import shared_data_root

    return shared_data_root()


def make_ros2_imu_bags(src: Path, out: Path) -> dict[str, Path]:
    """The /imu/data topic of a ROS 1 bag, rewritten as ROS 2 sqlite3 and mcap bags."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.LATEST)
    with AnyReader([src]) as r:
        conns = [c for c in r.connections if c.topic == "/imu/data"]
        msgs = [(t, r.deserialize(raw, c.msgtype)) for c, t, raw in r.messages(connections=conns)]
    bags = {}
    for name, plugin in (("sqlite3", StoragePlugin.SQLITE3), ("mcap", StoragePlugin.MCAP)):
        path = out / f"imu_{name}"
        with Writer(path, version=8, storage_plugin=plugin) as w:
            conn = w.add_connection("/imu/data", "sensor_msgs/msg/Imu", typestore=store)
            for t, msg in msgs:
                w.write(conn, t, store.serialize_cdr(msg, "sensor_msgs/msg/Imu"))
        bags[name] = path
    return bags


def bare_rosbags(path: Path) -> int:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    n = 0
    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as r:
        conns = [c for c in r.connections if c.topic == "/imu/data"]
        for c, _, raw in r.messages(connections=conns):
            r.deserialize(raw, c.msgtype)
            n += 1
    return n


def open_rosbag(path: Path) -> Any:
    from fusionkit.plugins.rosbag.config import RosbagConfig
    from fusionkit.plugins.rosbag.reader import RosbagReader

    return RosbagReader(str(path), RosbagConfig(topics={"imu": "/imu/data"}))


def ours_rosbag(path: Path, reader: Any = None) -> int:
    """Open (unless ``reader`` is given) and read every IMU record."""
    reader = reader if reader is not None else open_rosbag(path)
    return sum(1 for _ in reader.iter_stream("imu"))


def bare_imread(root: Path) -> int:
    import cv2

    mav0 = root / "mav0" / "cam0"
    n = 0
    for line in (mav0 / "data.csv").read_text().splitlines():
        if not line or line.startswith("#"):
            continue
        img = cv2.imread(str(mav0 / "data" / line.split(",")[1].strip()), cv2.IMREAD_GRAYSCALE)
        n += img is not None
    return n


def open_euroc(root: Path) -> Any:
    from fusionkit.plugins.euroc.config import EurocConfig
    from fusionkit.plugins.euroc.reader import EurocReader

    return EurocReader(str(root), EurocConfig())


def ours_euroc(root: Path, reader: Any = None) -> int:
    """Open (unless ``reader`` is given: then only the frames are read) and decode every cam0 frame."""
    reader = reader if reader is not None else open_euroc(root)
    return sum(1 for _ in reader.iter_stream("cam0"))


def side_by_side(ours: Callable[[], int], base: Callable[[], int], repeats: int, inner: int = 1
                 ) -> tuple[float, float, int]:
    """Median items/s of ``ours`` and ``base``, alternating runs."""
    r_ours: list[float] = []
    r_base: list[float] = []
    n = 0
    for _ in range(repeats):
        for fn, acc in ((base, r_base), (ours, r_ours)):
            t0 = time.perf_counter()
            n = sum(fn() for _ in range(inner))
            acc.append(n / (time.perf_counter() - t0))
    return statistics.median(r_ours), statistics.median(r_base), n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    shared = _shared()
    bag1 = shared / "robot_localization_bags" / "test1.bag"
    euroc = shared / "euroc_v101_micro"
    if not bag1.exists() or not euroc.exists():
        print(f"benchmark data not found under {shared}", file=sys.stderr)
        return 1
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        bags = make_ros2_imu_bags(bag1, Path(tmp))
        for name, path in bags.items():
            o, b, n = side_by_side(lambda p=path: ours_rosbag(p), lambda p=path: bare_rosbags(p), args.repeats)
            rows.append((f"IMU msgs/s, ROS 2 {name} bag, open + read ({n} msgs)", o, b))
            opened = open_rosbag(path)
            o, b, n = side_by_side(lambda p=path, r=opened: ours_rosbag(p, r), lambda p=path: bare_rosbags(p),
                                   args.repeats)
            rows.append((f"IMU msgs/s, ROS 2 {name} bag, read ({n} msgs)", o, b))
    o, b, n = side_by_side(lambda: ours_euroc(euroc), lambda: bare_imread(euroc), args.repeats, inner=5)
    rows.append((f"EuRoC frames/s, cam0 752x480, open + read ({n} frames)", o, b))
    opened_e = open_euroc(euroc)
    o, b, n = side_by_side(lambda: ours_euroc(euroc, opened_e), lambda: bare_imread(euroc), args.repeats, inner=5)
    rows.append((f"EuRoC frames/s, cam0 752x480, read ({n} frames)", o, b))
    w = max(len(r[0]) for r in rows)
    print(f"{'figure':<{w}}  {'fusionkit':>10}  {'baseline':>10}  {'ratio':>6}")
    for label, o, b in rows:
        print(f"{label:<{w}}  {o:>10.0f}  {b:>10.0f}  {o / b:>6.2f}")
    print(f"(median of {args.repeats} alternating runs; baseline = bare rosbags AnyReader deserialize loop / "
          "bare cv2.imread loop)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

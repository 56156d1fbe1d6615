"""Reader throughput against the bare library loop on the same data, side by side in one run.

* IMU messages per second from ROS 2 bags (sqlite3 and mcap): ``RosbagReader.iter_stream`` (ImuSample
  records with the NaN / time-order checks) against the barest rosbags loop that only deserializes:
  ``rosbags.rosbag2.Reader.messages()`` + ``Typestore.deserialize_cdr`` with a typestore built once,
  outside the timing.  ../shared/data holds no ROS 2 bag with IMU messages, so the ROS 2 bags are made
  at start from the real IMU topics of ``robot_localization_bags/test1.bag`` (Husky, 11865 messages)
  and ``test2.bag`` (Jackal, 3061), re-serialized as CDR with rosbags.
* Odometry messages per second from the real ROS 2 bag ``evo_test_data/nav2_turtlebot.mcap`` (/odom,
  2639 messages): the general path (rosbags deserialization + converter), against the same bare loop.
* Frames per second from an EuRoC folder: ``EurocReader.iter_stream("cam0")`` against a bare
  ``cv2.imread(..., IMREAD_GRAYSCALE)`` loop over the same ``data.csv`` rows (euroc_v101_micro).

"open + read" includes opening the recording (sensor.yaml files, bag metadata); "read" times only the
iteration of an already opened reader (the baseline loops still open their file: the rosbags loop its
bag, the imread loop its data.csv).

Run: ``.venv/bin/python benchmarks/bench_io.py [--repeats 7]``.  Ours and the baseline alternate, so
machine load hits both alike.  Each throughput is the median over the repeats; ratio = ours / baseline
throughput (1.0 = no overhead, above 1 = faster than the bare loop), with the range of the per-repeat
ratios beside it.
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


def make_ros2_imu_bags(src: Path, out: Path, topic: str = "/imu/data") -> dict[str, Path]:
    """The IMU topic of a ROS 1 bag, rewritten as ROS 2 sqlite3 and mcap bags."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.LATEST)
    with AnyReader([src]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        msgs = [(t, r.deserialize(raw, c.msgtype)) for c, t, raw in r.messages(connections=conns)]
    bags = {}
    for name, plugin in (("sqlite3", StoragePlugin.SQLITE3), ("mcap", StoragePlugin.MCAP)):
        path = out / f"{src.stem}_imu_{name}"
        with Writer(path, version=8, storage_plugin=plugin) as w:
            conn = w.add_connection(topic, "sensor_msgs/msg/Imu", typestore=store)
            for t, msg in msgs:
                w.write(conn, t, store.serialize_cdr(msg, "sensor_msgs/msg/Imu"))
        bags[name] = path
    return bags


_STORE: list[Any] = []


def _store() -> Any:
    if not _STORE:
        from rosbags.typesys import Stores, get_typestore

        _STORE.append(get_typestore(Stores.LATEST))
    return _STORE[0]


def bare_rosbags(path: Path, topic: str) -> int:
    """The bare loop: rosbags' ROS 2 reader and CDR deserializer, nothing else."""
    from rosbags.rosbag2 import Reader

    store = _store()
    deserialize = store.deserialize_cdr
    n = 0
    with Reader(path) as r:
        conns = [c for c in r.connections if c.topic == topic]
        for c, _, raw in r.messages(connections=conns):
            deserialize(raw, c.msgtype)
            n += 1
    return n


def open_rosbag(path: Path, topic: str) -> Any:
    from fusionkit.plugins.rosbag.config import RosbagConfig
    from fusionkit.plugins.rosbag.reader import RosbagReader

    return RosbagReader(str(path), RosbagConfig(topics={"s": topic}))


def ours_rosbag(path: Path, topic: str, reader: Any = None) -> int:
    """Open (unless ``reader`` is given) and read every record of the topic's stream."""
    reader = reader if reader is not None else open_rosbag(path, topic)
    return sum(1 for _ in reader.iter_stream("s"))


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
                 ) -> tuple[float, float, float, float, int]:
    """Median items/s of ``ours`` and ``base`` over alternating runs, and the range of the per-run ratios."""
    ours(), base()  # warm both (imports, generated deserializers, file cache)
    r_ours: list[float] = []
    r_base: list[float] = []
    n = 0
    for _ in range(repeats):
        for fn, acc in ((base, r_base), (ours, r_ours)):
            t0 = time.perf_counter()
            n = sum(fn() for _ in range(inner))
            acc.append(n / (time.perf_counter() - t0))
    ratios = [o / b for o, b in zip(r_ours, r_base, strict=True)]
    return statistics.median(r_ours), statistics.median(r_base), min(ratios), max(ratios), n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    shared = _shared()
    husky = shared / "robot_localization_bags"
    nav2 = shared / "evo_test_data" / "nav2_turtlebot.mcap"
    euroc = shared / "euroc_v101_micro"
    if not husky.exists() or not nav2.exists() or not euroc.exists():
        print(f"benchmark data not found under {shared}", file=sys.stderr)
        return 1
    rows: list[tuple[str, tuple[float, float, float, float, int]]] = []

    def bag_rows(what: str, path: Path, topic: str) -> None:
        rows.append((f"{what}, open + read", side_by_side(lambda: ours_rosbag(path, topic),
                                                          lambda: bare_rosbags(path, topic), args.repeats)))
        opened = open_rosbag(path, topic)
        rows.append((f"{what}, read", side_by_side(lambda: ours_rosbag(path, topic, opened),
                                                   lambda: bare_rosbags(path, topic), args.repeats)))

    with tempfile.TemporaryDirectory() as tmp:
        for src in ("test1.bag", "test2.bag"):
            for name, path in make_ros2_imu_bags(husky / src, Path(tmp)).items():
                bag_rows(f"IMU msgs/s, ROS 2 {name} from {src}", path, "/imu/data")
    bag_rows("Odometry msgs/s, nav2_turtlebot.mcap /odom", nav2, "/odom")
    rows.append(("EuRoC frames/s, cam0 752x480, open + read",
                 side_by_side(lambda: ours_euroc(euroc), lambda: bare_imread(euroc), args.repeats, inner=5)))
    opened_e = open_euroc(euroc)
    rows.append(("EuRoC frames/s, cam0 752x480, read",
                 side_by_side(lambda: ours_euroc(euroc, opened_e), lambda: bare_imread(euroc), args.repeats,
                              inner=5)))
    w = max(len(label) for label, _ in rows) + 10
    print(f"{'figure':<{w}}  {'fusionkit':>10}  {'baseline':>10}  {'ratio':>6}  {'range':>11}")
    for label, (o, b, lo, hi, n) in rows:
        print(f"{label + f' ({n})':<{w}}  {o:>10.0f}  {b:>10.0f}  {o / b:>6.2f}  {lo:>5.2f}-{hi:<5.2f}")
    print(f"(medians of {args.repeats} alternating runs; (n) = items per run; baseline = bare rosbags "
          "rosbag2.Reader + deserialize_cdr loop / bare cv2.imread loop)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

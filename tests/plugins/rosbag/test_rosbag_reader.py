"""The ``rosbag`` reader on the real bags in ../shared/data, checked against rosbags used directly."""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag2 import Reader as Reader2
from rosbags.typesys import Stores, get_typestore

from fusionkit.core.types import CameraFrame, GpsFix, ImuSample, PoseEstimate, TwistEstimate
from fusionkit.errors import InputError
from fusionkit.plugins.rosbag.config import RosbagConfig
from fusionkit.plugins.rosbag.reader import RosbagReader

ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.LATEST)


def _direct(path: Path, topic: str) -> list[Any]:
    """Every message of ``topic``, deserialized by rosbags without fusionkit."""
    if path.suffix == ".bag":
        with Reader1(path) as r:
            conns = [c for c in r.connections if c.topic == topic]
            return [ROS1.deserialize_ros1(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)]
    with Reader2(path) as r2:
        conns2 = [c for c in r2.connections if c.topic == topic]
        return [ROS2.deserialize_cdr(raw, c.msgtype) for c, _, raw in r2.messages(connections=conns2)]


def _counts(path: Path) -> Counter[str]:
    with Reader1(path) as r:
        return Counter(c.topic for c, _, _ in r.messages())


def _t(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def test_husky_bag_imu_odometry_gps(shared_data) -> None:  # type: ignore[no-untyped-def]
    bag = shared_data("robot_localization_bags") / "test1.bag"
    assert RosbagReader.probe(str(bag))
    r = RosbagReader(str(bag), RosbagConfig(topics={"imu": "/imu/data", "odom": "/husky_velocity_controller/odom",
                                                    "gps": "/fix"}))
    st = r.streams()
    assert {k: v.type_name for k, v in st.items()} == {"imu": "imu", "odom": "pose", "odom.twist": "twist",
                                                      "gps": "gps"}
    counts = _counts(bag)
    assert (counts["/imu/data"], counts["/husky_velocity_controller/odom"], counts["/fix"]) == (11865, 3952, 989)
    assert st["imu"].count == counts["/imu/data"] and st["gps"].count == counts["/fix"]
    imu = list(r.iter_stream("imu"))
    direct = _direct(bag, "/imu/data")
    assert len(imu) == len(direct) == 11865
    for rec, msg in ((imu[0], direct[0]), (imu[-1], direct[-1])):
        assert isinstance(rec, ImuSample) and rec.t_ns == _t(msg.header.stamp)
        np.testing.assert_array_equal(rec.accel_m_s2, [msg.linear_acceleration.x, msg.linear_acceleration.y,
                                                       msg.linear_acceleration.z])
        assert rec.frame_id == "imu_link"
    # SOURCE.md: gravity on +y of imu_link, mean about [-0.22, 9.79, 0.08]
    acc = np.array([s.accel_m_s2 for s in imu])
    assert 9.6 < acc[:, 1].mean() < 9.9
    gps = list(r.iter_stream("gps"))
    dg = _direct(bag, "/fix")
    assert len(gps) == 989 and isinstance(gps[-1], GpsFix)
    assert (gps[-1].latitude_deg, gps[-1].longitude_deg) == (dg[-1].latitude, dg[-1].longitude)
    assert gps[0].frame_id == "gps"  # ROS 1 '/gps' without its leading slash
    tw = list(r.iter_stream("odom.twist"))
    do = _direct(bag, "/husky_velocity_controller/odom")
    assert isinstance(tw[100], TwistEstimate) and tw[100].linear_m_s[0] == do[100].twist.twist.linear.x
    assert r.frames() == []  # no /tf_static in this bag
    assert r.skipped == {}


def test_ros1_pose_topics_with_a_truth_stream(shared_data) -> None:  # type: ignore[no-untyped-def]
    bag = shared_data("evo_test_data") / "ROS_example.bag"
    r = RosbagReader(str(bag), RosbagConfig(topics={"gt": "groundtruth", "est": "S-PTAM"}, truth=["gt"]))
    st = r.streams()
    assert st["gt"].is_truth and not st["est"].is_truth
    gt = list(r.iter_stream("gt"))
    direct = _direct(bag, "groundtruth")
    assert len(gt) == len(direct) == 12765
    last = direct[-1]
    assert isinstance(gt[-1], PoseEstimate) and gt[-1].t_ns == _t(last.header.stamp)
    np.testing.assert_array_equal(gt[-1].p_m, [last.pose.position.x, last.pose.position.y, last.pose.position.z])
    assert sum(1 for _ in r.iter_stream("est")) == 5439
    # both streams can be read at the same time (the scheduler interleaves them)
    a, b = r.iter_stream("gt"), r.iter_stream("est")
    assert next(a).t_ns == gt[0].t_ns and next(b).t_ns > 0 and next(a).t_ns == gt[1].t_ns


def test_tf_in_ros1_and_ros2_sqlite3_bags_agree(shared_data) -> None:  # type: ignore[no-untyped-def]
    d = shared_data("evo_test_data")
    direct = _direct(d / "tf_example", "/tf")
    pairs = Counter((tf.header.frame_id, tf.child_frame_id) for m in direct for tf in m.transforms)
    (parent, child), n = pairs.most_common(1)[0]
    cfg = RosbagConfig(tf_poses={"mocap": {"parent": parent, "child": child}}, truth=["mocap"])  # type: ignore[dict-item]
    r2 = RosbagReader(str(d / "tf_example"), cfg)
    r1 = RosbagReader(str(d / "tf_example.bag"), cfg)
    p2, p1 = list(r2.iter_stream("mocap")), list(r1.iter_stream("mocap"))
    assert len(p2) == len(p1) == n
    assert [p.t_ns for p in p1] == [p.t_ns for p in p2]
    np.testing.assert_array_equal(np.array([p.p_m for p in p1]), np.array([p.p_m for p in p2]))
    assert r2.streams()["mocap"].is_truth
    static_direct = _direct(d / "tf_example", "/tf_static")[0].transforms
    static = {(p, c): T for p, c, T in r2.frames()}
    assert len(static) == len(static_direct)
    s0 = static_direct[0]
    T = static[(s0.header.frame_id.lstrip("/"), s0.child_frame_id.lstrip("/"))]
    np.testing.assert_allclose(T[:3, 3], [s0.transform.translation.x, s0.transform.translation.y,
                                          s0.transform.translation.z])
    assert {(p, c) for p, c, _ in r1.frames()} == set(static)


def test_mcap_odometry_and_amcl(shared_data) -> None:  # type: ignore[no-untyped-def]
    mcap = shared_data("evo_test_data") / "nav2_turtlebot.mcap"
    r = RosbagReader(str(mcap), RosbagConfig())
    st = r.streams()
    assert {k: (v.type_name, v.count) for k, v in st.items()} == {
        "/amcl_pose": ("pose", 135), "/odom": ("pose", 2639), "/odom.twist": ("twist", 2639)}
    odom = list(r.iter_stream("/odom"))
    direct = _direct(mcap, "/odom")
    assert len(odom) == len(direct) == 2639
    assert odom[-1].t_ns == _t(direct[-1].header.stamp)
    np.testing.assert_array_equal(odom[-1].p_m, [direct[-1].pose.pose.position.x, direct[-1].pose.pose.position.y,
                                                 direct[-1].pose.pose.position.z])
    assert (odom[0].frame_id, odom[0].child_frame_id) == ("odom", "base_link")
    assert len(r.frames()) == sum(len(m.transforms) for m in _direct(mcap, "/tf_static"))


# -- bad input -----------------------------------------------------------------------------------------


def test_truncated_bags_are_one_line_errors(shared_data, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    for name, src in (("cut.bag", shared_data("robot_localization_bags") / "test2.bag"),
                      ("cut.mcap", shared_data("evo_test_data") / "nav2_turtlebot.mcap")):
        data = src.read_bytes()
        cut = tmp_path / name
        cut.write_bytes(data[: len(data) // 2])
        with pytest.raises(InputError, match=rf"{name}: cannot open as a ROS bag") as exc:
            RosbagReader(str(cut), RosbagConfig())
        assert "\n" not in str(exc.value)


def test_missing_topic_names_what_is_there(shared_data) -> None:  # type: ignore[no-untyped-def]
    bag = shared_data("robot_localization_bags") / "test2.bag"
    with pytest.raises(InputError, match=r"test2\.bag: input\.params\.topics\.imu: no topic '/imu/raw' in the bag "
                                         r"\(topics: /imu/data, /jackal_velocity_controller/odom\)"):
        RosbagReader(str(bag), RosbagConfig(topics={"imu": "/imu/raw"}))
    with pytest.raises(InputError, match="truth names 'gt', which is not a stream"):
        RosbagReader(str(bag), RosbagConfig(truth=["gt"]))


def _write_ros2(path: Path, msgs: list[tuple[str, str, int, Any]]) -> None:
    from rosbags.rosbag2 import Writer

    with Writer(path, version=8) as w:
        conns: dict[str, Any] = {}
        for topic, msgtype, t, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ROS2)
            w.write(conns[topic], t, ROS2.serialize_cdr(msg, msgtype))


def _header(t_ns: int, frame_id: str = "imu") -> Any:
    T = ROS2.types
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
                                    frame_id=frame_id)


def _imu_msg(t_ns: int, ax: float) -> Any:
    T = ROS2.types
    V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    return T["sensor_msgs/msg/Imu"](header=_header(t_ns), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
                                    orientation_covariance=np.array([-1.0] + [0.0] * 8),
                                    angular_velocity=V(x=0.0, y=0.0, z=0.1), angular_velocity_covariance=np.zeros(9),
                                    linear_acceleration=V(x=ax, y=0.0, z=9.81),
                                    linear_acceleration_covariance=np.zeros(9))


def test_unknown_message_type(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    bag = tmp_path / "chatter"
    String = ROS2.types["std_msgs/msg/String"]
    _write_ros2(bag, [("/chatter", "std_msgs/msg/String", 1, String(data="hi")),
                      ("/imu", "sensor_msgs/msg/Imu", 2, _imu_msg(2, 0.0))])
    with pytest.raises(InputError, match=r"chatter: input\.params\.topics\.talk: topic '/chatter' carries "
                                         r"std_msgs/msg/String, a message type fusionkit does not read"):
        RosbagReader(str(bag), RosbagConfig(topics={"talk": "/chatter"}))
    with caplog.at_level(logging.WARNING):
        r = RosbagReader(str(bag), RosbagConfig())
    assert list(r.streams()) == ["/imu"] and r.unsupported == {"/chatter": "std_msgs/msg/String"}
    assert "/chatter (std_msgs/msg/String)" in caplog.text


def test_nan_and_backwards_messages_are_skipped_or_errors(tmp_path: Path) -> None:
    bag = tmp_path / "imu_bag"
    t0 = 1_000_000_000_000
    msgs = [("/imu", "sensor_msgs/msg/Imu", t0 + k * 10**7, _imu_msg(t0 + k * 10**7, 0.1)) for k in range(10)]
    msgs[3] = ("/imu", "sensor_msgs/msg/Imu", t0 + 3 * 10**7, _imu_msg(t0 + 3 * 10**7, float("nan")))
    msgs[6] = ("/imu", "sensor_msgs/msg/Imu", t0 + 6 * 10**7, _imu_msg(t0 + 2 * 10**7, 0.1))  # header goes back
    _write_ros2(bag, msgs)
    r = RosbagReader(str(bag), RosbagConfig())
    ts = [s.t_ns for s in r.iter_stream("/imu")]
    assert len(ts) == 8 and ts == sorted(ts)
    assert r.skipped == {"/imu": {"nonfinite": 1, "backwards": 1}}
    strict = RosbagReader(str(bag), RosbagConfig(on_bad_record="error"))
    with pytest.raises(InputError, match=r"imu_bag: /imu message 4: accel_m_s2 is not finite"):
        list(strict.iter_stream("/imu"))
    # with bag times the order is fine and only the NaN goes
    rb = RosbagReader(str(bag), RosbagConfig(time_source="bag"))
    assert sum(1 for _ in rb.iter_stream("/imu")) == 9


def test_images_raw_and_compressed(tmp_path: Path) -> None:
    T = ROS2.types
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 255, (12, 16), dtype=np.uint8)
    bgr = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
    ok, png = cv2.imencode(".png", grey)
    assert ok
    Image, Compressed = T["sensor_msgs/msg/Image"], T["sensor_msgs/msg/CompressedImage"]

    def raw(t: int, img: np.ndarray, enc: str) -> Any:
        return Image(header=_header(t, "cam0"), height=img.shape[0], width=img.shape[1], encoding=enc,
                     is_bigendian=0, step=img.shape[1] * (img.shape[2] if img.ndim == 3 else 1),
                     data=img.reshape(-1).copy())

    bag = tmp_path / "cams"
    _write_ros2(bag, [
        ("/cam/raw", "sensor_msgs/msg/Image", 1, raw(1, grey, "mono8")),
        ("/cam/raw", "sensor_msgs/msg/Image", 2, raw(2, bgr[:, :, ::-1].copy(), "rgb8")),
        ("/cam/raw", "sensor_msgs/msg/Image", 3, raw(3, grey, "yuv422")),
        ("/cam/png", "sensor_msgs/msg/CompressedImage", 4,
         Compressed(header=_header(4, "cam0"), format="png", data=png.reshape(-1))),
        ("/cam/png", "sensor_msgs/msg/CompressedImage", 5,
         Compressed(header=_header(5, "cam0"), format="png", data=np.arange(10, dtype=np.uint8))),
    ])
    r = RosbagReader(str(bag), RosbagConfig(image_mode="unchanged"))
    frames = list(r.iter_stream("/cam/raw"))
    assert len(frames) == 2 and isinstance(frames[0], CameraFrame)
    assert np.array_equal(frames[0].image, grey) and np.array_equal(frames[1].image, bgr)  # rgb8 -> BGR
    comp = list(r.iter_stream("/cam/png"))
    assert len(comp) == 1 and np.array_equal(comp[0].image, grey)
    assert r.skipped == {"/cam/raw": {"bad_message": 1}, "/cam/png": {"bad_message": 1}}
    with pytest.raises(InputError, match=r"cams: /cam/raw message 3: image encoding 'yuv422' is not supported"):
        list(RosbagReader(str(bag), RosbagConfig(on_bad_record="error")).iter_stream("/cam/raw"))


def test_calibration_files_beside_the_bag(shared_data, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    bag = tmp_path / "husky.bag"
    bag.symlink_to(shared_data("robot_localization_bags") / "test1.bag")
    # the static transform of robot_localization's ROS 1 test launch, written as a URDF joint
    (tmp_path / "husky.urdf").write_text(
        '<robot name="husky"><link name="base_link"/><link name="imu_link"/>'
        '<joint name="imu" type="fixed"><parent link="base_link"/><child link="imu_link"/>'
        '<origin xyz="0 -0.3 0.52" rpy="1.570796327 0 -1.570796327"/></joint></robot>')
    r = RosbagReader(str(bag), RosbagConfig(topics={"imu": "/imu/data"}, calibration=["husky.urdf"]))
    (p, c, T), = r.frames()
    assert (p, c) == ("base_link", "imu_link")
    np.testing.assert_allclose(T[:3, 3], [0, -0.3, 0.52])
    # SOURCE.md: gravity reads on +y of imu_link; this transform turns it into +z of base_link
    acc = np.mean([s.accel_m_s2 for s in r.iter_stream("imu")], axis=0)
    up = T[:3, :3] @ (acc / np.linalg.norm(acc))
    assert up[2] > 0.99
    with pytest.raises(InputError, match=r"input\.params\.calibration: no such file 'nope\.yaml'"):
        RosbagReader(str(bag), RosbagConfig(calibration=["nope.yaml"]))


def test_streams_opened_together_share_one_pass(shared_data, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    bag = shared_data("robot_localization_bags") / "test2.bag"
    r = RosbagReader(str(bag), RosbagConfig())
    opened: list[int] = []
    real_open = r._open
    monkeypatch.setattr(r, "_open", lambda: opened.append(1) or real_open())
    its = {n: r.iter_stream(n) for n in ("/imu/data", "/jackal_velocity_controller/odom",
                                         "/jackal_velocity_controller/odom.twist")}
    dropped = r.iter_stream("/imu/data")
    del dropped  # an iterator dropped before use neither joins the pass nor buffers its messages
    got = {n: 0 for n in its}
    live = dict(its)
    while live:  # interleave the way the scheduler does
        for n in list(live):
            if next(live[n], None) is None:
                del live[n]
            else:
                got[n] += 1
    assert opened == [1]
    assert got == {"/imu/data": 3061, "/jackal_velocity_controller/odom": 3060,
                   "/jackal_velocity_controller/odom.twist": 3060}  # SOURCE.md
    assert r._pending == []
    # a stream read on its own later gets a pass of its own
    assert sum(1 for _ in r.iter_stream("/imu/data")) == 3061 and opened == [1, 1]

"""Contract, codecs and validators of orbit_msgs_py."""

from __future__ import annotations

import array
import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, LaserScan
from visualization_msgs.msg import Marker, MarkerArray

from orbit_msgs_py import codecs as c
from orbit_msgs_py.contract import (
    BASE_FRAME,
    CAMERA_OPTICAL_FRAME,
    LIDAR_FRAME,
    ODOM_FRAME,
    REWARD_TERMS,
    STEP_NS,
    TOPICS,
    absolute_name,
    msg_class,
    msg_type_name,
    spec_for_topic,
    step_stamp_ns,
)
from orbit_msgs_py.frames import PinholeCamera, odom_transform, static_transforms
from orbit_msgs_py.validate import MessageError

NS = step_stamp_ns(7, offset_ns=3 * STEP_NS)
RNG = np.random.default_rng(0)


def roundtrip(msg):
    """Serialize to CDR and back, as a subscriber would receive it."""
    return deserialize_message(serialize_message(msg), type(msg))


def rejects(fn, msg, reason: str) -> None:
    with pytest.raises(MessageError, match=reason):
        fn(msg)


# --- contract ---------------------------------------------------------------------------------


def test_contract_topics_types_and_qos():
    expected = {
        "/clock": "rosgraph_msgs/msg/Clock",
        "camera/image_raw": "sensor_msgs/msg/Image",
        "camera/camera_info": "sensor_msgs/msg/CameraInfo",
        "scan": "sensor_msgs/msg/LaserScan",
        "odom": "nav_msgs/msg/Odometry",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage",
        "ground_truth/target": "geometry_msgs/msg/PoseStamped",
        "ground_truth/target_twist": "geometry_msgs/msg/TwistStamped",
        "ground_truth/obstacles": "visualization_msgs/msg/MarkerArray",
        "orbit/reference": "geometry_msgs/msg/PoseStamped",
        "orbit/reference_path": "nav_msgs/msg/Path",
        "cmd_vel": "geometry_msgs/msg/Twist",
        "policy/cmd_vel": "geometry_msgs/msg/Twist",
        "teacher/cmd_vel": "geometry_msgs/msg/TwistStamped",
        "tracker/cmd_yaw_rate": "geometry_msgs/msg/TwistStamped",
        "orbit/reward": "diagnostic_msgs/msg/DiagnosticArray",
        "orbit/step_info": "diagnostic_msgs/msg/DiagnosticArray",
        "orbit/shot": "diagnostic_msgs/msg/DiagnosticArray",
        "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    }
    assert {s.name: s.type_name for s in TOPICS.values()} == expected
    for name in ("/camera/image_raw", "camera/camera_info", "/scan", "odom"):  # REP-2003
        spec = spec_for_topic(name)
        assert spec.qos.reliability == ReliabilityPolicy.RELIABLE
        assert spec.subscription_qos.reliability == ReliabilityPolicy.BEST_EFFORT
        for qos in (spec.qos, spec.subscription_qos):
            assert qos.durability == DurabilityPolicy.VOLATILE
            assert qos.depth <= 10
    for name in ("/cmd_vel", "/policy/cmd_vel", "/teacher/cmd_vel", "/orbit/reward",
                 "/orbit/step_info"):
        spec = spec_for_topic(name)
        assert spec.qos.reliability == spec.subscription_qos.reliability == \
            ReliabilityPolicy.RELIABLE
    for role in ("shot_command", "tf_static"):
        assert TOPICS[role].qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert TOPICS["tf"].qos.durability == DurabilityPolicy.VOLATILE
    clock = TOPICS["clock"].qos
    assert (clock.depth, clock.reliability) == (1, ReliabilityPolicy.BEST_EFFORT)
    assert spec_for_topic("/nope") is None


def test_topic_names_resolve_in_a_namespace():
    assert TOPICS["image"].absolute == "/camera/image_raw"
    assert absolute_name(TOPICS["cmd_vel"].name, "/drone1") == "/drone1/cmd_vel"
    assert absolute_name(TOPICS["cmd_vel"].name, "/drone1/") == "/drone1/cmd_vel"
    for role in ("clock", "tf", "tf_static", "diagnostics"):  # global, as ROS tools expect
        assert absolute_name(TOPICS[role].name, "/drone1") == TOPICS[role].name


def test_msg_type_names():
    assert msg_type_name(Image) == "sensor_msgs/msg/Image"
    assert msg_type_name(Image()) == "sensor_msgs/msg/Image"
    assert msg_class("visualization_msgs/msg/MarkerArray") is MarkerArray
    assert msg_class("geometry_msgs/Twist") is Twist
    with pytest.raises(TypeError):
        msg_type_name(int)
    with pytest.raises(ValueError, match="not installed"):
        msg_class("foo_msgs/msg/Bar")


def test_step_stamps():
    assert step_stamp_ns(0) == 0
    assert step_stamp_ns(3, offset_ns=10) == 10 + 3 * STEP_NS
    with pytest.raises(ValueError):
        step_stamp_ns(-1)


# --- time -------------------------------------------------------------------------------------


def test_stamp_int_ns_roundtrip_for_a_million_steps():
    for k in range(1_000_001):
        assert c.time_to_ns(c.time_from_ns(c.sec_to_ns(k * 0.4))) == k * STEP_NS
    for k in range(0, 1_000_001, 997):
        t = c.time_from_ns(step_stamp_ns(k))
        assert c.time_to_ns(roundtrip(Clock(clock=t)).clock) == k * STEP_NS
        assert c.sec_to_ns(c.ns_to_sec(c.time_to_ns(t))) == k * STEP_NS
    t = c.time_from_ns(c.sec_to_ns(1_000_000 * 0.4))
    assert (t.sec, t.nanosec) == (400_000, 0)


def test_time_helpers_edges():
    t = c.time_from_ns(1_999_999_999)
    assert (t.sec, t.nanosec) == (1, 999_999_999)
    assert c.ns_to_sec(c.time_to_ns(t)) == pytest.approx(1.999999999)
    assert c.sec_to_ns(0.5e-9) == 1  # half a nanosecond rounds up
    assert c.ns_to_sec(1_500_000_000) == 1.5
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            c.sec_to_ns(bad)
    with pytest.raises(ValueError):
        c.time_from_ns(-1)
    with pytest.raises(ValueError):
        c.time_from_ns(2**31 * 10**9)


def test_clock_roundtrip():
    assert c.decode_clock(roundtrip(c.encode_clock(NS))) == NS
    bad = Clock()
    bad.clock.nanosec = 1_000_000_000
    rejects(c.decode_clock, bad, "nanosec out of range")


# --- image ------------------------------------------------------------------------------------


def test_image_roundtrip_and_zero_copy():
    rgb = RNG.integers(0, 256, (84, 84, 3), dtype=np.uint8)
    msg = c.encode_image(rgb, NS)
    assert (msg.height, msg.width, msg.step, msg.encoding) == (84, 84, 252, "rgb8")
    assert msg.header.frame_id == CAMERA_OPTICAL_FRAME and c.stamp_ns(msg) == NS
    received = roundtrip(msg)
    assert isinstance(received.data, array.array) and received.data.typecode == "B"
    out = c.decode_image(received)
    np.testing.assert_array_equal(out, rgb)
    assert np.shares_memory(out, np.frombuffer(received.data, dtype=np.uint8))
    assert not out.flags.writeable
    received.data[0] = (int(out[0, 0, 0]) + 1) % 256
    assert out[0, 0, 0] == received.data[0]


def test_image_validation():
    good = c.encode_image(np.zeros((84, 84, 3), np.uint8), NS)

    def variant(**fields):
        m = roundtrip(good)
        for k, v in fields.items():
            setattr(m, k, v)
        return m

    rejects(c.decode_image, variant(encoding="bgr8"), "encoding")
    rejects(c.decode_image, variant(step=84 * 3 + 1), "step")
    rejects(c.decode_image, variant(data=array.array("B", bytes(100))), "len\\(data\\)")
    small = c.encode_image(np.zeros((64, 64, 3), np.uint8), NS)
    rejects(c.decode_image, small, "expected 84x84")
    assert c.decode_image(small, height=64, width=64).shape == (64, 64, 3)
    rejects(c.decode_image, c.encode_image(np.zeros((84, 84, 3), np.uint8), NS, "x"), "frame")
    with pytest.raises(ValueError):
        c.encode_image(np.zeros((84, 84), np.uint8), NS)


# --- scan -------------------------------------------------------------------------------------


def test_scan_roundtrip():
    ranges = RNG.uniform(0.1, 10.0, 360).astype(np.float32)
    msg = roundtrip(c.encode_scan(ranges, NS, range_max=10.0))
    scan = c.decode_scan(msg)
    np.testing.assert_array_equal(scan.ranges, ranges)
    assert np.shares_memory(scan.ranges, np.frombuffer(msg.ranges, dtype=np.float32))
    assert scan.angle_min == pytest.approx(-math.pi)
    assert scan.angle_increment == pytest.approx(2 * math.pi / 360)
    assert scan.angle_max == pytest.approx(math.pi - 2 * math.pi / 360, abs=1e-6)
    assert (scan.range_min, scan.range_max) == (0.0, 10.0)
    assert msg.header.frame_id == LIDAR_FRAME and c.stamp_ns(msg) == NS


def test_scan_beams_without_return_are_inf():  # REP-117
    ranges = np.full(360, 5.0, np.float32)
    ranges[[3, 4]] = 10.0  # the sim reports range_max for a ray that hit nothing
    ranges[5] = np.inf
    scan = c.decode_scan(roundtrip(c.encode_scan(ranges, NS, range_max=10.0)))
    assert np.isposinf(scan.ranges[[3, 4, 5]]).all()
    assert (scan.ranges[np.r_[0:3, 6:360]] == 5.0).all()


@pytest.mark.parametrize("bad", [math.nan, -math.inf])
def test_scan_rejects_nan_and_minus_inf(bad):
    ranges = np.full(360, 5.0, np.float32)
    ranges[17] = bad
    rejects(c.decode_scan, c.encode_scan(ranges, NS, 10.0),
            r"ranges\[17\] is neither finite nor \+inf")


def test_scan_validation():
    rejects(c.decode_scan, c.encode_scan(np.ones(90), NS, 10.0), "90 beams")
    msg = c.encode_scan(np.ones(360), NS, 10.0)
    msg.angle_max = 0.0
    rejects(c.decode_scan, msg, "angle_max")
    msg = c.encode_scan(np.ones(360), NS, 10.0)
    msg.range_max = math.nan
    rejects(c.decode_scan, msg, "non-finite")
    rejects(c.decode_scan, c.encode_scan(np.ones(360), NS, 10.0, frame_id="laser"), "frame")
    rejects(c.decode_scan, c.encode_scan(np.ones(360), NS, 10.0, frame_id="drone1/laser"),
            "frame")


def test_decoders_accept_the_frames_under_a_frame_prefix():
    """A namespaced sim publishes drone1/odom, drone1/lidar, ...; consumers take them."""
    c.decode_scan(c.encode_scan(np.ones(360), NS, 10.0, frame_id="drone1/lidar"))
    c.decode_image(c.encode_image(np.zeros((84, 84, 3), np.uint8), NS,
                                  "drone1/camera_optical_frame"))
    state = c.decode_odom(c.encode_odom(np.ones(3), 0.5, np.zeros(3), NS,
                                        frame_id="drone1/odom", child_frame_id="drone1/base_link"))
    np.testing.assert_array_equal(state.position, np.ones(3))
    path = c.decode_reference_path(c.encode_reference_path(np.ones((3, 3)), NS,
                                                           frame_id="drone1/odom"))
    assert path.positions.shape == (3, 3)
    msg = c.encode_reference_path(np.ones((2, 3)), NS, frame_id="drone1/odom")
    msg.poses[1].header.frame_id = "odom"  # the poses share the path's own frame exactly
    rejects(c.decode_reference_path, msg, r"poses\[1\].header.frame_id")
    rejects(c.decode_odom, c.encode_odom(np.ones(3), 0.0, np.zeros(3), NS,
                                         child_frame_id="drone1/lidar"), "child_frame_id")


# --- odometry, poses, twists ------------------------------------------------------------------


def test_odom_roundtrip():
    pos, vel, yaw = np.array([1.0, -2.0, 3.5]), np.array([0.3, -0.4, 0.1]), 2.5
    msg = roundtrip(c.encode_odom(pos, yaw, vel, NS, yaw_rate=0.2))
    assert (msg.header.frame_id, msg.child_frame_id) == (ODOM_FRAME, BASE_FRAME)
    body = np.array([msg.twist.twist.linear.x, msg.twist.twist.linear.y])
    np.testing.assert_allclose(body, c.rotate_z(vel, -yaw)[:2])  # twist is in base_link
    state = c.decode_odom(msg)
    np.testing.assert_array_equal(state.position, pos)
    assert state.yaw == pytest.approx(yaw, abs=1e-12)
    np.testing.assert_allclose(state.velocity, vel, atol=1e-12)
    assert state.yaw_rate == 0.2


def test_odom_validation():
    good = c.encode_odom(np.zeros(3), 0.0, np.zeros(3), NS)
    m = roundtrip(good)
    m.header.frame_id = "map"
    rejects(c.decode_odom, m, "frame_id")
    m = roundtrip(good)
    m.child_frame_id = "camera_link"
    rejects(c.decode_odom, m, "child_frame_id")
    m = roundtrip(good)
    m.pose.pose.position.y = math.nan
    rejects(c.decode_odom, m, "non-finite")
    m = roundtrip(good)
    m.twist.twist.angular.z = math.inf
    rejects(c.decode_odom, m, "non-finite")
    m = roundtrip(good)
    m.pose.pose.orientation.w = 0.5
    rejects(c.decode_odom, m, "unit quaternion")


def test_pose_stamped_roundtrip():
    msg = roundtrip(c.encode_pose_stamped([4.0, 5.0, 1.5], -1.0, NS))
    pos, yaw = c.decode_pose_stamped(msg)
    np.testing.assert_array_equal(pos, [4.0, 5.0, 1.5])
    assert yaw == pytest.approx(-1.0, abs=1e-12) and c.stamp_ns(msg) == NS
    msg.header.frame_id = "base_link"
    rejects(c.decode_pose_stamped, msg, "frame_id")


def test_twist_roundtrip():
    v = np.array([0.5, -0.25, 0.125])
    msg = roundtrip(c.encode_twist(v))
    np.testing.assert_array_equal(c.decode_twist(msg), v)
    assert (msg.angular.x, msg.angular.y, msg.angular.z) == (0.0, 0.0, 0.0)
    assert c.decode_yaw_rate(roundtrip(c.encode_twist(v, yaw_rate=0.7))) == 0.7
    bad = Twist()
    bad.linear.x = math.nan
    rejects(c.decode_twist, bad, "non-finite")
    with pytest.raises(ValueError):
        c.encode_twist([1.0, 2.0])


def test_twist_stamped_roundtrip():
    v = np.array([1.0, 2.0, -0.5])
    msg = roundtrip(c.encode_twist_stamped(v, NS, yaw_rate=-0.1))
    np.testing.assert_array_equal(c.decode_twist_stamped(msg), v)
    assert c.decode_yaw_rate(msg) == -0.1
    assert c.stamp_ns(msg) == NS and msg.header.frame_id == BASE_FRAME
    msg.header.frame_id = ODOM_FRAME
    rejects(c.decode_twist_stamped, msg, "frame_id")
    bad = TwistStamped()
    bad.header.frame_id = BASE_FRAME
    bad.twist.angular.z = math.inf
    rejects(c.decode_twist_stamped, bad, "non-finite")


# --- obstacles and reference ------------------------------------------------------------------


def test_obstacles_roundtrip():
    boxes = np.array([[1.0, 2.0, 0.5, 0.5, 1.0, 0.5, 0.3], [-3.0, 4.0, 1.0, 1.0, 1.0, 1.0, 0.0]])
    spheres = np.array([[1.0, 2.0, 0.5, 1.25], [-3.0, 4.0, 1.0, 1.8], [0.0, 0.0, 2.0, 0.5]])
    msg = roundtrip(c.encode_obstacles(boxes, spheres, NS))
    assert msg.markers[0].action == Marker.DELETEALL
    kinds = [(m.ns, m.type) for m in msg.markers[1:]]
    assert kinds == [("boxes", Marker.CUBE)] * 2 + [("spheres", Marker.SPHERE)] * 3
    b, s = c.decode_obstacles(msg)
    np.testing.assert_allclose(b, boxes, atol=1e-12)
    np.testing.assert_array_equal(s, spheres)
    b, s = c.decode_obstacles(roundtrip(c.encode_obstacles(np.zeros((0, 7)), spheres[:1], NS)))
    assert b.shape == (0, 7) and s.shape == (1, 4)


def test_obstacles_validation():
    good = c.encode_obstacles([[0, 0, 0, 1, 1, 1, 0]], [[0, 0, 0, 1]], NS)

    def variant(index, **fields):
        m = roundtrip(good)
        for k, v in fields.items():
            setattr(m.markers[index], k, v)
        return m

    rejects(c.decode_obstacles, variant(1, ns="walls"), "namespace")
    rejects(c.decode_obstacles, variant(1, type=Marker.SPHERE), "type")
    rejects(c.decode_obstacles, variant(2, ns="boxes", type=Marker.CUBE), "repeats id")
    m = roundtrip(good)
    m.markers[2].scale.y = 3.0
    rejects(c.decode_obstacles, m, "not a sphere")
    m = roundtrip(good)
    m.markers[1].scale.x = -1.0
    rejects(c.decode_obstacles, m, "positive")
    m = roundtrip(good)
    m.markers[1].header.frame_id = "map"
    rejects(c.decode_obstacles, m, "frame_id")
    with pytest.raises(ValueError):
        c.encode_obstacles([[0, 0, 0, 0, 1, 1, 0]], np.zeros((0, 4)), NS)


def test_reference_path_roundtrip():
    positions = RNG.normal(size=(10, 3))
    yaws = np.linspace(-3.0, 3.0, 10)
    msg = roundtrip(c.encode_reference_path(positions, NS, yaws))
    assert c.stamp_ns(msg) == NS and len(msg.poses) == 10
    ref = c.decode_reference_path(msg)
    np.testing.assert_array_equal(ref.positions, positions)
    np.testing.assert_allclose(ref.yaws, yaws, atol=1e-12)
    np.testing.assert_array_equal(ref.stamps_ns, NS + STEP_NS * np.arange(1, 11))
    msg.poses[3].header.stamp = msg.poses[2].header.stamp
    rejects(c.decode_reference_path, msg, "does not increase")
    msg = c.encode_reference_path(positions, NS)
    msg.poses[0].header.frame_id = "map"
    rejects(c.decode_reference_path, msg, "frame_id")


# --- reward, info, float arrays ---------------------------------------------------------------


def test_reward_roundtrip_is_exact():
    terms = dict(zip(REWARD_TERMS, [1 / 3, 0.1, -0.5, -1e-300, 1 - 2**-53, 0.0], strict=True))
    terms["bonus"] = 2.5
    msg = roundtrip(c.encode_reward(terms, NS))
    assert isinstance(msg, DiagnosticArray) and c.stamp_ns(msg) == NS
    out = c.decode_reward(msg)
    assert out == terms and list(out)[: len(REWARD_TERMS)] == list(REWARD_TERMS)
    with pytest.raises(ValueError, match="lacks terms"):
        c.encode_reward({"total": 1.0}, NS)
    with pytest.raises(ValueError, match="not finite"):
        c.encode_reward({**terms, "orbit": math.nan}, NS)


def test_reward_validation():
    msg = c.encode_reward(dict.fromkeys(REWARD_TERMS, 0.0), NS)
    msg.status[0].values[1].value = "nan"
    rejects(c.decode_reward, msg, "not finite")
    msg.status[0].values[1].value = "abc"
    rejects(c.decode_reward, msg, "not a number")
    msg.status[0].values = msg.status[0].values[1:]
    rejects(c.decode_reward, msg, "lacks keys")
    msg.status = []
    rejects(c.decode_reward, msg, "one status")


def test_step_info_roundtrip():
    info = {
        "step": 12,
        "episode": 3,
        "terminated": False,
        "truncated": True,
        "collision": True,
        "visible": False,
        "S_measured": 0.123456789,
        "S_actual": 0.2,
        "yaw": -2.75,
        "mode": "lockstep",
    }
    msg = roundtrip(c.encode_step_info(info, NS))
    assert c.stamp_ns(msg) == NS
    assert msg.status[0].level == DiagnosticStatus.WARN
    out = c.decode_step_info(msg)
    assert out == info
    assert all(type(out[k]) is type(v) for k, v in info.items())
    with pytest.raises(ValueError, match="lacks keys"):
        c.encode_step_info({"step": 1}, NS)
    bad = c.encode_step_info({"step": 1, "episode": 0}, NS)
    bad.status[0].values[0] = KeyValue(key="step", value="1.5")
    rejects(c.decode_step_info, bad, "not an integer")


def test_default_constructed_messages_are_rejected_with_a_reason():
    for decode, msg in (
        (c.decode_image, Image()),
        (c.decode_scan, LaserScan()),
        (c.decode_odom, Odometry()),
        (c.decode_pose_stamped, PoseStamped()),
        (c.decode_reference_path, Path()),
        (c.decode_twist_stamped, TwistStamped()),
    ):
        rejects(decode, msg, "frame_id is ''")
    rejects(lambda m: c.decode_image(m, frame_id=None), Image(), "encoding")
    rejects(lambda m: c.decode_scan(m, frame_id=None), LaserScan(), "0 beams")
    assert c.decode_obstacles(MarkerArray())[0].shape == (0, 7)
    assert c.decode_twist(Twist()).tolist() == [0.0, 0.0, 0.0]


def test_shot_command_round_trips_and_bad_commands_are_malformed_messages():
    from orbit_policy.shot import ShotCommand

    cmd = ShotCommand(radius=-5.0, altitude=3.0, speed=1.5)
    assert c.decode_shot_command(c.encode_shot_command(cmd, 42)) == cmd
    for key, text in (("radius", "0.0"), ("speed", "nan"), ("altitude", "high"),
                      ("shot", "barrel-roll")):
        msg = c.encode_shot_command(cmd)
        next(kv for kv in msg.status[0].values if kv.key == key).value = text
        with pytest.raises(MessageError, match=key):
            c.decode_shot_command(msg)
    msg = c.encode_shot_command(cmd)
    msg.status[0].values = msg.status[0].values[:2]
    with pytest.raises(MessageError, match="lacks keys"):
        c.decode_shot_command(msg)


# --- camera info and TF -----------------------------------------------------------------------


def test_camera_info_roundtrip():
    cam = PinholeCamera(84, 84, 90.0)
    msg = roundtrip(c.encode_camera_info(cam, NS))
    assert msg.header.frame_id == CAMERA_OPTICAL_FRAME and c.stamp_ns(msg) == NS
    assert (msg.width, msg.height, msg.distortion_model, list(msg.d)) == (
        84, 84, "plumb_bob", [0.0] * 5)
    np.testing.assert_allclose(np.reshape(msg.k, (3, 3)), [[42, 0, 41.5], [0, 42, 41.5],
                                                           [0, 0, 1]])
    np.testing.assert_allclose(np.reshape(msg.p, (3, 4))[:, :3], np.reshape(msg.k, (3, 3)))


def test_transforms_roundtrip():
    tree = [odom_transform(np.array([1.0, 2.0, 3.0]), 0.7), *static_transforms(-12.0)]
    msg = roundtrip(c.encode_transforms(tree, NS))
    assert [c.stamp_ns(ts) for ts in msg.transforms] == [NS] * 4
    back = c.decode_transforms(msg)
    assert [(t.parent, t.child) for t in back] == [(t.parent, t.child) for t in tree]
    for got, want in zip(back, tree, strict=True):
        np.testing.assert_allclose(got.matrix(), want.matrix(), atol=1e-15)

"""ROS 2 conventions of the graph, through real node processes: REP-2003 QoS (a default-QoS
and a sensor-data subscriber both receive images and scans), TF and CameraInfo live,
/diagnostics, read-only and dynamic parameters, and two namespaced graphs in one domain
whose bag holds the resolved names, /tf and /tf_static."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, Image, LaserScan
from tf2_msgs.msg import TFMessage

from orbit_cli.launch import namespace_arg
from orbit_mpc.teacher import MPCTeacher
from orbit_msgs_py import codecs
from orbit_msgs_py.bag import BagReader, message_definition, type_description_hash
from orbit_msgs_py.bag import info as bag_info
from orbit_msgs_py.contract import SENSOR_QOS, STEP_NS, TOPICS
from orbit_msgs_py.frames import (
    BASE_FRAME,
    CAMERA_FRAME,
    CAMERA_OPTICAL_FRAME,
    LIDAR_FRAME,
    ODOM_FRAME,
    OPTICAL_ROTATION,
    PinholeCamera,
    axis_quaternion,
)
from orbit_msgs_py.runtime import health_level
from orbit_sim.env import OrbitEnv
from orbit_sim.scene import load_scene
from tests.test_graph import RUN_TIMEOUT, START_TIMEOUT, launch, record

JAZZY_TF_MESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
"""tf2_msgs/msg/TFMessage's type hash in a ROS 2 Jazzy install."""
DEFAULT_QOS = QoSProfile(depth=10)
"""What ``ros2 topic echo`` and a plain ``create_subscription(..., 10)`` use: reliable."""
STEPS = 8


def sim(procs, *params: str):
    """A realtime sim process with ``params`` (``name:=value``)."""
    return procs.node("orbit_sim.node", *[a for p in params for a in ("-p", p)])


def in_process_teacher(start: tuple[float, float]) -> np.ndarray:
    """The positions of STEPS steps of the MPC teacher flying the paper scene in-process."""
    env = OrbitEnv("paper")
    teacher = MPCTeacher.for_scene(env.scene)
    _, info = env.reset(seed=0, options={"start": start})
    positions = [info["ground_truth"].q.copy()]
    for _ in range(STEPS):
        _, _, _, _, info = env.step(teacher.act(info["ground_truth"]))
        positions.append(info["ground_truth"].q.copy())
    env.close()
    return np.array(positions)


def call(ros, client, request, timeout: float = 10.0):
    """Call a service from the test node and wait for the answer."""
    future = client.call_async(request)
    assert ros.spin_until(future.done, timeout), "no answer from the service"
    return future.result()


def double(name: str, value: float) -> Parameter:
    return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                     double_value=value))


def test_the_built_tf2_msgs_is_jazzys() -> None:
    """The same type hash as ROS 2 Jazzy's tf2_msgs (what rmw announces and rosbag2 stores),
    and the upstream definition in bag schemas."""
    assert type_description_hash("tf2_msgs/msg/TFMessage") == JAZZY_TF_MESSAGE_HASH
    assert message_definition("tf2_msgs/msg/TFMessage").startswith(
        "geometry_msgs/TransformStamped[] transforms\n")


def test_health_level_of_a_nodes_statistics() -> None:
    assert health_level({"bad_msgs": "0"}, {}) == (DiagnosticStatus.OK, "")
    assert health_level({"bad_msgs": "2"}, {"bad_msgs": 2.0}) == (DiagnosticStatus.OK, "")
    assert health_level({"bad_msgs": "3", "stale_steps": "1"},
                        {"bad_msgs": 2.0, "stale_steps": 1.0}) == (DiagnosticStatus.WARN,
                                                                   "bad_msgs grew")
    assert health_level({"fallback": "hover"}, {})[0] == DiagnosticStatus.WARN
    assert health_level({"success": "false", "fallback": "hover"}, {})[0] == \
        DiagnosticStatus.ERROR


def test_launch_namespace_argument() -> None:
    assert namespace_arg("/drone1") == "/drone1"
    assert namespace_arg("/fleet/drone_2/") == "/fleet/drone_2"
    assert namespace_arg("/") == "/"
    for bad in ("drone1", "/1drone", "/a//b", "/dr-one"):
        with pytest.raises(argparse.ArgumentTypeError, match="not an absolute ROS namespace"):
            namespace_arg(bad)


def test_sensor_streams_tf_camera_info_and_diagnostics_reach_plain_subscribers(
        procs, ros) -> None:
    images = {name: record(ros, Image, TOPICS["image"].absolute, qos)
              for name, qos in (("default", DEFAULT_QOS), ("sensor", SENSOR_QOS))}
    scans = {name: record(ros, LaserScan, TOPICS["scan"].absolute, qos)
             for name, qos in (("default", DEFAULT_QOS), ("sensor", SENSOR_QOS))}
    infos = record(ros, CameraInfo, TOPICS["camera_info"].absolute, DEFAULT_QOS)
    tf = record(ros, TFMessage, "/tf", TOPICS["tf"].qos)
    diagnostics = record(ros, DiagnosticArray, "/diagnostics", DEFAULT_QOS)
    proc = sim(procs, "max_steps:=60", "wait_for_subscribers:=2")
    assert ros.spin_until(lambda: all(len(v) >= STEPS for v in (*images.values(),
                                                                 *scans.values(), infos)),
                          START_TIMEOUT), procs.output(proc)
    # /tf_static is latched: a subscriber that comes late still gets the mounts.
    static = record(ros, TFMessage, "/tf_static", TOPICS["tf_static"].qos)
    assert ros.spin_until(lambda: static and diagnostics, 10.0), procs.output(proc)
    proc.terminate()
    assert procs.wait(proc, 20)[0] == 0

    image_stamps = {codecs.stamp_ns(m) for _, m in images["default"]}
    assert {m.header.frame_id for _, m in images["sensor"]} == {CAMERA_OPTICAL_FRAME}
    for _, scan in scans["default"]:
        assert scan.header.frame_id == LIDAR_FRAME
        ranges = codecs.decode_scan(scan).ranges
        assert np.isposinf(ranges).any() and not (ranges == scan.range_max).any()  # REP-117
    cam = load_scene("paper").camera
    model = PinholeCamera(cam.size, cam.size, cam.fov_deg)
    for _, info in infos:
        assert info.header.frame_id == CAMERA_OPTICAL_FRAME
        assert (info.width, info.height, info.distortion_model) == (84, 84, "plumb_bob")
        np.testing.assert_allclose(np.reshape(info.k, (3, 3)), model.k)
        np.testing.assert_allclose(np.reshape(info.p, (3, 4)), model.p)
        np.testing.assert_array_equal(np.reshape(info.r, (3, 3)), np.eye(3))
        assert list(info.d) == [0.0] * 5
    assert {codecs.stamp_ns(m) for _, m in infos} & image_stamps  # stamped like the images
    odom = [t for _, m in tf for t in codecs.decode_transforms(m)]
    assert {(t.parent, t.child) for t in odom} == {(ODOM_FRAME, BASE_FRAME)}
    assert {codecs.stamp_ns(m.transforms[0]) for _, m in tf} & image_stamps
    mounts = {t.child: t for t in codecs.decode_transforms(static[-1][1])}
    assert set(mounts) == {CAMERA_FRAME, CAMERA_OPTICAL_FRAME, LIDAR_FRAME}
    np.testing.assert_allclose(mounts[CAMERA_FRAME].rotation,
                               axis_quaternion(1, math.radians(12.0)))
    np.testing.assert_allclose(mounts[CAMERA_OPTICAL_FRAME].rotation, OPTICAL_ROTATION)
    statuses = [s for _, m in diagnostics for s in m.status]
    assert {s.name for s in statuses} == {"/orbit_sim"}
    # Hovering without a command: stale_steps grows, so the sim reports WARN.
    assert {s.level for s in statuses} <= {DiagnosticStatus.OK, DiagnosticStatus.WARN}
    assert "stale_steps" in {kv.key for kv in statuses[-1].values}


def test_a_read_only_parameter_is_refused_and_a_dynamic_one_applies_at_once(
        procs, ros) -> None:
    """``seed`` cannot be set (reason given); ``stale_timeout`` can, and the sim uses it at
    once: a held command flies again instead of hovering. Topic parameters report the names
    resolved after remapping."""
    cmd = ros.node.create_publisher(Twist, TOPICS["cmd_vel"].absolute, TOPICS["cmd_vel"].qos)
    odom = record(ros, Odometry, TOPICS["odom"].absolute, TOPICS["odom"].qos)
    proc = procs.node("orbit_sim.node", "-p", "max_steps:=200", "-p", "start:=0,0",
                      "-p", "stale_timeout:=1.0", "-r", "scan:=/laser")
    setter = ros.node.create_client(SetParameters, "/orbit_sim/set_parameters")
    getter = ros.node.create_client(GetParameters, "/orbit_sim/get_parameters")
    assert ros.spin_until(lambda: setter.service_is_ready() and odom, START_TIMEOUT), \
        procs.output(proc)

    answer = call(ros, setter, SetParameters.Request(parameters=[Parameter(
        name="seed", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                          integer_value=7))]))
    assert not answer.results[0].successful
    assert "read-only" in answer.results[0].reason
    answer = call(ros, setter, SetParameters.Request(parameters=[double("stale_timeout",
                                                                          -1.0)]))
    assert not answer.results[0].successful and ">= 0" in answer.results[0].reason

    def speed() -> float:
        v = odom[-1][1].twist.twist.linear
        return math.hypot(v.x, v.y, v.z)

    twist = Twist()
    twist.linear.x = 0.5
    assert ros.spin_until(lambda: cmd.get_subscription_count() > 0, 10.0)
    cmd.publish(twist)  # once: held for stale_timeout, then the sim hovers
    assert ros.spin_until(lambda: speed() > 0.25, 10.0), procs.output(proc)
    assert ros.spin_until(lambda: speed() == 0.0, 10.0), procs.output(proc)
    answer = call(ros, setter, SetParameters.Request(parameters=[double("stale_timeout",
                                                                          1e6)]))
    assert answer.results[0].successful, answer.results[0].reason
    assert ros.spin_until(lambda: speed() > 0.25, 10.0), procs.output(proc)  # at once
    values = call(ros, getter, GetParameters.Request(
        names=["seed", "stale_timeout", "scan_topic", "odom_topic"])).values
    assert (values[0].integer_value, values[1].double_value) == (0, 1e6)
    assert [v.string_value for v in values[2:]] == ["/laser", "/odom"]  # resolved names
    proc.terminate()
    assert procs.wait(proc, 20)[0] == 0


def test_two_namespaced_teacher_graphs_share_a_domain_without_cross_talk(
        tmp_path: Path, procs, ros, ros_domain: int) -> None:
    """/drone1 and /drone2 fly side by side in lockstep: each sim hears only its own teacher
    (each flies exactly the in-process trajectory from its start; a second teacher's commands
    would be taken as answers to the wrong steps), and the recording of /drone1 holds its
    resolved names plus /tf, /tf_static and the camera info, decoded field by field, every
    frame under the drone's own prefix (drone1/base_link and drone2/base_link differ)."""
    bag = tmp_path / "drone1.mcap"
    runs = {}
    starts = {"/drone1": (0.0, 0.0), "/drone2": (3.0, -2.0)}
    for ns, start in starts.items():
        summary = tmp_path / f"{ns[1:]}.json"
        extra = ("--record", str(bag)) if ns == "/drone1" else ()
        # The settle time lets the recorder discover the teacher too (the sim's barrier waits
        # for the recorder's image subscription and the teacher's /cmd_vel, not for the two
        # to match each other), or a loaded machine records no teacher/cmd_vel.
        runs[ns] = (summary, launch(procs, ros_domain, "teacher", "--namespace", ns,
                                    "--set", "sim.mode=lockstep",
                                    "--set", "sim.lockstep_settle=3.0",
                                    "--set", f"sim.start={start[0]},{start[1]}",
                                    "--steps", str(STEPS), "--summary", str(summary), *extra))
    publishers: dict[str, int] = {}

    def watch() -> bool:
        for topic in ("/cmd_vel", *(f"{ns}/cmd_vel" for ns in runs)):
            publishers[topic] = max(publishers.get(topic, 0), ros.node.count_publishers(topic))
        return all(p.poll() is not None for _, p in runs.values())

    assert ros.spin_until(watch, RUN_TIMEOUT + START_TIMEOUT)
    assert publishers["/cmd_vel"] == 0 and publishers["/drone1/cmd_vel"] <= 1, publishers
    positions = {}
    for ns, (summary, proc) in runs.items():
        code, out = procs.wait(proc, 10)
        assert code == 0, out
        assert f"namespace {ns}" in out, out
        run = json.loads(summary.read_text())
        assert run["steps"] == STEPS and run["bad_cmds"] == 0, run
        positions[ns] = np.array(run["episodes"][0]["positions"])
        np.testing.assert_allclose(positions[ns], in_process_teacher(starts[ns]), atol=1e-6)

    assert bag_info(bag)["episodes"], "orbit bag info finds the namespaced step info"
    with BagReader(bag) as reader:
        topics = reader.topics
        assert topics["/drone1/camera/image_raw"] == "sensor_msgs/msg/Image"
        assert topics["/drone1/camera/camera_info"] == "sensor_msgs/msg/CameraInfo"
        assert topics["/tf"] == topics["/tf_static"] == "tf2_msgs/msg/TFMessage"
        assert not any(t.startswith("/drone2") for t in topics), topics
        assert {c.metadata["topic_type_hash"] for c in reader.channels.values()
                if c.topic in ("/tf", "/tf_static")} == {JAZZY_TF_MESSAGE_HASH}
        tf = [m.message for m in reader.messages(topics=["/tf"])]
        static = [m.message for m in reader.messages(topics=["/tf_static"])]
        images = [m.message for m in reader.messages(topics=["/drone1/camera/image_raw"])]
        frames = {t: {m.message.header.frame_id for m in reader.messages(topics=[t])}
                  for t in ("/drone1/camera/image_raw", "/drone1/camera/camera_info",
                            "/drone1/scan", "/drone1/ground_truth/target",
                            "/drone1/teacher/cmd_vel")}
        odom = [m.message for m in reader.messages(topics=["/drone1/odom"])]
    assert frames == {"/drone1/camera/image_raw": {f"drone1/{CAMERA_OPTICAL_FRAME}"},
                      "/drone1/camera/camera_info": {f"drone1/{CAMERA_OPTICAL_FRAME}"},
                      "/drone1/scan": {f"drone1/{LIDAR_FRAME}"},
                      "/drone1/ground_truth/target": {f"drone1/{ODOM_FRAME}"},
                      "/drone1/teacher/cmd_vel": {f"drone1/{BASE_FRAME}"}}
    assert {(m.header.frame_id, m.child_frame_id) for m in odom} == {
        (f"drone1/{ODOM_FRAME}", f"drone1/{BASE_FRAME}")}
    # /tf is global: the bag of /drone1 holds both drones' odom -> base_link, told apart by
    # their frame prefixes (docs/graph.md).
    by_drone: dict[str, dict[int, object]] = {"drone1/": {}, "drone2/": {}}
    for m in tf:
        for ts in m.transforms:
            prefix = ts.header.frame_id.removesuffix(ODOM_FRAME)
            assert ts.child_frame_id == prefix + BASE_FRAME, ts
            by_drone[prefix][codecs.stamp_ns(ts)] = ts  # a resent step comes twice
    image_stamps = [codecs.stamp_ns(m) for m in images]
    assert image_stamps and set(image_stamps) <= set(by_drone["drone1/"])  # stamped alike
    assert by_drone["drone2/"], "the bag holds the other drone's transforms too"
    for ns, drone in (("/drone1", "drone1/"), ("/drone2", "drone2/")):
        for stamp, ts in by_drone[drone].items():
            t = ts.transform.translation
            np.testing.assert_allclose([t.x, t.y, t.z], positions[ns][stamp // STEP_NS],
                                       rtol=0, atol=1e-12)
            r = ts.transform.rotation
            assert r.x == r.y == 0.0 and math.isclose(r.z ** 2 + r.w ** 2, 1.0)  # a yaw only
    mounts = {ts.child_frame_id: ts for m in static for ts in m.transforms
              if ts.child_frame_id.startswith("drone1/")}
    assert {c: ts.header.frame_id for c, ts in mounts.items()} == {
        f"drone1/{c}": f"drone1/{p}" for c, p in (
            (CAMERA_FRAME, BASE_FRAME), (CAMERA_OPTICAL_FRAME, CAMERA_FRAME),
            (LIDAR_FRAME, BASE_FRAME))}
    q = mounts[f"drone1/{CAMERA_OPTICAL_FRAME}"].transform.rotation
    assert (q.x, q.y, q.z, q.w) == OPTICAL_ROTATION
    q = mounts[f"drone1/{CAMERA_FRAME}"].transform.rotation
    np.testing.assert_allclose((q.x, q.y, q.z, q.w), axis_quaternion(1, math.radians(12.0)))
    for ts in mounts.values():
        v = ts.transform.translation
        assert (v.x, v.y, v.z) == (0.0, 0.0, 0.0)


def test_the_sim_refuses_a_frame_prefix_its_consumers_would_not_take(procs) -> None:
    proc = procs.node("orbit_sim.node", "-p", "frame_prefix:=drone1")
    code, out = procs.wait(proc, START_TIMEOUT)
    assert code == 2 and "parameter frame_prefix: 'drone1' must be '' or end in '/'" in out, out


@pytest.mark.parametrize(("param", "value"), [("output", "3"), ("rate_hz", "fast"),
                                            ("yaw_source", "true")])
def test_a_wrongly_typed_parameter_is_one_line_and_exit_2(procs, param: str,
                                                          value: str) -> None:
    """A str given an int or a bool (rclpy's InvalidParameterTypeException) ends the node like
    a float given a word: one line naming the parameter, exit code 2, no traceback."""
    proc = procs.node("orbit_policy.bridge_node", "-p", f"{param}:={value}")
    code, out = procs.wait(proc, START_TIMEOUT)
    assert code == 2 and f"error: parameter {param}: " in out and "Traceback" not in out, out


def test_every_nodes_stats_topic_is_relative_and_no_node_rewrites_reject() -> None:
    """Statistics topics resolve in the node's namespace (two namespaced shields used to
    collide on /shield/stats), and every node counts malformed messages with the base
    class's :meth:`OrbitNode.reject` (the bridge's own copy under-counted)."""
    import ast

    root = Path(__file__).resolve().parents[1]
    nodes = sorted(p for p in root.glob("orbit_*/*.py")
                   if "OrbitNode" in p.read_text() and "runtime.py" not in p.name)
    assert len(nodes) >= 6, nodes
    for path in nodes:
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Assign) and any(
                    isinstance(t, ast.Name) and t.id == "STATS_TOPIC" for t in node.targets):
                assert not ast.literal_eval(node.value).startswith("/"), path
            if isinstance(node, ast.ClassDef):
                methods = {f.name for f in node.body if isinstance(f, ast.FunctionDef)}
                assert "reject" not in methods, f"{path}: {node.name} rewrites reject()"

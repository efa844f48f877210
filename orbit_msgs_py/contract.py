"""The orbit topic contract as code: names, message types, QoS profiles, frame ids, time.

Every topic uses a ``common_interfaces`` type (or tf2_msgs/TFMessage) only, so rosbag2,
Foxglove and rviz read all of them. Names here are defaults, relative so that a graph runs in
a namespace (``/clock``, ``/tf``, ``/tf_static`` and ``/diagnostics`` are global); every node
exposes them as parameters, resolved. Frame ids come from :mod:`orbit_msgs_py.frames`.
The sizes, keys, frame ids and step time are ROS-free, in :mod:`orbit_msgs_py.names`
(re-exported here), so the ROS-free cores import them without rclpy.

Time and the step-join rule
---------------------------
One control step lasts ``STEP_NS`` (T = 0.4 s) of sim time. Step ``k`` of an episode whose
first step is at ``offset_ns`` has the stamp ``t_k = offset_ns + k * STEP_NS``, an exact
integer number of nanoseconds (see :func:`step_stamp_ns`); ``/clock`` publishes ``t_k``.

Every per-step message of step ``k`` carries ``header.stamp == t_k``: the image, the scan, the
odometry, the ground truth, the reference (``/orbit/reference`` is ``q_d`` at step ``k``;
``/orbit/reference_path`` is stamped ``t_k`` and holds ``q_d`` at steps ``k+1..k+N``, each pose
stamped with its own step), the teacher's action (``/teacher/cmd_vel``, stamped with the step
it answers), the reward and the step info. Consumers join messages by the exact integer stamp
``stamp.sec * 10**9 + stamp.nanosec`` (:func:`orbit_msgs_py.codecs.time_to_ns`), never by
arrival order.

``std_msgs/Float32MultiArray`` has no header, so reward and step info are
``diagnostic_msgs/DiagnosticArray`` messages: a header for the join key plus one
``DiagnosticStatus`` of key/value pairs (reward status ``orbit/reward``, one key per term;
info status ``orbit/step_info``). Values are decimal strings that round-trip float64 exactly,
and the topics stay readable in ``rqt_runtime_monitor`` and Foxglove.

The one exception is ``/cmd_vel``: it is a plain ``geometry_msgs/Twist`` (what every ROS
driver and teleop tool speaks) and so has no stamp. The sim applies the latest command; in
lockstep mode it publishes step ``k`` and waits for the command of step ``k`` before stepping,
so the command is attributed to the last published step. What the sim executed is also
recorded with a stamp: the step info of step ``k + 1`` carries the command applied in step
``k`` (keys ``action_x``, ``action_y``, ``action_z``, base_link m/s; a hover when a realtime
command was stale), so a recording joins the executed action to its step exactly, whatever
order a recorder received the topics in.

Episode offsets are chosen by the sim so that stamps never repeat within one run (e.g. the
next episode starts one step after the previous one ended), which keeps stamps unique keys in
a recording.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, LaserScan
from visualization_msgs.msg import MarkerArray

from orbit_msgs_py.names import (
    BASE_FRAME,
    BOXES_NS,
    CAMERA_FRAME,
    CAMERA_OPTICAL_FRAME,
    HORIZON,
    IMAGE_ENCODING,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    LIDAR_FRAME,
    NS_PER_S,
    ODOM_FRAME,
    REWARD_STATUS,
    REWARD_TERMS,
    SCAN_BEAMS,
    SHOT_KEYS,
    SHOT_STATUS,
    SPHERES_NS,
    STEP_INFO_ACTION,
    STEP_INFO_REQUIRED,
    STEP_INFO_SHOT,
    STEP_INFO_STATUS,
    STEP_NS,
    STEP_S,
    TOPIC_NAMES,
    TOPIC_TYPES,
    absolute_name,
    sec_to_ns,
    step_stamp_ns,
)

try:
    from tf2_msgs.msg import TFMessage
except ImportError as exc:  # no wheel on the registry: built by orbit_msgs_py.build_tf2_msgs
    raise ImportError("tf2_msgs is not built: run `make tf2_msgs` (python -m "
                      "orbit_msgs_py.build_tf2_msgs)") from exc

SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=5,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
"""What consumers that may drop subscribe sensor streams with (rclpy's
``qos_profile_sensor_data``): best effort, keep last 5, volatile."""

SENSOR_PUB_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=5,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""What the sim offers sensor streams with (REP-2003: SystemDefaultsQoS-like, reliable, keep
last 5): default-QoS (reliable) and sensor-data (best-effort) subscribers both match."""

RELIABLE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Commands, teacher actions, ground truth, reward and info: reliable, keep last 10."""

LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""Obstacles change only at episode reset: latched so late joiners (rviz, teacher) get them."""

CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
"""What rclpy's TimeSource subscribes /clock with (rclcpp's ClockQoS)."""

TF_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""``/tf`` as tf2_ros's TransformBroadcaster offers it (DynamicBroadcasterQoS)."""

TF_STATIC_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""``/tf_static`` as tf2_ros's StaticTransformBroadcaster offers it: latched."""


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the contract: default name, rclpy message class, QoS profiles."""

    name: str
    """Default name, relative (resolved in the node's namespace) unless ROS needs it global."""
    msg_type: type
    qos: QoSProfile
    """What the publisher offers (and a recorder subscribes with)."""
    sub_qos: QoSProfile | None = None
    """What a consumer that may drop subscribes with; None: :attr:`qos`."""

    @property
    def subscription_qos(self) -> QoSProfile:
        """The consumers' profile."""
        return self.sub_qos or self.qos

    @property
    def absolute(self) -> str:
        """The name resolved in the root namespace (as a graph without ``__ns`` records it)."""
        return absolute_name(self.name)

    @property
    def type_name(self) -> str:
        """The ROS type name, e.g. ``sensor_msgs/msg/Image``."""
        return msg_type_name(self.msg_type)


TOPICS: dict[str, TopicSpec] = {
    role: TopicSpec(TOPIC_NAMES[role], *fields)
    for role, *fields in (
        ("clock", Clock, CLOCK_QOS),
        ("image", Image, SENSOR_PUB_QOS, SENSOR_QOS),
        ("camera_info", CameraInfo, SENSOR_PUB_QOS, SENSOR_QOS),
        ("scan", LaserScan, SENSOR_PUB_QOS, SENSOR_QOS),
        ("odom", Odometry, RELIABLE_QOS, SENSOR_QOS),
        ("tf", TFMessage, TF_QOS),
        ("tf_static", TFMessage, TF_STATIC_QOS),
        ("target", PoseStamped, RELIABLE_QOS),
        ("target_twist", TwistStamped, RELIABLE_QOS),
        ("obstacles", MarkerArray, LATCHED_QOS),
        ("reference", PoseStamped, RELIABLE_QOS),
        ("reference_path", Path, RELIABLE_QOS),
        ("cmd_vel", Twist, RELIABLE_QOS),
        ("policy_cmd_vel", Twist, RELIABLE_QOS),
        ("teacher_cmd_vel", TwistStamped, RELIABLE_QOS),
        ("tracker_yaw_rate", TwistStamped, RELIABLE_QOS),
        ("reward", DiagnosticArray, RELIABLE_QOS),
        ("step_info", DiagnosticArray, RELIABLE_QOS),
        ("shot_command", DiagnosticArray, LATCHED_QOS),
        ("diagnostics", DiagnosticArray, RELIABLE_QOS),
    )
}
"""The contract keyed by role (``TOPICS["image"].name == "camera/image_raw"``). Names are
relative, so ``-r __ns:=/drone1`` moves a node's topics to ``/drone1/...``; ``/clock``,
``/tf``, ``/tf_static`` and ``/diagnostics`` are global, as ROS tools expect them. The
sensor streams (image, camera info, scan) are offered reliable (:data:`SENSOR_PUB_QOS`) and
consumed best effort (:data:`SENSOR_QOS`, :attr:`TopicSpec.subscription_qos`); so is the
odometry, offered reliable (:data:`RELIABLE_QOS`) by the sim, so that its consumers also match
MAVROS's best-effort (SensorDataQoS) ``local_position/odom``."""

def spec_for_topic(name: str) -> TopicSpec | None:
    """The spec whose default name, relative or resolved in the root namespace, is
    ``name``, or None."""
    for spec in TOPICS.values():
        if name in (spec.name, spec.absolute):
            return spec
    return None


def resolve_topics(text: str) -> list[TopicSpec]:
    """The contract specs for a comma-separated list of topic names or roles ('' = all);
    ValueError on a topic the contract does not have."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        return list(TOPICS.values())
    specs = []
    for name in names:
        spec = TOPICS.get(name) or spec_for_topic(name)
        if spec is None:
            raise ValueError(f"topic {name!r} is not in the contract (known: "
                             f"{', '.join(s.absolute for s in TOPICS.values())})")
        if spec not in specs:
            specs.append(spec)
    return specs


def msg_type_name(cls: Any) -> str:
    """``"pkg/msg/Type"`` for an rclpy message class or instance."""
    if not isinstance(cls, type):
        cls = type(cls)
    module = getattr(cls, "__module__", "")
    parts = module.split(".")
    if len(parts) < 2 or parts[1] not in ("msg", "srv", "action"):
        raise TypeError(f"{cls!r} is not a generated ROS 2 interface class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


def msg_class(type_name: str) -> type:
    """The rclpy message class for ``"pkg/msg/Type"`` (``"pkg/Type"`` is accepted too)."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"not a ROS type name: {type_name!r}")
    pkg, kind, name = parts
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"message type {type_name!r} is not installed") from exc


__all__ = [
    "BASE_FRAME",
    "BOXES_NS",
    "CAMERA_FRAME",
    "CAMERA_OPTICAL_FRAME",
    "CLOCK_QOS",
    "HORIZON",
    "IMAGE_ENCODING",
    "IMAGE_HEIGHT",
    "IMAGE_WIDTH",
    "LATCHED_QOS",
    "LIDAR_FRAME",
    "NS_PER_S",
    "ODOM_FRAME",
    "RELIABLE_QOS",
    "REWARD_STATUS",
    "REWARD_TERMS",
    "SCAN_BEAMS",
    "SENSOR_PUB_QOS",
    "SENSOR_QOS",
    "SHOT_KEYS",
    "SHOT_STATUS",
    "SPHERES_NS",
    "STEP_INFO_ACTION",
    "STEP_INFO_REQUIRED",
    "STEP_INFO_SHOT",
    "STEP_INFO_STATUS",
    "STEP_NS",
    "STEP_S",
    "TF_QOS",
    "TF_STATIC_QOS",
    "TOPICS",
    "TOPIC_NAMES",
    "TOPIC_TYPES",
    "TopicSpec",
    "absolute_name",
    "msg_class",
    "msg_type_name",
    "resolve_topics",
    "sec_to_ns",
    "spec_for_topic",
    "step_stamp_ns",
]

"""The ROS-free part of the orbit topic contract: topic names and types, sizes, keys, frame
ids and step time.

Everything here is plain Python, so the ROS-free cores (the sim, the MPC, the policy, the
trainer's assembly, the suites) use the contract without rclpy or any message package
installed; :mod:`orbit_msgs_py.contract` re-exports all of it beside the QoS profiles and
message classes, and describes the time model and the step-join rule.
"""

from __future__ import annotations

import math

from orbit_msgs_py.frames import (
    BASE_FRAME,
    CAMERA_FRAME,
    CAMERA_OPTICAL_FRAME,
    LIDAR_FRAME,
    ODOM_FRAME,
)

NS_PER_S = 1_000_000_000
STEP_NS = 400_000_000
"""One control step T = 0.4 s of sim time, in nanoseconds: the ``dt`` of the default scene
(``paper``). Nodes that load the scene use its ``dt``; this is only the default of the period
parameters of the nodes that do not (the policy's ``frame_period``, the shield's ``period``)."""
STEP_S = STEP_NS / 1e9
""":data:`STEP_NS` in seconds."""

IMAGE_HEIGHT = 84
IMAGE_WIDTH = 84
IMAGE_ENCODING = "rgb8"
SCAN_BEAMS = 360
HORIZON = 10
"""MPC horizon N: ``/orbit/reference_path`` holds q_d at steps k+1..k+N."""

BOXES_NS = "boxes"
SPHERES_NS = "spheres"
REWARD_STATUS = "orbit/reward"
SHOT_STATUS = "orbit/shot"
SHOT_KEYS = ("shot", "radius", "altitude", "speed")
"""Keys of the shot command status, in this order."""
STEP_INFO_STATUS = "orbit/step_info"
REWARD_TERMS = ("total", "orbit", "altitude", "obstacle", "occlusion", "smoothness")
STEP_INFO_REQUIRED = ("step", "episode")
STEP_INFO_ACTION = ("action_x", "action_y", "action_z")
"""Step-info keys of the command executed in the previous step (absent at step 0)."""
STEP_INFO_SHOT = ("shot_radius", "shot_altitude", "shot_speed")
"""Step-info keys of the shot being flown (signed radius, altitude, speed); ``shot_count``
counts the shots started."""


TOPIC_NAMES = {
    "clock": "/clock",
    "image": "camera/image_raw",
    "camera_info": "camera/camera_info",
    "scan": "scan",
    "odom": "odom",
    "tf": "/tf",
    "tf_static": "/tf_static",
    "target": "ground_truth/target",
    "target_twist": "ground_truth/target_twist",
    "obstacles": "ground_truth/obstacles",
    "reference": "orbit/reference",
    "reference_path": "orbit/reference_path",
    "cmd_vel": "cmd_vel",
    "policy_cmd_vel": "policy/cmd_vel",
    "teacher_cmd_vel": "teacher/cmd_vel",
    "tracker_yaw_rate": "tracker/cmd_yaw_rate",
    "reward": "orbit/reward",
    "step_info": "orbit/step_info",
    "shot_command": "orbit/shot",
    "diagnostics": "/diagnostics",
}
"""The default name of every contract topic by role: relative (resolved in the node's
namespace) unless ROS needs it global. :data:`orbit_msgs_py.contract.TOPICS` pairs each with
its message class and QoS."""
TOPIC_TYPES = {
    "clock": "rosgraph_msgs/msg/Clock",
    "image": "sensor_msgs/msg/Image",
    "camera_info": "sensor_msgs/msg/CameraInfo",
    "scan": "sensor_msgs/msg/LaserScan",
    "odom": "nav_msgs/msg/Odometry",
    "tf": "tf2_msgs/msg/TFMessage",
    "tf_static": "tf2_msgs/msg/TFMessage",
    "target": "geometry_msgs/msg/PoseStamped",
    "target_twist": "geometry_msgs/msg/TwistStamped",
    "obstacles": "visualization_msgs/msg/MarkerArray",
    "reference": "geometry_msgs/msg/PoseStamped",
    "reference_path": "nav_msgs/msg/Path",
    "cmd_vel": "geometry_msgs/msg/Twist",
    "policy_cmd_vel": "geometry_msgs/msg/Twist",
    "teacher_cmd_vel": "geometry_msgs/msg/TwistStamped",
    "tracker_yaw_rate": "geometry_msgs/msg/TwistStamped",
    "reward": "diagnostic_msgs/msg/DiagnosticArray",
    "step_info": "diagnostic_msgs/msg/DiagnosticArray",
    "shot_command": "diagnostic_msgs/msg/DiagnosticArray",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
"""The ROS type name of every contract topic by role, for readers without the message
classes (a test checks it against :data:`orbit_msgs_py.contract.TOPICS`)."""


def absolute_name(name: str, namespace: str = "/") -> str:
    """``name`` resolved in ``namespace`` (no remapping, no ``~``): ``camera/image_raw`` in
    ``/drone1`` is ``/drone1/camera/image_raw``; an absolute name stays as it is."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"


def sec_to_ns(seconds: float) -> int:
    """Float seconds to the nearest integer nanosecond, exactly (no float rounding in between).

    The binary value of ``seconds`` is scaled with integer arithmetic, so ``sec_to_ns(k * 0.4)
    == k * 400_000_000`` wherever the float product is within half a nanosecond of the truth.
    """
    seconds = float(seconds)
    if not math.isfinite(seconds) or seconds < 0.0:
        raise ValueError(f"time must be finite and non-negative, got {seconds}")
    num, den = seconds.as_integer_ratio()
    return (2 * num * NS_PER_S + den) // (2 * den)


GRAPH_NAMESPACE = "drone{}"
"""Namespace of graph i (1-based) of a multi-graph run (``orbit launch train --graphs K``),
relative to the launch's namespace: the trainer learns from ``drone1`` ... ``droneK``."""


def step_stamp_ns(k: int, offset_ns: int = 0, step_ns: int = STEP_NS) -> int:
    """The exact stamp of step ``k``: ``offset_ns + k * step_ns`` (integer nanoseconds)."""
    if k < 0 or offset_ns < 0:
        raise ValueError("step index and offset must be non-negative")
    return int(offset_ns) + int(k) * int(step_ns)


__all__ = [
    "BASE_FRAME",
    "BOXES_NS",
    "CAMERA_FRAME",
    "CAMERA_OPTICAL_FRAME",
    "HORIZON",
    "IMAGE_ENCODING",
    "IMAGE_HEIGHT",
    "IMAGE_WIDTH",
    "LIDAR_FRAME",
    "NS_PER_S",
    "ODOM_FRAME",
    "REWARD_STATUS",
    "REWARD_TERMS",
    "SCAN_BEAMS",
    "SHOT_KEYS",
    "SHOT_STATUS",
    "SPHERES_NS",
    "STEP_INFO_ACTION",
    "STEP_INFO_REQUIRED",
    "STEP_INFO_SHOT",
    "STEP_INFO_STATUS",
    "STEP_NS",
    "STEP_S",
    "TOPIC_NAMES",
    "TOPIC_TYPES",
    "absolute_name",
    "sec_to_ns",
    "step_stamp_ns",
]

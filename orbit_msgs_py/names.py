"""The ROS-free part of the orbit topic contract: sizes, keys, frame ids and step time.

Everything here is plain Python, so the ROS-free cores (the sim, the MPC, the policy, the
trainer's assembly, the suites) use the contract without rclpy or any message package
installed; :mod:`orbit_msgs_py.contract` re-exports all of it beside the QoS profiles and
message classes, and describes the time model and the step-join rule.
"""

from __future__ import annotations

from orbit_msgs_py.frames import (
    BASE_FRAME,
    CAMERA_FRAME,
    CAMERA_OPTICAL_FRAME,
    LIDAR_FRAME,
    ODOM_FRAME,
)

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


def absolute_name(name: str, namespace: str = "/") -> str:
    """``name`` resolved in ``namespace`` (no remapping, no ``~``): ``camera/image_raw`` in
    ``/drone1`` is ``/drone1/camera/image_raw``; an absolute name stays as it is."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"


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
    "absolute_name",
    "step_stamp_ns",
]

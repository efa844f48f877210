"""The tracker node: the camera-yaw tracker onboard, camera image in, yaw-rate command out.

The policy commands linear velocity only; the camera heading is turned by the image-based yaw
tracker (:mod:`orbit_policy.tracker`: the orange blob, or with ``tracker:=appearance`` the
colour-free :mod:`orbit_policy.appearance_tracker`). The node subscribes the camera image
(``/camera/image_raw``) and, in the sim, ``/orbit/step_info`` (joined by exact stamp,
:class:`~orbit_msgs_py.stamp_join.StampJoin`, for the step index). For each image the tracker
gives the turn toward the subject, and the node publishes the yaw rate that makes it over one
``frame_period``, on ``tracker/cmd_yaw_rate`` (geometry_msgs/TwistStamped, only
``angular.z``, frame ``base_link`` under ``frame_prefix``, stamped with the image's stamp): the
bridge's input with ``yaw_source:=tracker`` (:mod:`orbit_policy.bridge_node`). The turn is
relative to the camera axis, so the node needs no odometry. ``frame_period`` and the gains are
per image: run the camera at the policy's rate (the scene's ``dt``), or scale them.

A shot start restarts the tracker: its track is forgotten, and the appearance tracker learns
the subject from the operator's box on that image (``operator_box`` [x, y, w, h] px; empty = a
centred box of ``operator_box_size``). ``operator_box`` is dynamic: the operator reframes by
setting it (``ros2 param set /orbit_tracker operator_box "[40, 30, 6, 14]"``; a box that does
not fit the image is refused with the reason), which starts a shot on the next image.
``shot_start`` says when shots start, as for the policy node: ``step_info`` (the sim) at
each step 0 of ``/orbit/step_info``, whose message of the image's stamp is then also waited
for; ``first_image`` (a drone) at the first image only. In both, the first image the node sees
and one older than the last (a restarted source) start a shot too. A changed shot command does
not restart it: as in the sim, the camera keeps the subject it follows through the new shot.

``tracker/status`` (DiagnosticArray stamped like the image, level OK while tracking, WARN while
holding or scanning) says per image what the tracker did: ``state`` (``tracking``,
``holding``, ``scanning``), ``lost_steps`` (images since the subject was last seen),
``yaw_rate``, and the counters ``images``, ``lost_images``, ``shots`` and ``bad_msgs``; a
growing ``lost_images`` or ``bad_msgs`` turns the node's ``/diagnostics`` status WARN.
Parameters: ``tracker`` (``color`` | ``appearance``) and the other
:class:`~orbit_policy.tracker.TrackerConfig` fields with its defaults, ``shot_start``, the
topic names. Malformed messages are logged (throttled, text clipped) and dropped. On shutdown
the node publishes a final zero yaw rate.

Onboard: imports rclpy, the message packages, orbit_msgs_py, orbit_policy, numpy and OpenCV.
:func:`orbit_policy.tracker.tracker_parameters` gives the parameters of a scene's camera (the
launcher sets them from the sim's scene).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import Image

from orbit_msgs_py import codecs
from orbit_msgs_py.names import BASE_FRAME
from orbit_msgs_py.runtime import (
    NodeStartError,
    OrbitNode,
    Settable,
    run,
    stats_message,
    wait_for_acks,
)
from orbit_msgs_py.stamp_join import StampJoin
from orbit_msgs_py.validate import MessageError
from orbit_policy.shot import SHOT_STARTS
from orbit_policy.tracker import PARAM_NAMES, TrackerConfig, make_tracker

STATS_TOPIC = "tracker/status"


def tracker_config(values: dict[str, Any]) -> TrackerConfig:
    """A TrackerConfig from parameter values by field name (integer lists become tuples;
    None, the value of ``-p operator_box:=[]``, the field's default); ValueError says what is
    wrong."""
    fields = {}
    for f in dataclasses.fields(TrackerConfig):
        value = values.get(f.name)
        if isinstance(f.default, tuple):
            value = tuple(f.default if value is None else value)
            if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise ValueError(f"{PARAM_NAMES.get(f.name, f.name)} must be a list of integers, "
                                 f"got {str(value)[:60]}")
        fields[f.name] = value
    return TrackerConfig(**fields)


class TrackerNode(OrbitNode):
    """Turns the camera toward the subject: one yaw-rate command per image."""

    def __init__(self) -> None:
        super().__init__("orbit_tracker")
        box = Settable("operator_box", check=self.box_problem)
        values = {f.name: self.param(PARAM_NAMES.get(f.name, f.name), f.default,
                                     f"TrackerConfig.{f.name} (orbit_policy/tracker.py)",
                                     dynamic=box if f.name == "operator_box" else None)
                  for f in dataclasses.fields(TrackerConfig)}
        self.operator_box = values["operator_box"]
        """The operator's box as last set (a set at run time starts a shot on it)."""
        shot_start = self.param("shot_start", "step_info", f"when a shot starts (the tracker "
                                f"restarts), one of {SHOT_STARTS}")
        if shot_start not in SHOT_STARTS:
            raise NodeStartError(f"shot_start must be one of {SHOT_STARTS}, got {shot_start!r}")
        try:
            self.cfg = tracker_config(values)
        except ValueError as exc:
            raise NodeStartError(str(exc)) from None
        self.tracker = make_tracker(self.cfg)
        self.wait_for_step = shot_start == "step_info"
        self.join = StampJoin(("image", "step") if self.wait_for_step else ("image",))
        self.last_ns = -1
        """The stamp of the last image tracked (-1: none yet)."""
        self.frame_id = self.frame_prefix_param() + BASE_FRAME
        self.counts = {"images": 0, "lost_images": 0, "shots": 0}
        self.yaw_pub = self.contract_publisher("tracker_yaw_rate")
        self.status_pub = self.stats_publisher(STATS_TOPIC)
        if self.wait_for_step:
            self.contract_subscription("step_info", self.on_info)
        self.contract_subscription("image", self.on_image)
        self.get_logger().info(f"tracker {self.cfg}, shots start at {shot_start} -> "
                               f"{self.yaw_pub.topic_name}")

    def on_image(self, msg: Image) -> None:
        n = self.cfg.image_size
        self.take(codecs.stamp_ns(msg), image=codecs.decode_image(msg, n, n))

    def on_info(self, msg: DiagnosticArray) -> None:
        step = codecs.decode_step_info(msg)["step"]
        if isinstance(step, bool) or not isinstance(step, int):
            raise MessageError(f"step {step!r} is not an integer")
        self.take(codecs.stamp_ns(msg), step=step)

    def take(self, ns: int, **part: Any) -> None:
        """Track on a complete stamp (restarting at a shot start) and publish its command."""
        self.join.add(ns, **part)
        if not self.join.ready(ns):
            return
        parts = self.join.take(ns)
        box = tuple(self.operator_box or ())
        reframed = box != self.cfg.operator_box
        if reframed:  # the operator drew a new box: a shot starts on it
            self.cfg = dataclasses.replace(self.cfg, operator_box=box)
        if reframed or parts.get("step") == 0 or self.last_ns < 0 or ns < self.last_ns:
            self.restart(parts["image"])
        self.last_ns = ns
        rate, seen = self.tracker.command(parts["image"])
        self.yaw_pub.publish(self.encode(rate, ns))
        self.counts["images"] += 1
        self.counts["lost_images"] += not seen
        self.publish_status(ns, rate, seen)

    def box_problem(self, value: Any) -> str | None:
        """Why ``value`` cannot be the operator's box (None: it can)."""
        try:
            tracker_config({**dataclasses.asdict(self.cfg), "operator_box": value})
        except ValueError as exc:
            return str(exc)
        return None

    def restart(self, rgb: np.ndarray) -> None:
        """A shot starts on ``rgb``: forget the track; the appearance tracker learns the
        subject from the operator's box."""
        self.tracker.reset()
        if self.tracker.wants_operator_box:
            self.tracker.start(rgb, self.cfg.start_box())
        self.counts["shots"] += 1

    def publish_status(self, ns: int, rate: float, seen: bool) -> None:
        """``tracker/status`` of stamp ``ns``: OK while tracking, else WARN."""
        status = stats_message("orbit/tracker", ns, {
            "state": self.tracker.state, "lost_steps": self.tracker.lost_steps,
            "yaw_rate": rate, **self.counts, "bad_msgs": self.bad_msgs})
        status.status[0].level = DiagnosticStatus.OK if seen else DiagnosticStatus.WARN
        status.status[0].message = self.tracker.state
        self.status_pub.publish(status)

    def encode(self, yaw_rate: float, ns: int) -> TwistStamped:
        """The yaw-rate command stamped ``ns``: only angular.z."""
        return codecs.encode_twist_stamped(np.zeros(3), ns, yaw_rate, self.frame_id)

    def on_shutdown(self) -> None:
        """Leave a zero yaw rate behind."""
        self.yaw_pub.publish(self.encode(0.0, self.get_clock().now().nanoseconds))
        wait_for_acks([self.yaw_pub])


def main(args: list[str] | None = None) -> int:
    """Console script ``orbit-tracker``."""
    return run(TrackerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

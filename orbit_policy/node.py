"""The policy node: the policy's declared inputs in, velocity command out (the onboard
inference node).

It subscribes to exactly the topics of its policy's inputs (``PolicyConfig.inputs``, the
``topics`` of :data:`orbit_policy.observation.OBSERVATION`): the image always; ``/odom`` for
``shot_lag``, ``altitude``, ``velocity`` and ``heading`` (each image paired with the odometry
nearest its stamp within ``odom_tolerance``: exactly in the sim, where both carry the step's
stamp; onboard the flight controller's latest); ``/orbit/step_info`` for ``shot_lag`` with
``shot_start:=step_info``; the latched ``/orbit/shot`` for ``shot`` and ``shot_type``. The
shot command is state, not per stamp: until one arrives the policy flies the shot of its
scene; a command its scene cannot fly (an Orbit's
v^2/|r| > accel_max, altitude outside the band) is logged and dropped, and so is, for a
``shot_type`` policy, one of a type or parameter its checkpoint does not declare
(``PolicyConfig.shots``: the node knows no shot module, it decodes the types its policy
declares); a new valid one starts a new shot (the shot
lag restarts, so does the recurrent state; with ``shot_start:=step_info`` the lag restarts
where the step info's ``shot_count`` changed, with the omega of its shot, so that it equals the
sim's at every stamp). The commanded shot goes into the stats as ``shot_radius``,
``shot_altitude``, ``shot_speed``.

An image-only policy subscribes only ``/camera/image_raw`` and publishes its command (Twist,
base_link) for every new image on ``cmd_vel_topic``: by default ``policy/cmd_vel``, the input
of the LiDAR shield (the topic contract: policy -> shield -> ``/cmd_vel``), so a policy started
without a shield commands nothing; ``cmd_vel_topic:=/cmd_vel`` flies unshielded (the
``fly-mavros`` profile, where the bridge reads ``/cmd_vel``), then ``/policy/stats``
(DiagnosticArray stamped like the image: forward-pass time ``infer_ms`` and
callback-to-publish time ``node_ms``). The image of the stamp answered last, published again
(lockstep re-publication: the sim got no command), gets the same command again without a
second forward pass, except at the first re-publication after an acknowledged answer, which
crossed it (:class:`~orbit_msgs_py.runtime.StepAnswer`); a stamp older than the last one (a
restarted sim) resets the recurrent state.

A policy with ``shot_lag`` also needs the onboard shot-lag estimate of each image
(:class:`orbit_policy.shot.ShotProgress`: ``shot_omega`` times the shot clock minus the
heading turned since the shot started; a shot command sets ``shot_omega`` anew). The node
takes the heading from ``/odom`` (its orientation is the camera heading) and acts on an image
once its odometry is in. Parameter ``shot_start`` says when a shot starts:
``step_info`` (the sim) at each step 0 of ``/orbit/step_info``, whose message of the image's
stamp is then also waited for; ``first_image`` (a drone) at the first image, and again after a
failsafe or a restarted stream. ``shot_omega`` (rad/s, > 0 counter-clockwise; 0 = that of the
orbit in the policy's scene) is the angular speed of the shot's reference. The lag goes into
the stats as ``shot_lag``; no shot-lag input is ever taken from the subject's position.

Failsafe, on the wall clock so that it also fires when the sim (and sim time) stops: once an
image has been seen, no image acted on for ``failsafe_periods * frame_period`` (none came, or
none is complete: its odometry or step info missing) makes the node publish a zero Twist every
frame period with a throttled warning that says which; the next image acted on resumes
control with a fresh recurrent state. Malformed images are logged and dropped.

Parameter ``backend``: ``torch`` (default) runs the actor of the policy file ``checkpoint``;
``onnx`` (onnxruntime) and ``torchscript`` run the artifact of ``orbit export`` named by
``checkpoint``. ``torch_threads`` sets the intra-op threads of whichever runtime runs.

Onboard: imports rclpy, the message packages, orbit_msgs_py, orbit_policy, torch and numpy
(and onnxruntime for backend onnx); nothing of the simulator, MPC or trainer.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image

from orbit_msgs_py import codecs
from orbit_msgs_py.contract import STEP_INFO_SHOT, STEP_S, TOPICS
from orbit_msgs_py.runtime import (
    NodeStartError,
    OrbitNode,
    StepAnswer,
    run,
    stats_message,
)
from orbit_msgs_py.stamp_join import NearestStamp
from orbit_msgs_py.validate import MessageError
from orbit_policy.checkpoint import CheckpointError
from orbit_policy.controller import BACKENDS, load_controller
from orbit_policy.export import ExportError
from orbit_policy.observation import odometry_keys, topics_of
from orbit_policy.shot import (
    SHOT_STARTS,
    ShotCommand,
    ShotLagJoin,
    declare_shot_types,
    declared_problem,
    orbit_omega,
    shot_problem,
    shot_type_vector,
)

STATS_TOPIC = "policy/stats"
WARN_THROTTLE_S = 2.0


class PolicyNode(OrbitNode):
    """Runs the actor on each camera image and publishes its command."""

    def __init__(self) -> None:
        super().__init__("orbit_policy")
        checkpoint = self.param("checkpoint", "", "policy file ('' = the committed default), "
                                "or the artifact of `orbit export` for backend onnx/torchscript")
        backend = self.param("backend", "torch", f"inference runtime, one of {BACKENDS}")
        self.frame_period = self.param("frame_period", STEP_S, "expected image period (s; "
                                       "`orbit launch` gives the sim scene's dt)")
        self.failsafe_periods = self.param("failsafe_periods", 3.0,
                                           "zero command after this many periods without image")
        threads = self.param("torch_threads", 1, "torch intra-op threads")
        if threads < 1 or self.frame_period <= 0 or self.failsafe_periods <= 0:
            raise NodeStartError("torch_threads, frame_period and failsafe_periods must be > 0")
        torch.set_num_threads(threads)
        try:
            self.controller = load_controller(checkpoint or None, backend, threads)
        except (FileNotFoundError, CheckpointError, ExportError) as exc:
            raise NodeStartError(str(exc)) from None
        self.size = self.controller.cfg.image_size
        self.inputs = self.controller.cfg.inputs
        self.shot: ShotLagJoin | None = None
        self.shot_start = self.param("shot_start", "step_info",
                                     f"shot-lag policies: when a shot starts, one of {SHOT_STARTS}")
        omega = self.param("shot_omega", 0.0, "shot-lag policies: reference angular speed "
                           "(rad/s, > 0 counter-clockwise); 0 = the orbit of the policy's scene")
        odom_tolerance = self.param("odom_tolerance", 0.05, "odometry inputs: the largest gap "
                                    "(s) between an image's stamp and its odometry's")
        if self.shot_start not in SHOT_STARTS:
            raise NodeStartError(f"shot_start must be one of {SHOT_STARTS}, "
                                 f"got {self.shot_start!r}")
        if not 0 <= odom_tolerance < self.frame_period / 2:
            raise NodeStartError(f"odom_tolerance must be in [0, frame_period / 2), got "
                                 f"{odom_tolerance}")
        topics = self.input_topics()
        limits = self.scene_limits()
        self.accel_max = limits[0] if limits is not None else math.inf
        """Centripetal limit of the policy's scene: a shot's omega (inf: the speed as given)."""
        self.command = self.first_command()
        if "odom" in topics:
            lag_omega = omega or (self.scene_omega() if "shot_lag" in self.inputs else 0.0)
            self.shot = ShotLagJoin(lag_omega, wait_for_step="step_info" in topics)
            self.odometry = NearestStamp(round(odom_tolerance * 1e9))

        self.cmd_pub = self.contract_publisher("cmd_vel", self.param(
            "cmd_vel_topic", self.resolve_topic_name(TOPICS["policy_cmd_vel"].name),
            "command topic: the shield's input (default); cmd_vel flies without the shield"))
        self.answer = StepAnswer(self.cmd_pub)
        self.stats_pub = self.stats_publisher(STATS_TOPIC)
        handlers = {"odom": self.on_odom, "step_info": self.on_info,
                    "shot_command": self.on_shot, "image": self.on_image}
        for role in (*(t for t in topics if t != "image"), "image"):  # the image last
            self.contract_subscription(role, handlers[role])
        self.steady_timer(self.frame_period / 4, self.on_watchdog)

        self.last_ns = -1
        self.last_image_t: float | None = None
        """When the image last acted on came in (perf_counter)."""
        self.image_in_t: float | None = None
        """When the latest new image came in, acted on or not."""
        self.first_image_t: float | None = None
        self.last_zero_t = 0.0
        self.failsafe = False
        self.get_logger().info(f"policy {self.controller.cfg}, backend {backend}, "
                               f"{threads} thread(s), subscribed to {list(topics)}" + (
                                   f", shot omega {self.shot.omega:.4f} rad/s, shots start at "
                                   f"{self.shot_start}" if "shot_lag" in self.inputs else ""))

    def input_topics(self) -> tuple[str, ...]:
        """The contract roles the policy's inputs need (the step info only for a shot lag
        whose shots start at step 0)."""
        topics = topics_of(self.inputs)
        if "shot_lag" not in self.inputs or self.shot_start != "step_info":
            topics = tuple(t for t in topics if t != "step_info")
        return topics

    def scene_omega(self) -> float:
        """The reference's angular speed of the orbit the policy was trained on."""
        orbit = self.controller.meta.get("scene", {}).get("orbit")
        try:
            return orbit_omega(float(orbit["radius"]), float(orbit["speed"]),
                               float(orbit["accel_max"]))
        except (TypeError, KeyError, ValueError, ZeroDivisionError):
            raise NodeStartError("the policy takes the shot lag and its file names no orbit "
                                 "(scene.orbit): set shot_omega") from None

    def scene_limits(self) -> tuple[float, float, float] | None:
        """accel_max and the altitude band of the policy's scene (None if its file lacks them)."""
        scene = self.controller.meta.get("scene", {})
        try:
            return (float(scene["orbit"]["accel_max"]), float(scene["reward"]["z_min"]),
                    float(scene["reward"]["z_max"]))
        except (TypeError, KeyError, ValueError):
            return None

    def first_command(self) -> ShotCommand | None:
        """What a shot policy flies until it is commanded (None: it takes no shot). The types
        a ``shot_type`` policy declares become nameable in commands first."""
        if "shot_type" not in self.inputs:
            return self.scene_shot() if "shot" in self.inputs else None
        try:
            declare_shot_types(self.controller.cfg.shots)
        except ValueError as exc:
            raise NodeStartError(str(exc)) from None
        cmd = self.scene_shot()
        problem = declared_problem(cmd, self.controller.cfg.shots)
        if problem is not None:
            raise NodeStartError(f"the shot of the policy's scene: {problem}")
        return cmd

    def scene_shot(self) -> ShotCommand:
        """The shot of the policy's scene: what a shot policy flies until it is commanded (its
        type and parameters for a ``shot_type`` policy, the three numbers for the others)."""
        orbit = self.controller.meta.get("scene", {}).get("orbit", {})
        typed = "shot_type" in self.inputs
        try:
            return ShotCommand(float(orbit["radius"]), float(orbit["altitude"]),
                               float(orbit["speed"]), orbit.get("shot", "orbit") if typed
                               else "orbit",
                               tuple(tuple(p) for p in orbit.get("params", ())) if typed else ())
        except (TypeError, KeyError, ValueError) as exc:
            raise NodeStartError(f"the policy takes the shot and its file names no shot "
                                 f"(scene.orbit) it can fly until one is commanded: "
                                 f"{str(exc)[:120]}") from None

    # --- inputs -------------------------------------------------------------------------------

    def on_image(self, msg: Image) -> None:
        """Act on a new image (once its odometry is in, for a shot-lag policy)."""
        t0 = time.perf_counter()
        try:
            obs = codecs.decode_image(msg, self.size, self.size)
        except MessageError as exc:
            self.reject("image", exc)
            return
        ns = codecs.stamp_ns(msg)
        if ns == self.last_ns:
            if not self.failsafe:
                self.answer.resend(ns)
            return
        self.image_in_t = t0
        self.first_image_t = self.first_image_t or t0
        if self.shot is None:
            self.act(ns, obs, t0, {})
            return
        self.join(ns, image=(obs, t0))
        odom = self.odometry.want(ns)
        if odom is not None:
            self.join(ns, heading=odom.yaw, odom=odom)

    def on_odom(self, msg: Odometry) -> None:
        """Odometry: cached, and the images waiting for it joined."""
        try:
            odom, ns = codecs.decode_odom(msg), codecs.stamp_ns(msg)
        except MessageError as exc:
            self.reject("odom", exc)
            return
        for image_ns, paired in self.odometry.add(ns, odom):
            self.join(image_ns, heading=paired.yaw, odom=paired)

    def on_shot(self, msg: DiagnosticArray) -> None:
        """A shot command (latched): a new valid one starts a new shot."""
        try:
            cmd = codecs.decode_shot_command(msg)
        except MessageError as exc:
            self.reject("shot_command", exc)
            return
        limits = self.scene_limits()
        problem = shot_problem(cmd, *limits) if limits is not None else None
        if "shot_type" in self.inputs:
            problem = declared_problem(cmd, self.controller.cfg.shots) or problem
        if problem is not None:
            self.get_logger().warn(f"shot command {cmd} dropped: {problem}",
                                   throttle_duration_sec=WARN_THROTTLE_S)
            return
        if cmd == self.command:
            return
        self.command = cmd
        self.controller.reset()
        if self.shot is not None and "shot_lag" in self.inputs and not self.shot.wait_for_step:
            self.shot.new_shot(orbit_omega(cmd.radius, cmd.speed, self.accel_max)
                               if cmd.shot == "orbit" else 0.0)
        self.get_logger().info(f"new shot: {cmd}")

    def on_info(self, msg: DiagnosticArray) -> None:
        try:
            info, ns = codecs.decode_step_info(msg), codecs.stamp_ns(msg)
            step = info["step"]
            if isinstance(step, bool) or not isinstance(step, int):
                raise MessageError(f"step {step!r} is not an integer")
            shot = self.step_shot(info)
        except MessageError as exc:
            self.reject("step_info", exc)
            return
        self.join(ns, step=step, shot=shot)

    def step_shot(self, info: dict[str, Any]) -> tuple[int, float] | None:
        """The sim's shot counter and the shot's omega, if the step info records the shot."""
        if "shot_count" not in info:
            return None
        count, (radius, _, speed) = info["shot_count"], (info.get(k) for k in STEP_INFO_SHOT)
        if isinstance(count, bool) or not isinstance(count, int):
            raise MessageError(f"shot_count {count!r} is not an integer")
        try:
            return count, orbit_omega(float(radius), float(speed), self.accel_max)
        except (TypeError, ValueError, ZeroDivisionError):
            raise MessageError(f"step info shot {radius!r}, {speed!r} is not an orbit") from None

    # --- the shot lag ------------------------------------------------------------------------

    def join(self, ns: int, **part: Any) -> None:
        """Hand a part of stamp ``ns`` to the join; act on the stamp once it is complete."""
        ready = self.shot.add(ns, **part)
        if ready is None:
            return
        if ready.joined_mid_shot:
            self.get_logger().warn("joined a shot after its step 0: its lag counts from here")
        if ready.shot_started:
            self.controller.reset()
        obs, t0 = ready.image
        odom = ready.odom
        self.act(ns, obs, t0, {"shot_lag": ready.lag} if "shot_lag" in self.inputs else {},
                 odometry_keys(odom.position[2], odom.velocity, odom.yaw))

    # --- acting -------------------------------------------------------------------------------

    def act(self, ns: int, image: np.ndarray, t0: float, info: dict[str, float],
            odometry: dict[str, np.ndarray] | None = None) -> None:
        """Run the policy on one image (with the stamp's shot lag ``info`` and odometry keys,
        and the commanded shot) and publish its command and stats."""
        if ns < self.last_ns or self.failsafe:
            self.controller.reset()
        if self.failsafe:
            self.get_logger().info("images are back: resuming control")
            self.failsafe = False
        self.last_ns, self.last_image_t = ns, t0
        obs = {"image": image, **(odometry or {}),
               **{k: np.array([v], np.float32) for k, v in info.items()}}
        if self.command is not None:
            obs["shot"] = np.array(self.command.vector(), np.float32)
            if "shot_type" in self.inputs:
                obs["shot_type"] = np.array(
                    shot_type_vector(self.command, self.controller.cfg.shots), np.float32)
            info = {**info, **dict(zip(STEP_INFO_SHOT, self.command.vector(), strict=True))}
        t1 = time.perf_counter()
        action = self.controller.act(obs)
        t2 = time.perf_counter()
        self.answer.publish(ns, codecs.encode_twist(action))
        t3 = time.perf_counter()
        unmatched = {} if self.shot is None else {"odom_unmatched": self.odometry.unmatched}
        self.stats_pub.publish(stats_message("orbit/policy", ns, {
            "infer_ms": 1e3 * (t2 - t1), "node_ms": 1e3 * (t3 - t0),
            "bad_msgs": self.bad_msgs, **unmatched, **info}))

    def on_watchdog(self) -> None:
        """Failsafe: zero velocity while no image is acted on."""
        since = self.last_image_t if self.last_image_t is not None else self.first_image_t
        if since is None:
            return
        now = time.perf_counter()
        window = self.failsafe_periods * self.frame_period
        if now - since <= window:
            return
        if not self.failsafe or now - self.last_zero_t >= self.frame_period:
            self.cmd_pub.publish(Twist())
            self.last_zero_t = now
        self.failsafe = True
        if self.shot is not None:
            self.shot.new_stream()
        if self.shot is not None and now - self.image_in_t <= window:
            why = (f"images arrive but none is complete: no odometry within odom_tolerance of "
                   f"their stamps ({self.odometry.unmatched} unmatched so far) or no step info")
        else:
            why = f"no image for {now - self.image_in_t:.1f} s"
        self.get_logger().warn(f"{why}: commanding zero velocity",
                               throttle_duration_sec=WARN_THROTTLE_S)

    def on_shutdown(self) -> None:
        """Leave a zero command behind."""
        self.answer.final_zero()


def main(args: list[str] | None = None) -> int:
    """Console script ``orbit-policy``."""
    return run(PolicyNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

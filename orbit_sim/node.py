"""The sim node: OrbitEnv on the topic contract of orbit_msgs_py.

The episodes, stamps and lockstep waits are decided by the ROS-free
:class:`~orbit_sim.episode_runner.EpisodeRunner`; this node declares the parameters, creates
the entities, turns the runner's steps into messages and publishes them.

Step k of an episode is published as ``/clock``, ground truth (target; obstacles at step 0,
latched), ``orbit/reference`` and its horizon, ``odom``, ``/tf`` (odom -> base_link),
``scan``, ``orbit/reward`` (transitions only, so from step 1 on), ``orbit/step_info``,
``camera/camera_info`` and, last, the image; ``/tf_static`` (the camera and LiDAR mounts,
latched) once, from a one-shot timer at the first spin. Every frame id carries the read-only
parameter ``frame_prefix`` (robot_state_publisher's convention; default '' in the root
namespace, else the namespace without its leading slash plus '/': ``drone1/base_link`` under
``/drone1``), so the drones of several namespaced graphs stay apart in the one ``/tf`` tree.
Every per-step message is stamped ``t_k = offset + k * T`` (integer ns). The episode offset
continues from the last stamp, so stamps never repeat within a run.
A topic without subscribers is not even encoded (lazy publishing; the latched obstacles are
always published). ``/cmd_vel`` (Twist,
base_link) is the action; a malformed one is logged and dropped; its angular part is ignored
(the camera heading follows the image tracker). With ``cmd_input`` mavros (realtime mode
only) the action comes from the bridge's MAVROS setpoints instead (``mavros_cmd_topic``,
default ``mavros/setpoint_velocity/cmd_vel`` in the node's namespace, TwistStamped in local
ENU, frame ``map``), rotated into base_link at the sim's own heading.
Parameter ``camera_yaw`` (:mod:`orbit_sim.camera_yaw`): ``tracker`` (default) turns the camera
with the sim's own image tracker and ignores the setpoints' angular z; ``command`` (with
``cmd_input`` mavros) turns it at the setpoints' angular z instead (within the camera's
``yaw_rate_max``; zero when the command is stale, and until the first one), as a real drone's
heading: the tracker node's yaw rate, passed on by the bridge with ``yaw_source: tracker``.
``/orbit/sim_stats`` (DiagnosticArray, every 0.5 s wall) reports env step, loop and
command-wait times for the launcher's status line.

The shot: parameter ``shot`` ("radius,altitude,speed", signed radius as in PX4; "" = the
scene's ``[orbit]`` table) is the initial one; the latched ``/orbit/shot`` commands it at
flight time. A valid changed command starts a new shot from where the UAV is
(:meth:`OrbitEnv.set_shot`: the reference restarts at its bearing, the shot clock and the shot
lag reset), is logged and holds for the next episodes too; one the scene cannot fly
(v^2/|r| > accel_max, altitude outside the band) is dropped with a warning and counted
(``rejected_shots`` in the summary). The step info carries the shot flown
(``shot_radius``, ``shot_altitude``, ``shot_speed``) and ``shot_count``, the shots started in
the episode, so a bag shows every change; the teacher follows through the reference path.

Start-up barrier: with ``wait_for_subscribers`` N > 0 the sim publishes nothing (no
``/clock``, no step 0) until its image topic has at least N matched subscriptions, polled on
the mode's timer. The consumers (policy, trainer, recorder) subscribe only once their imports
and checkpoint are loaded, so a matched subscription means a ready consumer. After
``wait_timeout`` seconds (0: never) it starts anyway with a warning. With
``wait_for_command`` (which the launcher sets when a launched node flies) the realtime mode
also waits, as lockstep always does, for a /cmd_vel publisher and then ``lockstep_settle``
seconds for discovery, so that the answer to step 0 is not lost to a publisher that has not
matched yet (the drone would hover for a tick). Once started it never waits again.

Modes (parameter ``mode``):

* ``realtime``: a wall-clock timer at T steps the env with the last command (zero-order
  hold); a command older than ``stale_timeout`` is replaced by hovering (zero velocity), with
  a throttled warning.
* ``lockstep``: publish step k, take the first /cmd_vel received after that, step at once.
  The first step is published once /cmd_vel has a publisher and the start-up barrier is
  passed (both for ``lockstep_settle``, for discovery); if no command comes within
  ``lockstep_resend`` the same step is published again, so a responder must answer each
  stamp once and re-send that answer at a re-publication, except where it crossed it (the
  orbit nodes' :class:`~orbit_msgs_py.runtime.StepAnswer`). After a step published again, a
  command equal to its answer is held as that answer's late duplicate, not taken for the next
  step (see :mod:`orbit_sim.episode_runner`; ``duplicate_cmds`` in the stats and the
  summary). Under a seed the trajectory equals OrbitEnv stepped in-process with the same
  actions.

After the terminal (terminated/truncated) step has been published, the next command (or
tick) starts the next episode instead of stepping; so does a call of ``~/reset``
(std_srvs/Trigger). The node exits 0 after ``max_steps`` env steps or ``episodes`` episodes
(0 = no limit); on the way out it waits (at most ``ACK_TIMEOUT_S``) until reliable
subscribers acknowledged the last step, then writes ``summary_path``: the EpisodeMetrics
summary of every episode with its trajectory, and the graph timing.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.subscription import Subscription
from std_srvs.srv import Trigger

from orbit_mpc.frames import world_to_base
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import TOPICS
from orbit_msgs_py.frames import (
    PinholeCamera,
    odom_transform,
    static_transforms,
)
from orbit_msgs_py.names import BASE_FRAME, CAMERA_OPTICAL_FRAME, LIDAR_FRAME, ODOM_FRAME
from orbit_msgs_py.runtime import (
    ACK_TIMEOUT_S,
    NodeStartError,
    OrbitNode,
    Settable,
    run,
    stats_message,
    wait_for_acks,
)
from orbit_msgs_py.validate import MessageError
from orbit_policy.bridge import MAVROS_FRAME, OUTPUT_TOPICS
from orbit_policy.shot import ShotCommand
from orbit_sim.camera_yaw import CAMERA_YAWS
from orbit_sim.env import OrbitEnv
from orbit_sim.episode_runner import Advance, EpisodeConfig, EpisodeRunner, SimStep, episode_line
from orbit_sim.scene import SceneError, load_scene

MODES = ("realtime", "lockstep")
CMD_INPUTS = ("twist", "mavros")
STATS_TOPIC = "orbit/sim_stats"
STATS_PERIOD_S = 0.5
WATCH_PERIOD_S = 0.02
TF_STATIC_DELAY_S = 0.01
"""The one-shot timer that publishes ``/tf_static`` (``__init__`` only creates entities)."""
WARN_THROTTLE_S = 2.0
TIMING_WINDOW = 100_000

Encoders = list[tuple[str, Callable[[], Any]]]
"""The messages of a step as (contract role, encoder), in publish order."""


def parse_start(text: str) -> tuple[float, float] | None:
    """``""`` (random start on the start circle) or ``"x,y"`` in metres."""
    if not text.strip():
        return None
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise NodeStartError(f"parameter start: expected 'x,y' in metres, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise NodeStartError(f"parameter start: {text!r} is not finite")
    return x, y


def parse_shot(text: str) -> ShotCommand | None:
    """``""`` (the scene's shot) or ``"radius,altitude,speed"`` (signed radius, PX4)."""
    if not text.strip():
        return None
    try:
        radius, altitude, speed = (float(v) for v in text.split(","))
        return ShotCommand(radius, altitude, speed)
    except ValueError as exc:
        raise NodeStartError(f"parameter shot: expected 'radius,altitude,speed', got {text!r} "
                             f"({exc})") from None


def percentiles(values: list[float]) -> dict[str, float] | None:
    """Median and 99th percentile of a sample (None when it is empty)."""
    if not values:
        return None
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99))}


class SimNode(OrbitNode):
    """Publishes the Orbit world step by step and applies /cmd_vel."""

    def __init__(self) -> None:
        super().__init__("orbit_sim")
        scene = self.param("scene", "paper", "scene name or TOML path")
        self.mode = self.param("mode", "realtime", "realtime | lockstep")
        defaults = EpisodeConfig()
        self.seed = self.param("seed", defaults.seed, "seed of the first reset")
        start = parse_start(self.param("start", "", "'' (random on the start circle) or x,y"))
        shot = parse_shot(self.param("shot", "", "initial shot 'radius,altitude,speed' "
                                     "('' = the scene's)"))
        max_episodes = self.param("episodes", defaults.episodes,
                                  "exit after this many episodes (0: never)")
        max_steps = self.param("max_steps", defaults.max_steps,
                               "exit after this many env steps (0: never)")
        self.summary_path = self.param("summary_path", "", "write the run's metrics here on exit")
        self.record_timing = self.param("record_timing", False, "per-step timing in the summary")
        self.settle_s = self.param("lockstep_settle", 0.5,
                                   "wait after /cmd_vel is published and the barrier passed (s;"
                                   " lockstep, and realtime with wait_for_command)")
        self.resend_s = self.param("lockstep_resend", 2.0, "re-publish a step unanswered this long"
                                   " (s; 0: never; settable at run time)",
                                   dynamic=Settable("resend_s", low=0.0))
        self.wait_subs = self.param("wait_for_subscribers", 0,
                                    "image subscriptions to wait for before step 0 (0: none)")
        self.wait_timeout_s = self.param("wait_timeout", 60.0,
                                         "then start anyway, with a warning (s; 0: never)")
        self.wait_cmd = self.param("wait_for_command", False,
                                   "realtime: also wait for a /cmd_vel publisher before step 0")
        self.cmd_input = self.param("cmd_input", "twist", f"command input, one of {CMD_INPUTS}")
        self.camera_yaw = self.param("camera_yaw", "tracker", f"what turns the camera, one of "
                                     f"{CAMERA_YAWS} (command: the setpoints' yaw rate)")
        self.frame_prefix = self.frame_prefix_param()
        if self.mode not in MODES:
            raise NodeStartError(f"parameter mode: {self.mode!r} is not one of {MODES}")
        if self.wait_subs < 0 or self.wait_timeout_s < 0:
            raise NodeStartError("parameters wait_for_subscribers and wait_timeout must be >= 0")
        if self.camera_yaw not in CAMERA_YAWS:
            raise NodeStartError(f"parameter camera_yaw: {self.camera_yaw!r} is not one of "
                                 f"{CAMERA_YAWS}")
        if self.camera_yaw == "command" and self.cmd_input != "mavros":
            raise NodeStartError("camera_yaw command turns the camera at the yaw rate of the "
                                 "MAVROS setpoints: it needs cmd_input mavros")
        config = EpisodeConfig(seed=self.seed, start=start, shot=shot, max_steps=max_steps,
                               episodes=max_episodes, lockstep=self.mode == "lockstep")
        try:
            self.env = OrbitEnv(load_scene(scene), camera_yaw=self.camera_yaw)
            self.runner = EpisodeRunner(self.env, config)
        except (SceneError, FileNotFoundError) as exc:
            raise NodeStartError(f"scene {scene!r}: {exc}") from None
        dt = self.env.scene.dt
        self.stale_s = self.param("stale_timeout", 3 * dt, "hover when the command is older (s;"
                                  " settable at run time)", dynamic=Settable("stale_s", low=0.0))

        self.pubs = {role: self.contract_publisher(role)
                     for role in ("clock", "image", "camera_info", "scan", "odom", "tf",
                                  "target", "obstacles", "reference", "reference_path",
                                  "reward", "step_info")
                     + (("target_twist",) if self.env.subject.moving else ())}
        cam = self.env.scene.camera
        self.camera = PinholeCamera(cam.size, cam.size, cam.fov_deg)
        self.tf_static_pub = self.contract_publisher("tf_static")
        self.tf_static_timer = self.steady_timer(TF_STATIC_DELAY_S, self.on_tf_static)
        self.stats_pub = self.stats_publisher(STATS_TOPIC)
        self.cmd_sub = self.command_subscription()
        self.contract_subscription("shot_command", self.on_shot)
        self.create_service(Trigger, "~/reset", self.on_reset)
        if self.mode == "realtime":
            self.steady_timer(dt, self.on_tick)
        else:
            self.steady_timer(WATCH_PERIOD_S, self.on_watch)
        self.steady_timer(STATS_PERIOD_S, self.on_stats)

        self.cmd = np.zeros(3)
        self.yaw_rate = 0.0
        self.cmd_t: float | None = None
        self.ready_since: float | None = None
        self.barrier_passed = self.wait_subs == 0
        self.created_t = time.perf_counter()
        self.pub_t = 0.0
        self.first_pub_t: float | None = None
        self.last_step_t = 0.0
        self.prev_step_t = time.perf_counter()
        self.bad_cmds = 0
        self.rejected_shots = 0
        self.stale_steps = 0
        self.timing: deque[tuple[int, float]] = deque(maxlen=TIMING_WINDOW)
        self.step_times: deque[tuple[float, float]] = deque(maxlen=TIMING_WINDOW)
        self.window_steps: list[tuple[float, float]] = []  # (env step, loop) ms
        self.window_waits: list[float] = []
        self.get_logger().info(f"scene {self.env.scene.name!r}, mode {self.mode}, seed {self.seed}"
                               f", start {start or 'random'}")

    def command_subscription(self) -> Subscription:
        """The command input: /cmd_vel (Twist, base_link), or for ``cmd_input`` mavros the
        bridge's MAVROS setpoints (TwistStamped, local ENU; realtime only)."""
        if self.cmd_input not in CMD_INPUTS:
            raise NodeStartError(f"parameter cmd_input: {self.cmd_input!r} is not one of "
                                 f"{CMD_INPUTS}")
        if self.cmd_input == "twist":
            return self.contract_subscription("cmd_vel", self.on_cmd)
        if self.mode != "realtime":
            raise NodeStartError("cmd_input mavros needs mode realtime: the bridge streams its "
                                 "held command at its own rate, so the first setpoint after a "
                                 "lockstep step would be the previous step's command")
        topic = self.param("mavros_cmd_topic", self.resolve_topic_name(OUTPUT_TOPICS["mavros"]),
                           "cmd_input mavros: the setpoint topic")
        return self.create_subscription(TwistStamped, topic, self.on_mavros_cmd,
                                        TOPICS["cmd_vel"].qos)

    def on_mavros_cmd(self, msg: TwistStamped) -> None:
        """A MAVROS setpoint (ENU): rotated into base_link at the current heading, then taken
        as a /cmd_vel (with its yaw rate); a malformed one is logged and dropped."""
        try:
            enu = codecs.decode_twist_stamped(msg, frame_id=MAVROS_FRAME)
        except MessageError as exc:
            self.bad_cmds += 1
            self.get_logger().warn(f"dropped a malformed MAVROS setpoint: {str(exc)[:120]}",
                                   throttle_duration_sec=WARN_THROTTLE_S)
            return
        self.on_cmd(codecs.encode_twist(world_to_base(enu, self.env.yaw), msg.twist.angular.z))

    # --- callbacks ----------------------------------------------------------------------------

    def on_shot(self, msg: Any) -> None:
        """A shot command: a valid changed one starts a new shot now (and for the next
        episodes); an invalid one is dropped with a warning and counted."""
        try:
            cmd = codecs.decode_shot_command(msg)
        except MessageError as exc:
            self.rejected_shots += 1
            self.reject("shot_command", exc)
            return
        try:
            if not self.runner.set_shot(cmd):
                return
        except SceneError as exc:
            self.rejected_shots += 1
            self.get_logger().warn(f"shot command dropped ({self.rejected_shots} so far): {exc}",
                                   throttle_duration_sec=WARN_THROTTLE_S)
            return
        self.get_logger().info(f"new shot at step {self.env.steps}: radius {cmd.radius:g} m, "
                               f"altitude {cmd.altitude:g} m, speed {cmd.speed:g} m/s")

    def on_cmd(self, msg: Twist) -> None:
        """Record (realtime) or apply (lockstep) a command; malformed ones are dropped."""
        t = time.perf_counter()
        try:
            action = codecs.decode_twist(msg)
        except MessageError as exc:
            self.bad_cmds += 1
            self.get_logger().warn(f"dropped a malformed /cmd_vel: {exc}",
                                   throttle_duration_sec=WARN_THROTTLE_S)
            return
        if self.mode == "realtime":
            self.cmd, self.yaw_rate, self.cmd_t = action, codecs.decode_yaw_rate(msg), t
            return
        awaited_ns, t0 = self.runner.last_ns, time.perf_counter()
        advance = self.runner.command(action)
        if advance is None:
            self.get_logger().warn(
                "a /cmd_vel equal to the answer of the step published again: held as its late "
                "duplicate" if self.runner.waiting else
                "a /cmd_vel arrived while no step awaits one: dropped",
                throttle_duration_sec=WARN_THROTTLE_S)
            return
        wait_ms = 1e3 * (t - self.pub_t)
        self.timing.append((awaited_ns, wait_ms))
        self.window_waits.append(wait_ms)
        self.take(advance, t0)

    def on_tf_static(self) -> None:
        """Publish the camera and LiDAR mounts on ``/tf_static`` (latched), once."""
        self.tf_static_timer.cancel()
        mounts = static_transforms(self.env.scene.camera.pitch_deg)
        self.tf_static_pub.publish(codecs.encode_transforms(
            [t.prefixed(self.frame_prefix) for t in mounts], 0))

    def on_tick(self) -> None:
        """Realtime: step with the held command, or hover when it is stale."""
        if not self.runner.started:
            if self.ready_to_start(time.perf_counter()):
                self.take(self.runner.start())
            return
        age = math.inf if self.cmd_t is None else time.perf_counter() - self.cmd_t
        action, yaw_rate = self.cmd, self.yaw_rate
        if age > self.stale_s:
            action, yaw_rate = np.zeros(3), 0.0
            self.stale_steps += 1
            since = "yet" if self.cmd_t is None else f"for {age:.1f} s"
            self.get_logger().warn(f"no fresh /cmd_vel {since}: hovering",
                                   throttle_duration_sec=WARN_THROTTLE_S)
        if self.camera_yaw == "command":
            self.env.command_yaw_rate(yaw_rate)
        t0 = time.perf_counter()
        self.take(self.runner.advance(action), t0)

    def on_watch(self) -> None:
        """Lockstep: start once a command publisher exists and the start-up barrier is passed;
        take a held command that no other followed, or re-publish an unanswered step."""
        now = time.perf_counter()
        if not self.runner.started:
            if self.ready_to_start(now):
                self.take(self.runner.start())
            return
        advance = self.runner.release_held(now - self.pub_t, self.resend_s)
        if advance is not None:
            self.get_logger().info("the held /cmd_vel had no successor: taken as the answer")
            self.take(advance, now)
            return
        step = self.runner.resend(now - self.pub_t, self.resend_s)
        if step is not None:
            self.get_logger().warn(f"no /cmd_vel for step {self.env.steps} in {self.resend_s} s:"
                                   " publishing it again")
            self.publish(step)

    def ready_to_start(self, now: float) -> bool:
        """Whether step 0 may go out: the start-up barrier is passed and, in lockstep or with
        ``wait_for_command``, /cmd_vel has had a publisher (and the barrier held) for
        ``lockstep_settle`` seconds."""
        subscribed = self.subscribers_ready(now)
        if self.mode == "realtime" and not self.wait_cmd:
            return subscribed
        if self.cmd_sub.get_publisher_count() == 0:
            self.ready_since = None
            self.get_logger().info("waiting for a /cmd_vel publisher", throttle_duration_sec=5.0)
            return False
        if not subscribed:
            self.ready_since = None
            return False
        if self.ready_since is None:
            self.ready_since = now
        return now - self.ready_since >= self.settle_s

    def subscribers_ready(self, now: float) -> bool:
        """The start-up barrier: whether the image has ``wait_for_subscribers`` matched
        subscriptions, or ``wait_timeout`` has passed (with a warning). Passed once, it stays
        passed."""
        if self.barrier_passed:
            return True
        count = self.pubs["image"].get_subscription_count()
        waited = now - self.created_t
        log = self.get_logger()
        if count >= self.wait_subs:
            log.info(f"{count} image subscriber(s) after {waited:.1f} s: start-up barrier passed")
            self.barrier_passed = True
        elif self.wait_timeout_s and waited >= self.wait_timeout_s:
            log.warning(f"only {count} of {self.wait_subs} image subscriber(s) after "
                        f"{self.wait_timeout_s:g} s (wait_timeout): starting anyway")
            self.barrier_passed = True
        else:
            log.info(f"waiting for {self.wait_subs} image subscriber(s), {count} so far",
                     throttle_duration_sec=5.0)
        return self.barrier_passed

    def on_reset(self, request: Trigger.Request, response: Trigger.Response
                 ) -> Trigger.Response:
        """Start a new episode at the next step (the pending command is consumed first)."""
        del request
        self.runner.request_reset()
        response.success = True
        response.message = f"episode {self.runner.episode + 1} starts at the next step"
        return response

    def on_stats(self) -> None:
        """Publish loop statistics of the last window (for the launcher's status line)."""
        steps, self.window_steps = self.window_steps, []
        waits, self.window_waits = self.window_waits, []
        if not steps:
            return
        self.stats_pub.publish(stats_message("orbit/sim_stats", self.runner.last_ns, {
            "steps": self.runner.total_steps,
            "episode": self.runner.episode,
            "step_ms": float(np.mean([ms for ms, _ in steps])),
            "loop_ms": float(np.mean([ms for _, ms in steps])),
            "cmd_wait_ms": float(np.median(waits)) if waits else 0.0,
            "stale_steps": self.stale_steps,
            "bad_cmds": self.bad_cmds,
            "duplicate_cmds": self.runner.duplicates,
        }))

    # --- steps --------------------------------------------------------------------------------

    def take(self, advance: Advance, t0: float | None = None) -> None:
        """Publish what the runner produced, log an ended episode, and end the node when the
        runner is done. ``t0``: when the env step began (perf_counter), for the stats; None
        for step 0."""
        t1 = time.perf_counter()
        timed = t0 is not None and advance.step.ground_truth.step > 0
        if timed:
            self.window_steps.append((1e3 * (t1 - t0), 1e3 * (t1 - self.prev_step_t)))
            self.prev_step_t = t1
        self.publish(advance.step)
        if timed:
            self.step_times.append((1e3 * (t1 - t0), 1e3 * (time.perf_counter() - t1)))
        if advance.ended is not None:
            self.get_logger().info(episode_line(advance.ended))
        self.done = self.runner.done

    def encode(self, step: SimStep) -> Encoders:
        """The messages of one step as (role, encoder), in publish order (image last), every
        frame id under ``frame_prefix``."""
        ns, gt, prefix = step.ns, step.ground_truth, self.frame_prefix
        subject = self.env.subject.state
        odom, base, optical, lidar = (prefix + frame for frame in (
            ODOM_FRAME, BASE_FRAME, CAMERA_OPTICAL_FRAME, LIDAR_FRAME))
        msgs = [
            ("clock", lambda: codecs.encode_clock(ns)),
            ("obstacles", lambda: codecs.encode_obstacles(*step.obstacles, ns, odom)),
            ("target", lambda: codecs.encode_pose_stamped(gt.target, subject.heading, ns, odom)),
            ("target_twist", lambda: codecs.encode_twist_stamped(
                gt.target_velocity, ns, subject.yaw_rate, frame_id=odom)),
            ("reference", lambda: codecs.encode_pose_stamped(gt.q_d, step.heading, ns, odom)),
            ("reference_path", lambda: codecs.encode_reference_path(
                gt.q_ref, ns, step_ns=self.runner.step_ns, frame_id=odom)),
            ("odom", lambda: codecs.encode_odom(gt.q, gt.yaw, gt.a_prev, ns, frame_id=odom,
                                                child_frame_id=base)),
            ("tf", lambda: codecs.encode_transforms(
                [odom_transform(gt.q, gt.yaw).prefixed(prefix)], ns)),
            ("scan", lambda: codecs.encode_scan(step.scan, ns, self.env.scene.lidar.range_max,
                                                angle_min=0.0, frame_id=lidar)),
            ("reward", lambda: codecs.encode_reward(step.reward_terms, ns)),
            ("step_info", lambda: codecs.encode_step_info(step.step_info, ns)),
            ("camera_info", lambda: codecs.encode_camera_info(self.camera, ns, optical)),
            ("image", lambda: codecs.encode_image(step.image, ns, optical)),
        ]
        skip = {"reward"} if step.reward_terms is None else set()
        if not self.env.subject.moving:
            skip.add("target_twist")
        if step.obstacles is None:
            skip.add("obstacles")
        return [(role, make) for role, make in msgs if role not in skip]

    def publish(self, step: SimStep) -> None:
        """Publish one step; a topic nobody subscribes is not even encoded (lazy publishing),
        except the latched obstacles. The image publish time starts the command wait."""
        for role, make in self.encode(step):
            pub = self.pubs[role]
            if role == "image":
                self.pub_t = time.perf_counter()
                if self.first_pub_t is None:
                    self.first_pub_t = self.pub_t
            if role == "obstacles" or pub.get_subscription_count() > 0:
                pub.publish(make())
        self.last_step_t = time.perf_counter()

    # --- shutdown -----------------------------------------------------------------------------

    def on_shutdown(self) -> None:
        """Let the reliable subscribers (a recorder, the trainer) acknowledge every message
        of the last step, the image and scan included (their publishers are reliable, so a
        reliable reader of them is waited for; only the best-effort ``/clock`` and
        best-effort readers are not), then write the summary of the run (a cut-short
        episode is included, marked so)."""
        try:
            acked = wait_for_acks(list(self.pubs.values()))
        except Exception as exc:  # the context is already shut down: nothing to wait for
            self.get_logger().warning(f"cannot wait for acknowledgements: {exc!r}")
        else:
            if not acked:
                self.get_logger().warning("not every reliable subscriber acknowledged the "
                                          f"last step within {ACK_TIMEOUT_S} s")
        ended = self.runner.cut_short()
        if ended is not None:
            self.get_logger().info(episode_line(ended))
        if self.summary_path:
            path = Path(self.summary_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(self.summary(), indent=1) + "\n")
            self.get_logger().info(f"wrote {path}")
        self.env.close()

    def summary(self) -> dict[str, Any]:
        """Metrics of every episode plus graph throughput and timing."""
        wall = (self.last_step_t - self.first_pub_t) if self.first_pub_t is not None else 0.0
        rt = [r for _, r in self.timing]
        out: dict[str, Any] = {
            "scene": self.env.scene.name, "mode": self.mode, "seed": self.seed,
            "steps": self.runner.total_steps, "episodes": self.runner.episodes, "wall_s": wall,
            "steps_per_s": self.runner.total_steps / wall if wall > 0 else 0.0,
            "bad_cmds": self.bad_cmds, "duplicate_cmds": self.runner.duplicates,
            "rejected_shots": self.rejected_shots,
            "stale_steps": self.stale_steps,
            "cmd_wait_ms": percentiles(rt),
            "env_step_ms": percentiles([e for e, _ in self.step_times]),
            "publish_ms": percentiles([p for _, p in self.step_times]),
        }
        if self.record_timing:
            out["timing"] = {"stamp_ns": [s for s, _ in self.timing], "cmd_wait_ms": rt}
        return out


def main(args: list[str] | None = None) -> int:
    """Console script ``orbit-sim``."""
    return run(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

"""The teacher node: MPCTeacher on the ground truth of the sim.

For step k it joins, by exact stamp ``t_k`` (int ns), the odometry (q; yaw = base_link yaw,
the camera heading; a_prev = the odom twist, the world velocity executed into step k), the
reference horizon (q_ref) and the step info (episode and step index). The bounding spheres
come from the latched obstacles of the episode, stamped with its first step ``t_k - k * T``;
the step period T is the sim's, read off the reference path (its first pose is stamped
``t_k + T``), with a throttled warning when it differs from the teacher scene's ``dt``. A step
that has waited ``OBSTACLE_WAIT_S`` for its episode's obstacles is warned about (throttled).
When the scene's subject moves (``[subject.path]``), each step also joins the subject's
pose (``ground_truth/target``) and twist (``ground_truth/target_twist``): its sphere is moved
there and predicted at that velocity over the horizon, as in :class:`OrbitEnv`'s ground truth.
Arrival order does not matter; a complete step is solved once, and the warm start is dropped
at every new episode. A step published again (lockstep re-publication: the sim got no command)
is not solved again, but its answer is re-sent on ``/teacher/cmd_vel`` (and, flying, on
``/cmd_vel``), except at the first re-publication after an answer every reader acknowledged,
which crossed it (:class:`~orbit_msgs_py.runtime.StepAnswer`); consumers keep the first
answer per stamp.

Inputs are checked against the MPC's config before use (see docs/hardening.md): a reference
path of fewer than ``horizon`` poses or more obstacle spheres than ``n_spheres`` is dropped
and counted (``bad_msgs``); a state outside the arena is answered by the MPC's fallback
without a solve (``rejected`` in the stats).

The MPC is ``MPCTeacher.for_scene`` of parameter ``scene`` (the same teacher as ``orbit eval``;
keep it equal to the sim's scene); every MPCConfig field is a parameter with that default.
It publishes a_MPC in base_link as ``/teacher/cmd_vel`` (TwistStamped, stamped ``t_k``), with
``fly:=true`` also as ``/cmd_vel``, and per step ``/teacher/stats`` (DiagnosticArray: solve
time, success, fallback, counters, ``bad_msgs``); every ``log_every`` steps it logs the solve
statistics of the last ``log_every`` (at most ``SOLVE_WINDOW``) solves.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict, deque
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from visualization_msgs.msg import MarkerArray

from orbit_mpc.config import MPCConfig
from orbit_mpc.teacher import MPCTeacher, teacher_config
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import ODOM_FRAME
from orbit_msgs_py.names import BASE_FRAME
from orbit_msgs_py.runtime import (
    NodeStartError,
    OrbitNode,
    Settable,
    StepAnswer,
    run,
    stats_message,
)
from orbit_msgs_py.stamp_join import StampJoin
from orbit_msgs_py.validate import MessageError
from orbit_sim.ground_truth import GroundTruth
from orbit_sim.scene import SceneError, load_scene

STATS_TOPIC = "teacher/stats"
MAX_PENDING = 64
"""Incomplete steps kept for the join; older ones are dropped (their messages were lost)."""
MAX_OBSTACLE_SETS = 4
SOLVE_WINDOW = 10_000
"""Solve times kept for the periodic log line."""
OBSTACLE_WAIT_S = 1.0
"""How long a complete step may wait for its episode's obstacles before a warning."""
WARN_THROTTLE_S = 2.0


class TeacherNode(OrbitNode):
    """Solves the orbit MPC for every complete step and publishes the teacher's action."""

    def __init__(self) -> None:
        super().__init__("orbit_teacher")
        scene_name = self.param("scene", "paper", "scene whose teacher config is the default")
        try:
            scene = load_scene(scene_name, calibrated=False)
        except (SceneError, FileNotFoundError) as exc:
            raise NodeStartError(f"scene {scene_name!r}: {exc}") from None
        base = teacher_config(scene)
        self.step_ns = codecs.sec_to_ns(scene.dt)
        values = {f.name: self.param(f.name, getattr(base, f.name), f"MPCConfig.{f.name}")
                  for f in dataclasses.fields(MPCConfig)}
        values["v_max"] = tuple(values["v_max"])
        if values["arena"] is not None:
            values["arena"] = tuple(values["arena"])
        try:
            cfg = MPCConfig(**values)
        except (TypeError, ValueError) as exc:
            raise NodeStartError(f"MPC parameters: {exc}") from None
        high = self.param("action_high", list(scene.velocity_limit),
                          "clip of the base_link action (m/s)")
        self.fly = self.param("fly", False, "also publish the action on /cmd_vel")
        self.base_frame = self.frame_prefix_param() + BASE_FRAME
        self.log_every = self.param("log_every", 50, "log solve statistics every N steps",
                                    dynamic=Settable("log_every", low=0))
        self.teacher = MPCTeacher(cfg, action_high=tuple(high))
        self.teacher.mpc.abandon = self.stop_requested  # a signal ends a solve at once

        self.teacher_answer = StepAnswer(self.contract_publisher("teacher_cmd_vel"))
        self.cmd_answer = StepAnswer(self.contract_publisher("cmd_vel")) if self.fly else None
        self.stats_pub = self.stats_publisher(STATS_TOPIC)
        self.contract_subscription("odom", self.on_odom)
        self.contract_subscription("reference_path", self.on_path)
        self.contract_subscription("step_info", self.on_info)
        self.contract_subscription("obstacles", self.on_obstacles)
        self.moving = scene.subject.path is not None
        """The scene's subject moves: each step also joins its pose and twist."""
        if self.moving:
            self.contract_subscription("target", self.on_target)
            self.contract_subscription("target_twist", self.on_target_twist)

        self.steps = StampJoin(("odom", "path", "info")
                               + (("target", "twist") if self.moving else ()), MAX_PENDING)
        self.spheres: OrderedDict[int, np.ndarray] = OrderedDict()
        self.episode: int | None = None
        self.solve_ms: deque[float] = deque(maxlen=SOLVE_WINDOW)
        self.since_log = 0
        self.fallbacks = 0
        self.no_obstacles_since: float | None = None
        """When a complete step first found no obstacles of its episode (None: solving)."""
        self.get_logger().info(f"MPC {cfg.solver}, horizon {cfg.horizon}, fly={self.fly}")

    # --- inputs -------------------------------------------------------------------------------

    def on_odom(self, msg: Odometry) -> None:
        self.add(msg, "odom", codecs.decode_odom)

    def on_path(self, msg: Path) -> None:
        self.add(msg, "path", lambda m: codecs.decode_reference_path(
            m, min_poses=self.teacher.cfg.horizon))

    def on_info(self, msg: DiagnosticArray) -> None:
        self.add(msg, "info", codecs.decode_step_info)

    def on_target(self, msg: PoseStamped) -> None:
        self.add(msg, "target", lambda m: codecs.decode_pose_stamped(m)[0])

    def on_target_twist(self, msg: TwistStamped) -> None:
        self.add(msg, "twist", lambda m: codecs.decode_twist_stamped(m, ODOM_FRAME))

    def on_obstacles(self, msg: MarkerArray) -> None:
        """Keep the spheres of the last few episodes, keyed by their first step's stamp."""
        try:
            _, spheres = codecs.decode_obstacles(msg, max_spheres=self.teacher.cfg.n_spheres)
            if not msg.markers:
                raise MessageError("obstacle array has no markers")
            ns = codecs.stamp_ns(msg.markers[0])
        except MessageError as exc:
            self.reject("obstacles", exc)
            return
        self.spheres[ns] = spheres
        while len(self.spheres) > MAX_OBSTACLE_SETS:
            self.spheres.popitem(last=False)
        for stamp in self.steps.ready_stamps():
            self.try_solve(stamp)

    def add(self, msg: Any, part: str, decode: Any) -> None:
        """Decode one input of a step and solve the step once it is complete."""
        try:
            value = decode(msg)
            ns = codecs.stamp_ns(msg)
        except MessageError as exc:
            self.reject(part, exc)
            return
        if ns == self.steps.last:
            if part == "info":
                for answer in (self.cmd_answer, self.teacher_answer):
                    if answer is not None:
                        answer.resend(ns)
            return
        self.steps.add(ns, **{part: value})
        if self.steps.ready(ns):
            self.try_solve(ns)

    # --- solve --------------------------------------------------------------------------------

    def try_solve(self, ns: int) -> None:
        """Solve step ``ns`` if its episode's obstacles are known; publish the action."""
        pending = self.steps.peek(ns)
        info = pending["info"]
        first = ns - int(info["step"]) * self.step_period(ns, pending["path"])
        spheres = self.spheres.get(first)
        if spheres is None:
            self.missing_obstacles(ns, first, info)
            return
        self.no_obstacles_since = None
        parts = self.steps.take(ns)
        if info["episode"] != self.episode or info["step"] == 0:
            self.teacher.reset()
            self.episode = info["episode"]
        odom = parts["odom"]
        velocity = None
        if self.moving:  # the subject's sphere (the last) where it is now, moving on
            spheres, velocity = spheres.copy(), np.zeros((len(spheres), 3))
            spheres[-1, :3], velocity[-1] = parts["target"], parts["twist"]
        gt = GroundTruth(q=odom.position, yaw=odom.yaw, a_prev=odom.velocity, spheres=spheres,
                         q_ref=parts["path"].positions, step=int(info["step"]),
                         sphere_velocity=velocity)
        t0 = time.perf_counter()
        action = self.teacher.act(gt)
        if self.cmd_answer is not None:
            self.cmd_answer.publish(ns, codecs.encode_twist(action))
        self.teacher_answer.publish(ns, codecs.encode_twist_stamped(action, ns,
                                                                    frame_id=self.base_frame))
        self.report(ns, 1e3 * (time.perf_counter() - t0))

    def step_period(self, ns: int, path: Any) -> int:
        """The sim's step period (ns): the reference path's first pose is stamped one step
        after the path; the teacher scene's ``dt`` when the path says nothing usable. A
        period unequal to that ``dt`` is warned about (throttled)."""
        period = int(path.stamps_ns[0]) - ns if len(path.stamps_ns) else 0
        if period <= 0:
            return self.step_ns
        if period != self.step_ns:
            self.get_logger().warn(
                f"the sim steps every {codecs.ns_to_sec(period):g} s, the teacher's scene every "
                f"{codecs.ns_to_sec(self.step_ns):g} s: is the teacher's scene the sim's?",
                throttle_duration_sec=WARN_THROTTLE_S)
        return period

    def missing_obstacles(self, ns: int, first: int, info: dict[str, Any]) -> None:
        """A complete step has no obstacles of its episode: warn (throttled) once it has
        waited ``OBSTACLE_WAIT_S`` for them."""
        now = time.perf_counter()
        if self.no_obstacles_since is None:
            self.no_obstacles_since = now
        elif now - self.no_obstacles_since > OBSTACLE_WAIT_S:
            known = [codecs.ns_to_sec(k) for k in self.spheres]
            self.get_logger().warn(
                f"step {info['step']} of episode {info['episode']} (stamp "
                f"{codecs.ns_to_sec(ns):.3f} s) has waited {now - self.no_obstacles_since:.1f} s "
                f"for the obstacles of its episode, stamped {codecs.ns_to_sec(first):.3f} s; "
                f"obstacles known at {known} s", throttle_duration_sec=WARN_THROTTLE_S)

    def report(self, ns: int, node_ms: float) -> None:
        """Per-step stats message and a periodic log line."""
        result = self.teacher.last
        self.fallbacks += int(bool(result.fallback))
        self.solve_ms.append(result.solve_ms)
        self.since_log += 1
        stats = self.teacher.mpc.stats
        self.stats_pub.publish(stats_message("orbit/teacher", ns, {
            "solve_ms": result.solve_ms, "node_ms": node_ms, "success": result.success,
            "fallback": result.fallback or "none", **stats, "bad_msgs": self.bad_msgs}))
        if self.log_every > 0 and self.since_log >= self.log_every:
            ms = np.array(self.solve_ms)
            self.get_logger().info(
                f"{stats['solves']} solves: last {ms.size} median {np.median(ms):.2f} ms, "
                f"max {ms.max():.2f} ms, {self.fallbacks} fallbacks; {self.bad_msgs} bad msgs")
            self.solve_ms.clear()
            self.since_log = self.fallbacks = 0

    def on_shutdown(self) -> None:
        """A flying teacher leaves a zero command behind."""
        if self.cmd_answer is not None:
            self.cmd_answer.final_zero()


def main(args: list[str] | None = None) -> int:
    """Console script ``orbit-teacher``."""
    return run(TeacherNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

"""OrbitEnv: the Gymnasium environment of the Orbit shot.

Step k -> k+1, with T = scene.dt:
1. the action a_k (velocity in base_link at heading yaw_k, m/s) is sanitised and rotated into
   the odom frame;
2. the UAV moves by eq. 3, stopped at first contact by the swept-sphere collision test;
3. the gimbal heading turns by the image tracker's correction computed on o_k (with
   ``camera_yaw="command"``: at the yaw rate last given to :meth:`OrbitEnv.command_yaw_rate`,
   :mod:`orbit_sim.camera_yaw`);
4. o_{k+1}, its segmentation and the LiDAR scan are taken at (q_{k+1}, yaw_{k+1}), and the
   reward terms of eqs. 8-14 are evaluated there.

Terminated (collision, leaving the arena) is kept apart from truncated (scene.max_steps).
The observation is a dict of every onboard key (:data:`orbit_policy.observation.OBSERVATION`:
the image, the commanded shot and its type (over the env's ``declared_shots``), the shot-lag
estimate of :class:`orbit_policy.shot.ShotProgress` and the UAV's own odometry); a policy reads
the keys it declares. ``info["ground_truth"]`` is the full state s_t the teacher uses
(:class:`orbit_sim.ground_truth.GroundTruth`), never part of the observation.
``info["action"]`` (after a step) is the base_link command executed, as :meth:`sanitize`
clamped it.

The subject moves along the scene's ``[subject.path]`` (if any) every step, after the UAV
(:mod:`orbit_sim.subject`). The shot, of any registered type (:mod:`orbit_sim.shots`: its
reference, relative to the subject, and its tracking term), is the scene's ``[orbit]`` table,
or ``reset(options={"shot": ShotCommand})``; a
``scene_sampler`` draws it with the scene. :meth:`set_shot` starts a new shot mid-episode from
where the UAV is: the reference restarts at its bearing, the shot clock and the shot lag reset.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from orbit_mpc.frames import base_to_world
from orbit_policy.observation import OBSERVATION, odometry_keys, spec_shape
from orbit_policy.shot import (
    ShotCommand,
    ShotDeclaration,
    ShotProgress,
    declared_problem,
    shot_declaration,
    shot_type_size,
    shot_type_vector,
)
from orbit_sim.calibrate import calibrated
from orbit_sim.camera_yaw import CommandedYaw, make_camera_yaw
from orbit_sim.ground_truth import GroundTruth
from orbit_sim.kinematics import Obstacles, integrate, swept_collision
from orbit_sim.rewards import reward_terms
from orbit_sim.scene import SceneConfig, SceneError, load_scene, with_box_offsets
from orbit_sim.shots import Shot, ShotReference, get_shot
from orbit_sim.shots.base import registered_shots
from orbit_sim.shots.orbit import OrbitReference
from orbit_sim.subject import SubjectMotion, SubjectState
from orbit_sim.world import World

log = logging.getLogger(__name__)

JITTER_TRIES = 20
"""Draws of a reset's box jitter before the file's placement is kept (a moving subject's
path must clear the moved boxes)."""
REFERENCE_HORIZON = 10
"""Steps of q_d handed to the teacher in ``info["ground_truth"].q_ref`` (the MPC horizon)."""


def observation_space(image_size: int, shots: ShotDeclaration) -> gym.spaces.Dict:
    """The Dict space of every onboard key, from the specs of :mod:`orbit_policy.observation`
    (``shot_type`` over the types ``shots`` declares)."""
    spaces = {}
    for name, spec in OBSERVATION.items():
        dtype = np.dtype(spec.dtype)
        low, high = (0, 255) if name == "image" else (-np.inf, np.inf)
        shape = spec_shape(name, image_size, shot_type_size(shots))
        spaces[name] = gym.spaces.Box(low, high, shape, dtype)
    return gym.spaces.Dict(spaces)


def shot_of(scene: SceneConfig) -> ShotCommand:
    """The shot a scene's ``[orbit]`` table commands."""
    o = scene.orbit
    return ShotCommand(float(o.radius), float(o.altitude), float(o.speed), o.shot, o.params)


class OrbitEnv(gym.Env):
    """Fly a shot (the Orbit by default) around the subject from 84x84 RGB images."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 2.5}

    def __init__(self, scene: SceneConfig | str = "paper", render_mode: str | None = None,
                 random_start: bool = True,
                 scene_sampler: Callable[[np.random.Generator], SceneConfig] | None = None,
                 shots: ShotDeclaration | None = None, camera_yaw: str = "tracker") -> None:
        """``scene_sampler``, when given, draws a new scene from the env's seeded generator on
        every reset (randomised training); ``scene`` is then only the first one, and the
        start is one of the drawn scene's ``starts``, unless the sampler says it keeps the
        geometry (``draws_starts = False``: the start is then drawn as without one). Every drawn
        scene must keep the camera size and the velocity limits (the spaces). ``shots``: the
        types ``obs["shot_type"]`` tells apart (``PolicyConfig.shots``; None: every
        registered type, what ``orbit train`` declares by default); a shot of another type
        is refused (SceneError). ``camera_yaw`` (:data:`orbit_sim.camera_yaw.CAMERA_YAWS`):
        ``tracker`` turns the camera with the scene's image tracker, ``command`` at the yaw
        rate of :meth:`command_yaw_rate`."""
        self.scene = calibrated(load_scene(scene) if isinstance(scene, str) else scene)
        self.base_scene = self.scene
        """The scene as loaded or drawn, with its own shot (``scene`` flies the commanded one)."""
        self.render_mode = render_mode
        self.random_start = random_start
        self.scene_sampler = scene_sampler
        n = self.scene.camera.size
        self.declared_shots = registered_shots() if shots is None else shot_declaration(shots)
        """The shot types of ``obs["shot_type"]``."""
        self.observation_space = observation_space(n, self.declared_shots)
        high = np.array(self.scene.velocity_limit, np.float32)
        self.action_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.camera_yaw = camera_yaw
        self.tracker = make_camera_yaw(self.scene, camera_yaw)
        self.world = World(self.scene)
        self._use_scene(self.scene)
        self.reference: ShotReference | None = None
        self.shot_type: Shot | None = None
        """The module of the shot being flown (:mod:`orbit_sim.shots`)."""
        self.progress: ShotProgress | None = None
        """The onboard shot-lag estimate of the current shot."""
        self.q = np.zeros(3)
        self.yaw = 0.0
        self.a_prev = np.zeros(3)
        self.steps = 0
        self.shot_step = 0
        """The step the current shot started at (the shot clock counts from it)."""
        self.shots = 0
        """Shots started in this episode (1 at reset, + 1 per :meth:`set_shot`)."""
        self.clamped_steps = 0
        self._distance = math.inf
        self._obs = np.zeros((n, n, 3), np.uint8)

    def _use_scene(self, scene: SceneConfig) -> None:
        """Make ``scene`` the current one; the pybullet world is rebuilt if it is new."""
        if scene is not self.base_scene:
            if (scene.camera.size != self.scene.camera.size
                    or scene.velocity_limit != self.scene.velocity_limit):
                raise SceneError(f"scene {scene.name!r}: camera.size and velocity_limit must "
                                 f"match the env's spaces ({self.scene.camera.size}, "
                                 f"{self.scene.velocity_limit})")
            self.world.close()
            self.base_scene = calibrated(scene)
            self.world = World(self.base_scene)
            self.tracker = make_camera_yaw(self.base_scene, self.camera_yaw)
        self.scene = self.base_scene
        self._offsets = np.zeros((len(self.scene.boxes), 2))
        self.obstacles = Obstacles.from_scene(self.scene)
        self._spheres = self.scene.spheres()
        self._target = self.scene.target.center3
        self.subject = SubjectMotion(self.scene)
        """The subject's motion (still unless the scene gives it a ``[subject.path]``)."""

    @property
    def t(self) -> float:
        """Sim time of the current step (s)."""
        return self.steps * self.scene.dt

    @property
    def shot_t(self) -> float:
        """Time into the current shot (s)."""
        return (self.steps - self.shot_step) * self.scene.dt

    @property
    def shot(self) -> ShotCommand:
        """The commanded shot."""
        return shot_of(self.scene)

    def _start_shot(self, shot: ShotCommand | None) -> None:
        """Fly ``shot`` (None: the scene's) from the UAV's position: validated against the scene
        (:meth:`SceneConfig.with_shot`, SceneError naming the field), the reference restarted at
        the UAV's bearing, the shot clock and the shot lag reset."""
        problem = declared_problem(shot or self.shot, self.declared_shots)
        if problem is not None:
            raise SceneError(f"the env's shot_type input cannot say it: {problem}")
        if shot is not None:
            self.scene = self.scene.with_shot(shot.radius, shot.altitude, shot.speed,
                                              shot=shot.shot, params=shot.params)
        cmd = self.shot
        self.shot_type = get_shot(cmd.shot)
        self.reference = self.shot_type.reference(cmd, self.scene, self.q, self.subject.state)
        omega = self.reference.omega if isinstance(self.reference, OrbitReference) else 0.0
        self.progress = ShotProgress(omega)
        self.progress.reset(self.yaw)
        self.shot_step = self.steps
        self.shots += 1

    def set_shot(self, shot: ShotCommand) -> None:
        """Start a new shot now, from where the UAV is (SceneError if the scene cannot fly it;
        nothing changes then)."""
        if self.reference is None:
            raise RuntimeError("call reset() before set_shot()")
        self._start_shot(shot)
        log.info("new shot at step %d: %s", self.steps, shot)

    def command_yaw_rate(self, rate: float) -> None:
        """Turn the camera at ``rate`` (rad/s, within the camera's ``yaw_rate_max``) from the
        next step on (``camera_yaw="command"`` only; a reset stops the turn)."""
        if not isinstance(self.tracker, CommandedYaw):
            raise RuntimeError("command_yaw_rate needs camera_yaw='command'")
        self.tracker.command(rate)

    def _start_position(self, options: dict[str, Any]) -> np.ndarray:
        s = self.scene
        if "start" in options:
            xy = np.asarray(options["start"], float)
        elif "start_index" in options:
            xy = np.asarray(s.starts[int(options["start_index"])], float)
        elif not self.random_start:
            xy = np.asarray(s.starts[0], float)
        else:
            for _ in range(100):
                ang = self.np_random.uniform(-math.pi, math.pi)
                xy = s.orbit_center + s.start_radius * np.array([math.cos(ang), math.sin(ang)])
                q = np.array([*xy, s.start_altitude])
                x0, x1, y0, y1, _ = s.arena
                inside = x0 < xy[0] < x1 and y0 < xy[1] < y1
                if inside and self.obstacles.distance(q[None])[0] > 3 * s.uav_radius:
                    break
        return np.array([*xy, s.start_altitude])

    def _jitter_offsets(self, s: SceneConfig) -> np.ndarray:
        """Per-box x, y offsets of a training reset, uniform in +-jitter, redrawn (at most
        JITTER_TRIES times) while the moving subject's path would pass a moved box closer than
        its margin; none (the file's boxes, which the scene check cleared) if no draw does."""
        for _ in range(JITTER_TRIES):
            offsets = self.np_random.uniform(-s.jitter, s.jitter, self._offsets.shape)
            if self.subject.clears(with_box_offsets(s, offsets)):
                return offsets
        return np.zeros_like(self._offsets)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None,
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode: ``options`` may name ``start`` (x, y) or ``start_index`` and
        ``shot`` (a :class:`ShotCommand`, else the scene's); with a ``scene_sampler`` a new
        scene (and its shot) is drawn first and the start is one of its ``starts`` (unless the
        sampler keeps the geometry, ``draws_starts = False``)."""
        super().reset(seed=seed)
        options = options or {}
        self.scene = self.base_scene
        if self.scene_sampler is not None:
            self._use_scene(self.scene_sampler(self.np_random))
            if "start" not in options and getattr(self.scene_sampler, "draws_starts", True):
                options = {"start_index": int(self.np_random.integers(len(self.scene.starts))),
                           **options}
        s = self.scene
        if s.jitter > 0:
            self._offsets = self._jitter_offsets(s)
            self.subject.place(with_box_offsets(s, self._offsets))
            self.world.move_boxes(self._offsets)
            self.obstacles = Obstacles.from_scene(s, self._offsets)
            self._spheres = s.spheres()
            self._spheres[: len(s.boxes), :2] += self._offsets
        if self.subject.moving:
            self._move_subject(self.subject.reset())
        self.q = self._start_position(options)
        self._distance = float(self.obstacles.distance(self.q[None])[0])
        if self._distance <= s.uav_radius:
            raise SceneError(f"start {self.q[:2].tolist()} is inside an obstacle")
        # The operator frames the subject before the shot starts: heading towards the target.
        tgt = s.target.position
        self.yaw = math.atan2(tgt[1] - self.q[1], tgt[0] - self.q[0])
        self.a_prev = np.zeros(3)
        self.steps = self.shots = 0
        self._start_shot(options.get("shot"))
        self.clamped_steps = 0
        self.tracker.reset()
        if self.tracker.wants_operator_box:
            self.tracker.start(*self.world.operator_view(self.q, self.yaw))
        obs, info = self._observe(np.zeros(3), np.zeros(3), clamped=False)
        return obs, info

    def sanitize(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """Replace NaN/inf by 0 and clamp to the velocity limits, warning when it had to."""
        a = np.asarray(action, dtype=float).reshape(3)
        bad = ~np.isfinite(a)
        high = self.action_space.high.astype(float)
        clamped = bool(bad.any() or (np.abs(a[~bad]) > high[~bad] + 1e-6).any())
        if clamped:
            self.clamped_steps += 1
            level = logging.WARNING if self.clamped_steps == 1 else logging.DEBUG
            log.log(level, "action %s is not finite or beyond the limits %s: clamped (%d "
                    "steps this episode; further ones are logged at debug level)", a, high,
                    self.clamped_steps)
            a = np.clip(np.where(bad, 0.0, a), -high, high)
        return a, clamped

    def step(self, action: np.ndarray,
             ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply a base_link velocity for one control period."""
        if self.reference is None:
            raise RuntimeError("call reset() before step()")
        s = self.scene
        a_base, clamped = self.sanitize(action)
        a_world = base_to_world(a_base, self.yaw)
        collided, q_new, self._distance = swept_collision(
            self.q, integrate(self.q, a_world, s.dt), self.obstacles, s.uav_radius)
        self.yaw, _ = self.tracker.update(self.yaw, self._obs)
        self.progress.update(self.yaw)
        self.q = q_new
        if self.subject.moving:  # a subject walking into the UAV is a collision too
            self._move_subject(self.subject.advance(s.dt))
            self._distance = float(self.obstacles.distance(self.q[None])[0])
            collided = collided or self._distance <= s.uav_radius
        self.steps += 1
        a_prev, self.a_prev = self.a_prev, a_world
        obs, info = self._observe(a_prev, a_world, clamped)
        x0, x1, y0, y1, z1 = s.arena
        out = not (x0 <= q_new[0] <= x1 and y0 <= q_new[1] <= y1 and q_new[2] <= z1)
        terminated = collided or out
        reward = info["reward_total"]
        if terminated:
            reward -= s.reward.collision_penalty
        info.update(collision=collided, out_of_arena=out, action=a_base)
        truncated = not terminated and self.steps >= s.max_steps
        return obs, float(reward), terminated, truncated, info

    def _move_subject(self, state: SubjectState) -> None:
        """Put the subject (body, collision cylinder, teacher's sphere) at ``state``."""
        xy = state.position
        self._target = np.array([*xy, self.scene.target.height / 2])
        self._spheres[-1, :2] = xy
        self.obstacles = dataclasses.replace(self.obstacles, target_xy=np.array(xy, float))
        self.world.move_target(xy)

    def _observe(self, a_prev: np.ndarray, a: np.ndarray, clamped: bool,
                 ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        s = self.scene
        rgb, seg = self.world.render(self.q, self.yaw)
        scan = self.world.lidar(self.q, self.yaw)
        self._obs = rgb
        d_target = math.dist(self.q, self._target)
        s_measured = self.world.target_area(seg)
        s_actual = s.calibration.area(d_target)
        subject = self.subject.state
        q_ref = self.reference.samples(self.shot_t, subject, s.dt, REFERENCE_HORIZON + 1)
        q_d = q_ref[0]
        terms = reward_terms(s.reward, self.q, q_d, float(scan.min()), s.lidar.range_max,
                             s_actual, s_measured, a_prev, a, self.shot_type.tracking_reward)
        lag = self.progress.lag(self.shot_t)
        obs = {"image": rgb, "shot": np.array(self.shot.vector(), np.float32),
               "shot_type": np.array(shot_type_vector(self.shot, self.declared_shots), np.float32),
               "shot_lag": np.array([lag], np.float32),
               **odometry_keys(self.q[2], a, self.yaw)}
        info = {
            "ground_truth": GroundTruth(
                q=self.q.copy(), yaw=self.yaw, a_prev=a.copy(), spheres=self._spheres.copy(),
                q_ref=q_ref[1:], t=self.shot_t, step=self.steps, target=self._target.copy(),
                q_d=q_d, target_velocity=np.array([*subject.velocity, 0.0]),
                sphere_velocity=self._sphere_velocity(subject)),
            "terms": terms.as_dict(),
            "reward_total": terms.total(s.reward),
            "reward_no_smooth": terms.total(s.reward, with_smoothness=False),
            "s_measured": s_measured,
            "s_actual": s_actual,
            "visible": s_measured >= 0.9 * s_actual,
            "clearance": self._distance - s.uav_radius,
            "radial_error": self.reference.distance_error(self.q, self.shot_t, subject),
            "altitude_error": float(self.q[2] - q_d[2]),
            "tracking_error": float(np.linalg.norm(self.q - q_d)),
            "shot_lag": lag,
            "shot_count": self.shots,
            "scan": scan,
            "action_clamped": clamped,
            "collision": False,
            "out_of_arena": False,
        }
        return obs, info

    def _sphere_velocity(self, subject: SubjectState) -> np.ndarray:
        """Velocity of each teacher sphere (N, 3): the subject's last, the boxes still."""
        v = np.zeros((len(self._spheres), 3))
        v[-1, :2] = subject.velocity
        return v

    def render(self) -> np.ndarray | None:
        """The current camera image (render_mode ``rgb_array``)."""
        return self._obs.copy() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        """Release the pybullet client."""
        self.world.close()

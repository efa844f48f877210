"""The sim node's episode and lockstep state machine, without ROS.

:class:`EpisodeRunner` owns an :class:`~orbit_sim.env.OrbitEnv` and decides what the sim
publishes; :class:`orbit_sim.node.SimNode` only turns what it returns into messages.
:meth:`~EpisodeRunner.start` resets the first episode (seeded); :meth:`~EpisodeRunner.advance`
steps the env with an action or, after a terminal (terminated or truncated) step or a
:meth:`~EpisodeRunner.request_reset`, starts the next episode instead. Each returns an
:class:`Advance`: the :class:`SimStep` to publish (plain data: stamp, image, ground truth,
scan, reward terms, step info, and the obstacles at step 0) and the record of an episode that
ended with the call.

Stamps: step k of an episode is stamped ``offset + k * step_ns``, ``step_ns`` the scene's
``dt``; the first episode starts at 0 and every later one one step after the last stamp
produced, so stamps never repeat within a run.

Lockstep (:attr:`EpisodeConfig.lockstep`): once a step is out the runner awaits its action.
:meth:`~EpisodeRunner.command` takes the first one and advances; a command while no step
awaits one is refused (None). :meth:`~EpisodeRunner.resend` hands the awaited step back once
it has been unanswered longer than the resend period, so it goes out again. The runner is
:attr:`~EpisodeRunner.done` after ``max_steps`` env steps or ``episodes`` episodes.

Late duplicates: a step published n times may get up to n answers (a first answer that was
late, not lost, and the responder's re-sent copy), and ``/cmd_vel`` carries no stamp. So
after a step that went out n > 1 times was answered with command c, up to n - 1 commands
equal to c (bit for bit) are not taken for the next step: each is held
(:attr:`~EpisodeRunner.held`, counted in :attr:`~EpisodeRunner.duplicates`) and dropped
when a different command arrives. One that stays alone was the next step's real answer (a
repeated hover or saturated command): once the step has waited the resend period,
:meth:`~EpisodeRunner.release_held` takes it, instead of re-publishing the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from orbit_msgs_py.names import STEP_INFO_ACTION, STEP_INFO_SHOT, sec_to_ns, step_stamp_ns
from orbit_policy.shot import ShotCommand
from orbit_sim.env import OrbitEnv
from orbit_sim.ground_truth import GroundTruth
from orbit_sim.metrics import EpisodeMetrics


@dataclass(frozen=True)
class EpisodeConfig:
    """What the sim's episodes are: seed, start, shot, limits, and whether it is lockstep."""

    seed: int = 0
    """Seed of the first reset; later episodes continue the env's random stream."""
    start: tuple[float, float] | None = None
    """Start (x, y) of every episode in metres; None: random on the start circle."""
    shot: ShotCommand | None = None
    """The initial shot; None: the scene's ``[orbit]`` table."""
    max_steps: int = 0
    """Done after this many env steps (0: never)."""
    episodes: int = 0
    """Done after this many episodes (0: never)."""
    lockstep: bool = False
    """Await the action of every step (:meth:`EpisodeRunner.command`)."""


@dataclass(frozen=True, eq=False)
class SimStep:
    """One step as the sim publishes it, as plain data (the node encodes the messages)."""

    ns: int
    """The stamp of every message of the step (integer ns)."""
    image: np.ndarray
    """The camera image (H, W, 3) uint8."""
    ground_truth: GroundTruth
    """Pose, reference and obstacle spheres of the step."""
    heading: float
    """Yaw from the reference position towards the target (rad): ``orbit/reference``."""
    scan: np.ndarray
    """The LiDAR ranges (m)."""
    step_info: dict[str, Any]
    """``orbit/step_info``: flags, errors, the shot flown and, after step 0, the action."""
    reward_terms: dict[str, float] | None
    """``orbit/reward``: the total and every term; None at step 0 (no transition yet)."""
    obstacles: tuple[np.ndarray, np.ndarray] | None
    """Boxes (N, 7: centre, half extents, yaw 0) and spheres (M, 4) at step 0, else None."""


@dataclass(frozen=True)
class Advance:
    """What a call of the runner produced."""

    step: SimStep
    """The step to publish."""
    ended: dict[str, Any] | None = None
    """The record of the episode that ended with this call (see
    :attr:`EpisodeRunner.episodes`), or None."""


def episode_line(record: dict[str, Any]) -> str:
    """One log line for an ended episode's record."""
    end = ("terminated" if record["terminated"] else "truncated" if record["truncated"]
           else "was cut short")
    return (f"episode {record['episode']} {end} after {record['steps']} steps: mean reward "
            f"{record['mean_reward']:+.3f}, visible {record['visible_share']:.2f}, collisions "
            f"{record['collisions']}")


class EpisodeRunner:
    """The episodes of one sim run on ``env`` (see the module docstring)."""

    def __init__(self, env: OrbitEnv, config: EpisodeConfig) -> None:
        """SceneError when the scene cannot fly ``config.shot``."""
        if config.shot is not None:
            env.base_scene.with_shot(config.shot.radius, config.shot.altitude,
                                     config.shot.speed, shot=config.shot.shot,
                                     params=config.shot.params)
        self.env = env
        self.config = config
        self.step_ns = sec_to_ns(env.scene.dt)
        """The step period: the scene's ``dt`` in integer ns."""
        self.shot = config.shot
        """The commanded shot (None: the scene's); every new episode starts with it."""
        self.episode = -1
        """Index of the current episode (-1 before :meth:`start`)."""
        self.offset_ns = 0
        self.last_ns = -1
        """Stamp of the last step produced (-1 before :meth:`start`)."""
        self.last_step: SimStep | None = None
        self.total_steps = 0
        """Env steps over the whole run."""
        self.episodes: list[dict[str, Any]] = []
        """The record of every ended episode: index, start, how it ended, first stamp, the
        EpisodeMetrics summary and the positions flown."""
        self.episode_over = False
        self.reset_requested = False
        self.waiting = False
        """Lockstep: the last step awaits its action."""
        self.publications = 0
        """Lockstep: how often the awaited step went out (1 + its re-publications)."""
        self.held: np.ndarray | None = None
        """Lockstep: a command equal to the last step's answer, held as its late duplicate."""
        self.duplicates = 0
        """Commands held (and so far not released) as late duplicates of the previous step's
        answer."""
        self._answered: np.ndarray | None = None
        self._expected_duplicates = 0
        self.done = False
        """``max_steps`` env steps or ``episodes`` episodes are reached."""
        self.metrics: EpisodeMetrics | None = None
        self.episode_start: list[float] = []

    @property
    def started(self) -> bool:
        """Whether step 0 of the first episode is out."""
        return self.last_ns >= 0

    def start(self) -> Advance:
        """The first episode's step 0 (lockstep: it then awaits its action)."""
        advance = Advance(self._new_episode())
        self.waiting = self.config.lockstep
        self.publications = 1
        return advance

    def request_reset(self) -> None:
        """Start a new episode at the next :meth:`advance` instead of stepping."""
        self.reset_requested = True

    def command(self, action: np.ndarray) -> Advance | None:
        """Lockstep: the action of the awaited step, which advances; None when no step
        awaits one (the command is dropped) or when the command is held as a late duplicate
        of the previous step's answer (see the module docstring)."""
        if not self.waiting:
            return None
        if self._expected_duplicates > 0 and np.array_equal(action, self._answered):
            self._expected_duplicates -= 1
            self.held = action
            self.duplicates += 1
            return None
        self.held = None
        self.waiting = False
        try:
            advance = self.advance(action)
        finally:
            self.waiting = not self.done
        self._answered = np.array(action, dtype=float)
        self._expected_duplicates, self.publications = self.publications - 1, 1
        return advance

    def resend(self, waited_s: float, resend_s: float) -> SimStep | None:
        """The awaited step when it has gone unanswered for ``waited_s`` > ``resend_s`` > 0
        seconds (publish it again), else None; None too while a command is held (see
        :meth:`release_held`)."""
        if self.waiting and self.held is None and resend_s > 0 and waited_s > resend_s:
            self.publications += 1
            return self.last_step
        return None

    def release_held(self, waited_s: float, resend_s: float) -> Advance | None:
        """Take the held command as the awaited step's action once the step has waited
        ``waited_s`` > ``resend_s`` seconds with no other command: it was the real answer,
        equal to the previous one. None while there is none or the wait is shorter."""
        if self.held is None or not self.waiting or waited_s <= resend_s:
            return None
        action, self.held, self._expected_duplicates = self.held, None, 0
        self.duplicates -= 1
        return self.command(action)

    def advance(self, action: np.ndarray) -> Advance:
        """One env step with ``action`` (base_link m/s), or the next episode's step 0 after a
        terminal step or a reset request (a reset cuts the running episode short)."""
        if self.episode_over or self.reset_requested:
            ended = None if self.episode_over else self._finish(complete=False)
            return Advance(self._new_episode(), ended)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.metrics.add(info)
        self.total_steps += 1
        step = self._step(obs, info, reward, terminated, truncated, info["action"])
        ended = None
        if terminated or truncated:
            self.episode_over = True
            ended = self._finish(complete=True, terminated=terminated, truncated=truncated)
        limits = self.config.max_steps, self.config.episodes
        self.done = ((limits[0] > 0 and self.total_steps >= limits[0])
                     or (limits[1] > 0 and len(self.episodes) >= limits[1]))
        return Advance(step, ended)

    def set_shot(self, cmd: ShotCommand) -> bool:
        """Command a shot: a changed one starts a new shot now from where the UAV is (between
        episodes, at the next one) and holds for later episodes; False when it is the shot
        already flown. SceneError, and nothing changes, when the scene cannot fly it."""
        if cmd == (self.shot or self.env.shot):
            return False
        if self.env.reference is not None and not self.episode_over:
            self.env.set_shot(cmd)
        else:
            self.env.base_scene.with_shot(cmd.radius, cmd.altitude, cmd.speed, shot=cmd.shot,
                                          params=cmd.params)
        self.shot = cmd
        return True

    def cut_short(self) -> dict[str, Any] | None:
        """End the running episode as cut short (at shutdown) if it has steps: its record,
        else None."""
        if self.metrics is None or self.episode_over or not self.metrics.rewards:
            return None
        return self._finish(complete=False)

    def _new_episode(self) -> SimStep:
        cfg = self.config
        options = {**({"start": cfg.start} if cfg.start else {}),
                   **({"shot": self.shot} if self.shot else {})}
        obs, info = self.env.reset(seed=cfg.seed if self.episode < 0 else None, options=options)
        self.episode += 1
        self.offset_ns = 0 if self.last_ns < 0 else self.last_ns + self.step_ns
        self.metrics = EpisodeMetrics(self.env.scene)
        self.metrics.add(info)
        self.episode_start = info["ground_truth"].q[:2].tolist()
        self.episode_over = self.reset_requested = False
        return self._step(obs, info, None, False, False)

    def _finish(self, complete: bool, terminated: bool = False, truncated: bool = False,
                ) -> dict[str, Any]:
        summary = self.metrics.summary()
        record = {
            "episode": self.episode, "start": self.episode_start, "complete": complete,
            "terminated": terminated, "truncated": truncated, "first_stamp_ns": self.offset_ns,
            **summary, "positions": np.array(self.metrics.positions).tolist(),
        }
        self.episodes.append(record)
        return record

    def _step(self, obs: dict[str, np.ndarray], info: dict[str, Any], reward: float | None,
              terminated: bool, truncated: bool, action: np.ndarray | None = None) -> SimStep:
        """The step to publish; ``action`` is the command executed to reach it, as clamped
        by the env (None at step 0)."""
        gt = info["ground_truth"]
        step_info = {
            "step": gt.step, "episode": self.episode, "terminated": terminated,
            "truncated": truncated, "collision": info["collision"],
            "out_of_arena": info["out_of_arena"], "visible": info["visible"],
            "action_clamped": info["action_clamped"], "clearance": info["clearance"],
            "radial_error": info["radial_error"], "s_measured": info["s_measured"],
            "s_actual": info["s_actual"], "t": gt.t, "shot_lag": info["shot_lag"],
            **dict(zip(STEP_INFO_SHOT, self.env.shot.vector(), strict=True)),
            "shot_count": info["shot_count"]}
        if action is not None:
            step_info.update(zip(STEP_INFO_ACTION, map(float, action), strict=True))
        obstacles = None
        if gt.step == 0:
            lo, hi = self.env.obstacles.lo, self.env.obstacles.hi
            obstacles = (np.hstack([(lo + hi) / 2, (hi - lo) / 2, np.zeros((len(lo), 1))]),
                         gt.spheres)
        terms = None if reward is None else {
            "total": reward, **info["terms"], "total_no_smooth": info["reward_no_smooth"]}
        step = SimStep(
            ns=step_stamp_ns(gt.step, self.offset_ns, self.step_ns), image=obs["image"],
            ground_truth=gt, heading=math.atan2(gt.target[1] - gt.q_d[1],
                                                gt.target[0] - gt.q_d[0]),
            scan=info["scan"], step_info=step_info, reward_terms=terms, obstacles=obstacles)
        self.last_ns = step.ns
        self.last_step = step
        return step

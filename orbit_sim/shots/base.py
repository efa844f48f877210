"""The shot interface: what one shot module provides, and the registry of shot types.

A shot type is one module with a :class:`Shot`: the meaning of the command's numbers and its
further parameters (with defaults), their validation against a scene, the time-parameterised
reference it starts from where the UAV is, relative to the subject, and its tracking reward
term. The sim, the MPC (which tracks the reference samples over its horizon), the nodes and
the trainer only go through this interface, so a new shot is one new module calling
:func:`register`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np

from orbit_policy.shot import ShotCommand, ShotDeclaration, register_shot_type, shot_declaration
from orbit_sim.rewards import orbit_reward
from orbit_sim.scene import RewardConfig, SceneConfig
from orbit_sim.subject import SubjectState, episode_states

LOG = logging.getLogger(__name__)


class ShotReference:
    """A shot's reference q_d(t) as a function of time into the shot and the subject's state
    at that time; subclasses give :meth:`position`."""

    def position(self, t: float, subject: SubjectState) -> np.ndarray:
        """q_d(t) (3,), m, with the subject in state ``subject`` at time ``t``."""
        raise NotImplementedError

    def samples(self, t: float, subject: SubjectState, dt: float, n: int) -> np.ndarray:
        """q_d at t, t + dt, ..., t + (n - 1) dt with the subject predicted from ``subject``
        (its state at ``t``) by :meth:`SubjectState.predict`, (n, 3): q_d(t) and the MPC's
        horizon."""
        return np.array([self.position(t + k * dt, subject.predict(k * dt)) for k in range(n)])

    def yaw(self, t: float, subject: SubjectState) -> float:
        """The reference heading at ``t``: from q_d(t) toward the subject (rad)."""
        q_d = self.position(t, subject)
        return math.atan2(subject.position[1] - q_d[1], subject.position[0] - q_d[0])

    def distance_error(self, q: np.ndarray, t: float, subject: SubjectState) -> float:
        """Horizontal distance from the subject minus q_d(t)'s (m, > 0 too far)."""
        p = subject.position
        q_d = self.position(t, subject)
        return float(math.hypot(q[0] - p[0], q[1] - p[1]) - math.hypot(q_d[0] - p[0],
                                                                       q_d[1] - p[1]))


class Shot(Protocol):
    """One shot type (a module's singleton, given to :func:`register`). It may also give
    ``draw(rng, scene) -> ShotCommand``, a random command across its parameters' useful
    ranges, which the generated distribution flies (:func:`draw_command`; without it, the
    example)."""

    name: ClassVar[str]
    """The type's name in commands, scenes and the CLI (``--shot``)."""
    params: ClassVar[dict[str, float]]
    """Its parameters beyond the command's radius, altitude and speed, with defaults."""

    def problem(self, cmd: ShotCommand, scene: SceneConfig) -> str | None:
        """Why ``scene`` cannot fly ``cmd`` (a message naming the field), None when it can."""
        ...

    def reference(self, cmd: ShotCommand, scene: SceneConfig, start: np.ndarray,
                  subject: SubjectState) -> ShotReference:
        """The reference of ``cmd`` for a shot that starts with the UAV at ``start`` (3,) and
        the subject in state ``subject``."""
        ...

    def tracking_reward(self, q: np.ndarray, q_d: np.ndarray, cfg: RewardConfig) -> float:
        """The reward's tracking term r_d (the shared terms are the reward's own)."""
        ...

    def example(self, scene: SceneConfig) -> ShotCommand:
        """A command of this type that ``scene`` can fly (what the shot mix draws)."""
        ...


def draw_command(shot: Shot, rng: np.random.Generator, scene: SceneConfig) -> ShotCommand:
    """A command of type ``shot`` for ``scene`` drawn from ``rng``: by the type's optional
    ``draw(rng, scene)`` (its parameters across their useful ranges), else its example."""
    draw = getattr(shot, "draw", None)
    return shot.example(scene) if draw is None else draw(rng, scene)


def stays_inside(cmd: ShotCommand, scene: SceneConfig, margin: float) -> bool:
    """Whether the reference of ``cmd`` keeps ``margin`` (m) from the arena's walls through a
    whole episode from every start of ``scene``, the subject moving as it does there."""
    shot = get_shot(cmd.shot)
    states = episode_states(scene)
    x0, x1, y0, y1, _ = scene.arena
    for start in scene.starts:
        ref = shot.reference(cmd, scene, np.array([*start, scene.start_altitude]), states[0])
        q = np.array([ref.position(k * scene.dt, st) for k, st in enumerate(states)])
        if not ((q[:, 0] >= x0 + margin).all() and (q[:, 0] <= x1 - margin).all()
                and (q[:, 1] >= y0 + margin).all() and (q[:, 1] <= y1 - margin).all()):
            return False
    return True


def squared_error_reward(q: np.ndarray, q_d: np.ndarray, cfg: RewardConfig) -> float:
    """The paper's tracking term (eqs. 8-9) on any reference: what the built-in shots use."""
    return orbit_reward(q, q_d, cfg.e_th)


SHOTS: dict[str, Shot] = {}
"""Registered shot types by name."""


def register(shot: Shot) -> Shot:
    """Add a shot type (commands may then name it); returns it, to use as a decorator's."""
    SHOTS[shot.name] = shot
    register_shot_type(shot.name, shot.params)
    return shot


def registered_shots() -> ShotDeclaration:
    """Every registered type with its parameters' defaults, by name: what a shot-conditioned
    policy declares by default (``PolicyConfig.shots``) and ``OrbitEnv``'s ``shot_type``."""
    return shot_declaration({name: SHOTS[name].params for name in sorted(SHOTS)})


def get_shot(name: str) -> Shot:
    """The registered shot type ``name`` (KeyError naming the known ones)."""
    try:
        return SHOTS[name]
    except KeyError:
        raise KeyError(f"unknown shot {name!r}; known: {sorted(SHOTS)}") from None


MIX_TRIES = 20
"""Scenes a drawn shot type is tried on before :class:`ShotMix` flies the last one's own shot
(the generator's Orbit, valid by construction) instead, with a warning."""
COMMAND_TRIES = 10
"""Commands drawn per scene before the next scene is tried."""


@dataclass(frozen=True)
class ShotMix:
    """A scene sampler (``OrbitEnv(scene_sampler=...)``) flying, each episode, a registered
    shot type drawn uniformly: in ``scene`` with the type's example command (``orbit train
    --shot mix``), or, with ``sampler``, in a scene drawn from it with a command drawn for it
    (:func:`draw_command`) that the scene can fly (:meth:`Shot.problem`) and whose reference
    stays inside the arena (:func:`stays_inside`), redrawn until one does (``--shot mix
    --scenes random``)."""

    scene: SceneConfig
    """The scene every episode is flown in (without ``sampler``)."""
    sampler: Callable[[np.random.Generator], SceneConfig] | None = None
    """Draws each episode's scene (e.g. :class:`orbit_sim.generator.SceneSampler`); None:
    ``scene`` every time."""
    shots: tuple[str, ...] = ()
    """The types drawn from; empty: every registered one."""
    edge_margin: float = 0.5
    """With ``sampler``: least distance (m) of the drawn shot's reference from the walls."""

    @property
    def draws_starts(self) -> bool:
        """Whether the scenes have starts of their own (with ``sampler``, as it says); in the
        fixed ``scene`` the env draws the start as without a sampler."""
        return self.sampler is not None and getattr(self.sampler, "draws_starts", True)

    def __call__(self, rng: np.random.Generator) -> SceneConfig:
        """The scene with the drawn type's command."""
        names = self.shots or tuple(sorted(SHOTS))
        shot = SHOTS[names[int(rng.integers(len(names)))]]
        if self.sampler is None:
            return self._flying(self.scene, shot.example(self.scene))
        for _ in range(MIX_TRIES):
            scene = self.sampler(rng)
            for _ in range(COMMAND_TRIES):
                cmd = draw_command(shot, rng, scene)
                if shot.problem(cmd, scene) is None and stays_inside(cmd, scene,
                                                                     self.edge_margin):
                    return self._flying(scene, cmd)
        LOG.warning("no drawn %s command fits %d drawn scenes: flying %s's own shot",
                    shot.name, MIX_TRIES, scene.name)
        return scene

    @staticmethod
    def _flying(scene: SceneConfig, cmd: ShotCommand) -> SceneConfig:
        return scene.with_shot(cmd.radius, cmd.altitude, cmd.speed, shot=cmd.shot,
                               params=cmd.params)


def band_problem(cmd: ShotCommand, scene: SceneConfig) -> str | None:
    """The command's altitude outside the scene's reward band."""
    r = scene.reward
    if not r.z_min < cmd.altitude < r.z_max:
        return f"altitude: {cmd.altitude:g} m is outside the band ({r.z_min:g}, {r.z_max:g})"
    return None


def subject_speed(scene: SceneConfig) -> float:
    """The fastest the scene's subject moves (m/s)."""
    path = scene.subject.path
    return 0.0 if path is None else path.speed


def drawn_speed(rng: np.random.Generator, scene: SceneConfig, bounds: tuple[float, float],
                ) -> float:
    """A speed (m/s) drawn uniformly from ``bounds``, capped 0.25 m/s below what the velocity
    limit leaves beyond the subject's speed (a shot moving relative to a moving subject)."""
    high = max(min(bounds[1], min(scene.velocity_limit[:2]) - subject_speed(scene) - 0.25), 0.01)
    return round(float(rng.uniform(min(bounds[0], high), high)), 2)


def ground_speed_problem(needed: float, scene: SceneConfig, what: str) -> str | None:
    """``needed`` m/s of horizontal speed beyond the UAV's slowest horizontal axis limit."""
    v = min(scene.velocity_limit[:2])
    if needed > v + 1e-9:
        return f"{what}: needs {needed:.2f} m/s, beyond the velocity limit {v:g} m/s"
    return None


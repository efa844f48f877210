"""The shot interface: what one shot module provides, and the registry of shot types.

A shot type is one module with a :class:`Shot`: the meaning of the command's numbers and its
further parameters (with defaults), their validation against a scene, the time-parameterised
reference it starts from where the UAV is, relative to the subject, and its tracking reward
term. The sim, the MPC (which tracks the reference samples over its horizon), the nodes and
the trainer only go through this interface, so a new shot is one new module calling
:func:`register`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np

from orbit_policy.shot import ShotCommand, ShotDeclaration, register_shot_type, shot_declaration
from orbit_sim.rewards import orbit_reward
from orbit_sim.scene import RewardConfig, SceneConfig
from orbit_sim.subject import SubjectState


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
    """One shot type (a module's singleton, given to :func:`register`)."""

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


@dataclass(frozen=True)
class ShotMix:
    """A scene sampler (``OrbitEnv(scene_sampler=...)``) flying, each episode, ``scene`` with
    the example command of a registered shot type drawn uniformly: ``orbit train --shot
    mix``."""

    scene: SceneConfig
    """The scene every episode is flown in."""

    def __call__(self, rng: np.random.Generator) -> SceneConfig:
        """The scene with the drawn type's example command."""
        shot = SHOTS[sorted(SHOTS)[int(rng.integers(len(SHOTS)))]]
        cmd = shot.example(self.scene)
        return self.scene.with_shot(cmd.radius, cmd.altitude, cmd.speed, shot=cmd.shot,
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


def ground_speed_problem(needed: float, scene: SceneConfig, what: str) -> str | None:
    """``needed`` m/s of horizontal speed beyond the UAV's slowest horizontal axis limit."""
    v = min(scene.velocity_limit[:2])
    if needed > v + 1e-9:
        return f"{what}: needs {needed:.2f} m/s, beyond the velocity limit {v:g} m/s"
    return None


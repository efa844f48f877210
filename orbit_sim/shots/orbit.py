"""The Orbit (taxonomy of ref. [3], PX4 Orbit semantics): a circle around the subject.

Command: signed ``radius`` (m, > 0 clockwise seen from above), ``altitude`` (m) and tangential
``speed`` (m/s, limited so that v^2 / |r| <= accel_max). The reference q_d(t) starts at the
UAV's bearing and circles at constant angular speed around the subject where it is at t (the
scene's ``orbit.center`` instead, when one is set): the paper's reference when it stands
still.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from orbit_policy.shot import ShotCommand, orbit_omega, shot_problem
from orbit_sim.scene import OrbitSpec, RewardConfig, SceneConfig
from orbit_sim.shots.base import (
    ShotReference,
    ground_speed_problem,
    register,
    squared_error_reward,
    subject_speed,
)
from orbit_sim.subject import SubjectState


@dataclass(frozen=True)
class OrbitReference(ShotReference):
    """A time-parameterised circle starting at the UAV's initial bearing."""

    center: np.ndarray
    """Orbit centre x, y (m) at the shot's start (of a still subject, for good)."""
    radius: float
    """|r| (m)."""
    altitude: float
    """z of the circle (m)."""
    omega: float
    """Signed angular speed (rad/s), > 0 counter-clockwise."""
    phase0: float
    """Bearing of q_d(0) from the centre (rad)."""
    fixed: bool = False
    """The centre stays put (the scene's ``orbit.center``) instead of following the subject."""

    @classmethod
    def from_spec(cls, spec: OrbitSpec, center: np.ndarray, start: np.ndarray,
                  fixed: bool = False) -> OrbitReference:
        """The reference for a shot that starts with the UAV at ``start`` (x, y[, z])."""
        omega = orbit_omega(spec.radius, spec.speed, spec.accel_max)
        phase0 = math.atan2(start[1] - center[1], start[0] - center[0])
        return cls(np.asarray(center, float), abs(spec.radius), spec.altitude, omega, phase0,
                   fixed)

    def position(self, t: float | np.ndarray, subject: SubjectState | None = None,
                 ) -> np.ndarray:
        """q_d(t): (3,) for a scalar t, (len(t), 3) for an array; around ``subject`` (None:
        the centre it started around)."""
        c = self.center if subject is None or self.fixed else subject.position
        t = np.asarray(t, dtype=float)
        ang = self.phase0 + self.omega * t
        return np.stack([c[0] + self.radius * np.cos(ang), c[1] + self.radius * np.sin(ang),
                         np.full_like(ang, self.altitude)], axis=-1)

    def samples(self, t: float, subject: SubjectState, dt: float, n: int) -> np.ndarray:
        """q_d at t + k dt, k < n, around the subject as predicted (one vectorised
        evaluation: of a still subject, exactly the paper's circle)."""
        steps = dt * np.arange(n)
        ang = self.phase0 + self.omega * (t + steps)
        c = np.broadcast_to(self.center, (n, 2)) if self.fixed else subject.positions(steps)
        return np.stack([c[:, 0] + self.radius * np.cos(ang),
                         c[:, 1] + self.radius * np.sin(ang),
                         np.full_like(ang, self.altitude)], axis=-1)

    def radial_error(self, q: np.ndarray, subject: SubjectState | None = None) -> float:
        """Horizontal distance from the circle (m), signed: > 0 outside."""
        c = self.center if subject is None or self.fixed else subject.position
        return float(np.hypot(q[0] - c[0], q[1] - c[1]) - self.radius)

    def distance_error(self, q: np.ndarray, t: float, subject: SubjectState) -> float:
        """The radial error (the centre, not the subject, when it is fixed)."""
        return self.radial_error(q, subject)


class Orbit:
    """The Orbit shot type."""

    name: ClassVar[str] = "orbit"
    params: ClassVar[dict[str, float]] = {}

    def problem(self, cmd: ShotCommand, scene: SceneConfig) -> str | None:
        """v^2 / |r| beyond accel_max, the altitude outside the band, or the speed plus the
        subject's beyond the UAV's."""
        r = scene.reward
        return shot_problem(cmd, scene.orbit.accel_max, r.z_min, r.z_max) or \
            ground_speed_problem(subject_speed(scene) + min(cmd.speed, math.sqrt(
                scene.orbit.accel_max * abs(cmd.radius))), scene,
                "speed: the orbit's plus the subject's speed")

    def reference(self, cmd: ShotCommand, scene: SceneConfig, start: np.ndarray,
                  subject: SubjectState) -> OrbitReference:
        """The circle from the UAV's bearing around the subject (or ``orbit.center``)."""
        o = scene.orbit
        spec = OrbitSpec(cmd.radius, cmd.altitude, cmd.speed, o.accel_max)
        fixed = o.center is not None
        center = scene.orbit_center if fixed else subject.position
        return OrbitReference.from_spec(spec, center, start, fixed)

    def tracking_reward(self, q: np.ndarray, q_d: np.ndarray, cfg: RewardConfig) -> float:
        """Eqs. 8-9."""
        return squared_error_reward(q, q_d, cfg)

    def example(self, scene: SceneConfig) -> ShotCommand:
        """The scene's own Orbit, else -6 m at 2.5 m, as fast as the subject leaves room for
        (at most 2 m/s)."""
        o = scene.orbit
        if o.shot == "orbit":
            return ShotCommand(o.radius, o.altitude, o.speed)
        room = min(scene.velocity_limit[:2]) - subject_speed(scene)
        return ShotCommand(-6.0, o.altitude, min(2.0, room))


ORBIT = register(Orbit())

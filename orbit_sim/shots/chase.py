"""The Chase: follow the subject from behind, along its direction of motion.

Command: ``radius`` = the distance behind the subject (m, > 0), ``altitude`` (m) and ``speed``
= the approach speed (m/s): the reference starts where the UAV is and closes in on the chase
point at that speed relative to it. Parameter ``angle_deg`` (default 0) turns the chase point
about the subject, counter-clockwise seen from above (90: on its left). The chase point is
q_s(t) - radius * (cos(h + angle), sin(h + angle)) at ``altitude``, with h the subject's
heading (its direction of motion, the last one when it stops).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from orbit_policy.shot import ShotCommand
from orbit_sim.scene import RewardConfig, SceneConfig
from orbit_sim.shots.base import (
    ShotReference,
    band_problem,
    drawn_speed,
    ground_speed_problem,
    register,
    squared_error_reward,
    subject_speed,
)
from orbit_sim.subject import SubjectState

DRAW_DISTANCE = (4.0, 7.0)
"""The distances behind (m) :meth:`Chase.draw` draws from."""
DRAW_ANGLE_DEG = (-45.0, 45.0)
"""The turns of the chase point about the subject (deg) it draws from."""
DRAW_APPROACH = (1.0, 3.0)
"""The approach speeds (m/s) it draws from, capped 0.25 m/s below what the velocity limit
leaves beyond the subject's speed."""


@dataclass(frozen=True)
class ChaseReference(ShotReference):
    """The chase point, approached at ``approach`` m/s from the UAV's start."""

    distance: float
    """Distance behind the subject (m)."""
    altitude: float
    """z (m)."""
    angle: float
    """Turn of the chase point about the subject (rad, counter-clockwise)."""
    approach: float
    """Speed (m/s) at which the start's offset from the chase point shrinks to 0."""
    offset0: np.ndarray
    """The UAV's start minus the chase point at t = 0 (3,), m."""

    def goal(self, subject: SubjectState) -> np.ndarray:
        """The chase point of a subject in state ``subject`` (3,)."""
        h = subject.heading + self.angle
        return np.array([subject.position[0] - self.distance * math.cos(h),
                         subject.position[1] - self.distance * math.sin(h), self.altitude])

    def position(self, t: float, subject: SubjectState) -> np.ndarray:
        """The chase point plus what is left of the start's offset at ``t``."""
        gap = float(np.linalg.norm(self.offset0))
        left = max(0.0, 1.0 - self.approach * t / gap) if gap > 0 else 0.0
        return self.goal(subject) + left * self.offset0


class Chase:
    """The Chase shot type."""

    name: ClassVar[str] = "chase"
    params: ClassVar[dict[str, float]] = {"angle_deg": 0.0}

    def problem(self, cmd: ShotCommand, scene: SceneConfig) -> str | None:
        """A distance inside the subject's bounding sphere, an angle beyond +-180 deg, the
        altitude outside the band, or a subject faster than the UAV."""
        keep = float(scene.spheres()[-1, 3])
        if cmd.radius <= keep:
            return (f"radius: the chase distance {cmd.radius:g} m must exceed the subject's "
                    f"bounding sphere ({keep:.2f} m)")
        if abs(cmd.param("angle_deg")) > 180.0:
            return f"angle_deg: must lie in [-180, 180], got {cmd.param('angle_deg'):g}"
        return band_problem(cmd, scene) or ground_speed_problem(
            subject_speed(scene), scene, "the subject's speed")

    def reference(self, cmd: ShotCommand, scene: SceneConfig, start: np.ndarray,
                  subject: SubjectState) -> ChaseReference:
        """The chase point, reached from ``start`` at the commanded approach speed."""
        ref = ChaseReference(cmd.radius, cmd.altitude, math.radians(cmd.param("angle_deg")),
                             cmd.speed, np.zeros(3))
        offset = np.asarray(start, float)[:3] - ref.goal(subject)
        return ChaseReference(ref.distance, ref.altitude, ref.angle, ref.approach, offset)

    def tracking_reward(self, q: np.ndarray, q_d: np.ndarray, cfg: RewardConfig) -> float:
        """Eqs. 8-9 on the chase reference."""
        return squared_error_reward(q, q_d, cfg)

    def example(self, scene: SceneConfig) -> ShotCommand:
        """5 m behind at the scene's shot altitude, approached at 2 m/s."""
        return ShotCommand(5.0, scene.orbit.altitude, 2.0, self.name)

    def draw(self, rng: np.random.Generator, scene: SceneConfig) -> ShotCommand:
        """A distance, angle and approach speed drawn uniformly from DRAW_*, at the scene's
        shot altitude (the approach capped below what the velocity limit leaves beyond the
        subject's speed: the drone closes in on a moving goal)."""
        return ShotCommand(round(float(rng.uniform(*DRAW_DISTANCE)), 2), scene.orbit.altitude,
                           drawn_speed(rng, scene, DRAW_APPROACH), self.name,
                           (("angle_deg", round(float(rng.uniform(*DRAW_ANGLE_DEG)), 1)),))


CHASE = register(Chase())

"""The Fly-by: a straight pass beside the subject, the camera on it.

Command: ``radius`` = the signed lateral offset (m; > 0 passes on the subject's right, < 0 on
its left, relative to its heading at the shot's start), ``altitude`` (m) and ``speed`` = the
pass speed relative to the subject (m/s). Parameters ``start`` and ``end`` (m, default -10 and
10): where the pass begins and stops along that heading, relative to the subject. q_d(t) =
q_s(t) + s(t) u + radius r, with u the heading, r its right and s(t) going from ``start`` to
``end`` at ``speed``, then held (the UAV keeps pace at the end).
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

DRAW_OFFSET = (3.0, 6.0)
"""The |lateral offsets| (m) :meth:`Flyby.draw` draws from (either side, 50/50)."""
DRAW_START = (-10.0, -5.0)
"""The along-track starts (m, behind the subject) it draws from."""
DRAW_END = (5.0, 10.0)
"""The along-track ends (m, ahead of the subject) it draws from."""
DRAW_SPEED = (0.5, 2.5)
"""The pass speeds (m/s) it draws from, capped 0.25 m/s below what the velocity limit leaves
beyond the subject's speed."""


@dataclass(frozen=True)
class FlybyReference(ShotReference):
    """A straight pass in the frame of the subject's heading at the shot's start."""

    heading: float
    """The pass direction u (rad, from +x)."""
    lateral: float
    """Offset to the right of u (m)."""
    altitude: float
    """z (m)."""
    speed: float
    """Along-track speed relative to the subject (m/s)."""
    start: float
    """Along-track position at t = 0, relative to the subject (m)."""
    end: float
    """Along-track position where the pass stops (m)."""

    def along(self, t: float) -> float:
        """s(t): from ``start`` toward ``end`` at ``speed``, then held."""
        span = self.end - self.start
        return self.start + math.copysign(min(self.speed * max(t, 0.0), abs(span)), span)

    def position(self, t: float, subject: SubjectState) -> np.ndarray:
        """q_s(t) + s(t) u + lateral r at ``altitude``."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        a = self.along(t)
        p = subject.position
        return np.array([p[0] + a * c + self.lateral * s, p[1] + a * s - self.lateral * c,
                         self.altitude])


class Flyby:
    """The Fly-by shot type."""

    name: ClassVar[str] = "flyby"
    params: ClassVar[dict[str, float]] = {"start": -10.0, "end": 10.0}

    def problem(self, cmd: ShotCommand, scene: SceneConfig) -> str | None:
        """An offset inside the subject's bounding sphere, start = end, the altitude outside
        the band, or a pass the UAV cannot fly that fast past the subject."""
        keep = float(scene.spheres()[-1, 3])
        if abs(cmd.radius) <= keep:
            return (f"radius: the lateral offset |{cmd.radius:g}| m must exceed the subject's "
                    f"bounding sphere ({keep:.2f} m)")
        if cmd.param("start") == cmd.param("end"):
            return f"end: must differ from start ({cmd.param('start'):g} m)"
        return band_problem(cmd, scene) or ground_speed_problem(
            subject_speed(scene) + cmd.speed, scene, "speed: the pass plus the subject's speed")

    def reference(self, cmd: ShotCommand, scene: SceneConfig, start: np.ndarray,
                  subject: SubjectState) -> FlybyReference:
        """The pass along the subject's heading now."""
        return FlybyReference(subject.heading, cmd.radius, cmd.altitude, cmd.speed,
                              cmd.param("start"), cmd.param("end"))

    def tracking_reward(self, q: np.ndarray, q_d: np.ndarray, cfg: RewardConfig) -> float:
        """Eqs. 8-9 on the pass."""
        return squared_error_reward(q, q_d, cfg)

    def example(self, scene: SceneConfig) -> ShotCommand:
        """4 m to the right at the scene's shot altitude, from 10 m behind to 10 m ahead, as
        fast as the subject leaves room for (at most 2 m/s)."""
        room = min(scene.velocity_limit[:2]) - subject_speed(scene)
        return ShotCommand(4.0, scene.orbit.altitude, min(2.0, room - 0.5), self.name)

    def draw(self, rng: np.random.Generator, scene: SceneConfig) -> ShotCommand:
        """An offset (either side), start, end and pass speed drawn uniformly from DRAW_*, at
        the scene's shot altitude."""
        side = 1.0 if rng.random() < 0.5 else -1.0
        offset = side * round(float(rng.uniform(*DRAW_OFFSET)), 2)
        start = round(float(rng.uniform(*DRAW_START)), 1)
        end = round(float(rng.uniform(*DRAW_END)), 1)
        speed = drawn_speed(rng, scene, DRAW_SPEED)
        return ShotCommand(offset, scene.orbit.altitude, speed, self.name,
                           (("end", end), ("start", start)))


FLYBY = register(Flyby())

"""The subject's motion: still, along waypoints, or a seeded random walk, kinematic.

:class:`SubjectMotion` moves it one control period at a time (OrbitEnv calls
:meth:`SubjectMotion.advance` every step). A waypoint path is a closed-form function of time
(:func:`waypoint_state`), checked at scene load to keep its margin from the boxes and the
arena edges; the random walk turns by at most ``turn_rate_max`` per second and turns away, at
that rate, from whatever it would come closer to than its margin, and waits turning in place
when it has to, so it never enters it (collision-free by construction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from orbit_sim.scene import SceneConfig, SubjectPath, subject_clearance

LOOKAHEAD_S = 2.0
"""How far ahead (s of walking) the random walk looks for what it must turn away from."""


@dataclass(frozen=True, eq=False)
class SubjectState:
    """Where the subject is and how it moves (odom frame, on the ground plane)."""

    position: np.ndarray
    """x, y (m)."""
    velocity: np.ndarray
    """x, y velocity (m/s)."""
    heading: float
    """Direction it faces (rad, from +x): of its motion, or the last one when it stops."""

    def predict(self, dt: float) -> SubjectState:
        """The state ``dt`` seconds on at constant velocity (the teacher's prediction)."""
        return SubjectState(self.position + dt * self.velocity, self.velocity, self.heading)


def still(xy: tuple[float, float] | np.ndarray, heading: float = 0.0) -> SubjectState:
    """A subject standing at ``xy``, facing ``heading``."""
    return SubjectState(np.asarray(xy, float), np.zeros(2), heading)


def waypoint_state(points: np.ndarray, speed: float, loop: bool, t: float) -> SubjectState:
    """The state at time ``t`` of a subject walking the polyline ``points`` (K, 2) at
    ``speed`` from its first point (round again when ``loop``: the last point joins the first;
    else stopped at the last one, facing along the last segment)."""
    p = np.asarray(points, float)
    if loop:
        p = np.vstack([p, p[:1]])
    seg = np.diff(p, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    ends = np.cumsum(lengths)
    s = speed * max(t, 0.0)
    moving = True
    if loop:
        s %= ends[-1]
    elif s >= ends[-1]:
        s, moving = ends[-1], False
    i = min(int(np.searchsorted(ends, s, side="right")), len(seg) - 1)
    u = seg[i] / lengths[i]
    pos = p[i + 1] - (ends[i] - s) * u
    return SubjectState(pos, speed * u if moving else np.zeros(2), math.atan2(u[1], u[0]))


class SubjectMotion:
    """The subject of a scene, moved one step at a time."""

    def __init__(self, scene: SceneConfig) -> None:
        self.scene = scene
        self.path: SubjectPath | None = scene.subject.path
        self.t = 0.0
        self.state = still(scene.target.position)
        self._rng = np.random.default_rng(0)

    @property
    def moving(self) -> bool:
        """The subject has a path (it may still stand, e.g. at the end of one)."""
        return self.path is not None

    def reset(self) -> SubjectState:
        """Back to the start of the path (the walk redrawn from its seed)."""
        self.t = 0.0
        path, start = self.path, self.scene.target.position
        if path is None:
            self.state = still(start)
        elif path.kind == "waypoints":
            self.state = waypoint_state(self._points(), path.speed, path.loop, 0.0)
        else:
            self._rng = np.random.default_rng(path.seed)
            h = math.radians(path.heading_deg)
            self.state = SubjectState(np.asarray(start, float),
                                      path.speed * np.array([math.cos(h), math.sin(h)]), h)
        return self.state

    def _points(self) -> np.ndarray:
        return np.array([self.scene.target.position, *self.path.waypoints], float)

    def advance(self, dt: float) -> SubjectState:
        """Move on by ``dt`` seconds; the new state."""
        self.t += dt
        path = self.path
        if path is None:
            return self.state
        if path.kind == "waypoints":
            self.state = waypoint_state(self._points(), path.speed, path.loop, self.t)
        else:
            self.state = self._walk(dt)
        return self.state

    def _clear(self, xy: np.ndarray) -> np.ndarray:
        return subject_clearance(self.scene, xy) >= self.path.margin

    def _walk(self, dt: float) -> SubjectState:
        """One step of the random walk: a random turn within the rate limit, or the largest
        turn away when the look-ahead point is not clear; no move if the next point is not."""
        path, st = self.path, self.state
        turn = path.turn_rate_max * dt
        ahead = path.speed * LOOKAHEAD_S

        def point(h: float, d: float) -> np.ndarray:
            return st.position + d * np.array([math.cos(h), math.sin(h)])

        heading = st.heading + self._rng.uniform(-turn, turn)
        if not self._clear(point(heading, ahead))[0]:
            options = [st.heading + turn, st.heading - turn]
            gaps = subject_clearance(self.scene, np.array([point(h, ahead) for h in options]))
            heading = options[int(np.argmax(gaps))]
        heading = math.remainder(heading, math.tau)
        step = point(heading, path.speed * dt)
        if not self._clear(step)[0]:
            return SubjectState(st.position, np.zeros(2), heading)
        u = np.array([math.cos(heading), math.sin(heading)])
        return SubjectState(step, path.speed * u, heading)

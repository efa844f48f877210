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

from orbit_sim.scene import PATH_SAMPLE_M, SceneConfig, SubjectPath, subject_clearance

LOOKAHEAD_S = 2.0
"""How far ahead (s of walking) the random walk looks for what it must turn away from."""
LOOKAHEAD_SAMPLES = 13
"""Points checked along the look-ahead (the first is where the subject is)."""


@dataclass(frozen=True, eq=False)
class SubjectState:
    """Where the subject is and how it moves (odom frame, on the ground plane)."""

    position: np.ndarray
    """x, y (m)."""
    velocity: np.ndarray
    """x, y velocity (m/s)."""
    heading: float
    """Direction it faces (rad, from +x): of its motion, or the last one when it stops."""
    yaw_rate: float = 0.0
    """How fast ``heading`` turns (rad/s, > 0 counter-clockwise)."""

    def positions(self, dt: np.ndarray) -> np.ndarray:
        """Where it is ``dt`` (n,) seconds on at constant speed and turn rate (n, 2): straight
        on at constant velocity when it does not turn, else along the circle it turns on."""
        dt = np.asarray(dt, float)
        w = self.yaw_rate
        if w == 0.0:
            return self.position + dt[:, None] * self.velocity
        v = self.velocity
        h = math.atan2(v[1], v[0])
        r = math.hypot(v[0], v[1]) / w
        return self.position + r * np.stack([np.sin(h + w * dt) - math.sin(h),
                                             math.cos(h) - np.cos(h + w * dt)], axis=-1)

    def predict(self, dt: float) -> SubjectState:
        """The state ``dt`` seconds on at constant speed and turn rate (the teacher's
        prediction; at constant velocity when it does not turn)."""
        c, s = math.cos(dt * self.yaw_rate), math.sin(dt * self.yaw_rate)
        v = self.velocity
        return SubjectState(self.positions(np.array([dt]))[0],
                            np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]]),
                            self.heading + dt * self.yaw_rate, self.yaw_rate)


def still(xy: tuple[float, float] | np.ndarray, heading: float = 0.0) -> SubjectState:
    """A subject standing at ``xy``, facing ``heading``."""
    return SubjectState(np.asarray(xy, float), np.zeros(2), heading)


@dataclass(frozen=True)
class _Piece:
    """A straight piece (``radius`` 0) or a circular arc of a waypoint path."""

    start: np.ndarray
    """Where it starts (2,)."""
    heading: float
    """Heading at its start (rad)."""
    length: float
    """Arc length (m)."""
    radius: float = 0.0
    """Arc radius (m); 0 for a straight piece."""
    turn: float = 0.0
    """Side of the arc: +1 counter-clockwise, -1 clockwise."""

    def at(self, s: float) -> tuple[np.ndarray, float]:
        """Position and heading ``s`` metres into the piece."""
        h0 = self.heading
        if self.radius == 0.0:
            return self.start + s * np.array([math.cos(h0), math.sin(h0)]), h0
        h = h0 + self.turn * s / self.radius
        # the centre is at start + turn * radius * left normal of h0
        centre = self.start + self.turn * self.radius * np.array([-math.sin(h0), math.cos(h0)])
        return centre - self.turn * self.radius * np.array([-math.sin(h), math.cos(h)]), h


def path_pieces(points: np.ndarray, loop: bool, radius: float) -> list[_Piece]:
    """The polyline ``points`` (K, 2) (closed when ``loop``) with every corner rounded by an
    arc of ``radius`` (less where a segment is too short for it; none at the first point)."""
    p = np.asarray(points, float)
    if loop:
        p = np.vstack([p, p[:1]])
    seg = np.diff(p, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    heads = np.arctan2(seg[:, 1], seg[:, 0])
    corners = range(1, len(seg))  # between segment i - 1 and i
    turns = {i: math.remainder(heads[i] - heads[i - 1], math.tau) for i in corners}
    cut = np.zeros(len(seg) + 1)  # tangent length taken off each end at corner i
    radii = {}
    for i, turn in turns.items():
        tan = math.tan(abs(turn) / 2)
        r = min(radius, 0.5 * min(lengths[i - 1], lengths[i]) / tan) if tan > 1e-12 else 0.0
        radii[i], cut[i] = r, r * tan
    pieces = []
    for i in range(len(seg)):
        u = seg[i] / lengths[i]
        start = p[i] + cut[i] * u
        pieces.append(_Piece(start, float(heads[i]), float(lengths[i] - cut[i] - cut[i + 1])))
        if i + 1 in turns and radii[i + 1] > 0:
            end = p[i + 1] - cut[i + 1] * u
            turn = turns[i + 1]
            pieces.append(_Piece(end, float(heads[i]), radii[i + 1] * abs(turn), radii[i + 1],
                                 math.copysign(1.0, turn)))
    return pieces


def waypoint_state(points: np.ndarray, speed: float, loop: bool, t: float,
                   turn_rate: float = math.inf) -> SubjectState:
    """The state at time ``t`` of a subject walking the polyline ``points`` (K, 2) at
    ``speed`` from its first point (round again when ``loop``: the last point joins the first;
    else stopped at the last one, facing along the last segment). It rounds each corner on an
    arc of radius speed / ``turn_rate`` (inf: turns on the spot), turning at that rate."""
    pieces = path_pieces(points, loop, speed / turn_rate)
    total = sum(piece.length for piece in pieces)
    s = speed * max(t, 0.0)
    moving = True
    if loop:
        s %= total
    elif s >= total:
        s, moving = total, False
    for piece in pieces:
        if s <= piece.length or piece is pieces[-1]:
            break
        s -= piece.length
    pos, heading = piece.at(min(s, piece.length))
    u = np.array([math.cos(heading), math.sin(heading)])
    rate = piece.turn * speed / piece.radius if moving and piece.radius > 0 else 0.0
    return SubjectState(pos, speed * u if moving else np.zeros(2),
                        math.remainder(heading, math.tau), rate)


def path_samples(points: np.ndarray, loop: bool, radius: float, spacing: float) -> np.ndarray:
    """Points along the rounded path (one lap of a loop) at most ``spacing`` apart (S, 2)."""
    out = []
    for piece in path_pieces(points, loop, radius):
        n = max(math.ceil(piece.length / spacing), 1)
        out += [piece.at(s)[0] for s in np.linspace(0.0, piece.length, n + 1)]
    return np.array(out)


class SubjectMotion:
    """The subject of a scene, moved one step at a time."""

    def __init__(self, scene: SceneConfig) -> None:
        self.scene = scene
        self.path: SubjectPath | None = scene.subject.path
        self.t = 0.0
        self.state = still(scene.target.position)
        self._rng = np.random.default_rng(0)
        self._away = 0.0
        """The side (+1 left, -1 right, 0 none) the walk is turning away to."""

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
            self.state = waypoint_state(self._points(), path.speed, path.loop, 0.0,
                                        path.turn_rate_max)
        else:
            self._rng = np.random.default_rng(path.seed)
            self._away = 0.0
            h = math.radians(path.heading_deg)
            self.state = SubjectState(np.asarray(start, float),
                                      path.speed * np.array([math.cos(h), math.sin(h)]), h)
        return self.state

    def clears(self, scene: SceneConfig) -> bool:
        """Whether the path keeps its margin from the boxes of ``scene`` (this scene with its
        boxes moved, as a jittered reset moves them): a waypoint path all along, a walk at its
        start (from there it steers clear by itself)."""
        path = self.path
        if path is None:
            return True
        if path.kind == "waypoints":
            line = path_samples(self._points(), path.loop, path.speed / path.turn_rate_max,
                                PATH_SAMPLE_M)
        else:
            line = np.asarray(scene.target.position, float)
        return bool(subject_clearance(scene, line).min() >= path.margin)

    def place(self, scene: SceneConfig) -> None:
        """Move among the boxes of ``scene`` (a reset's jittered boxes) from now on."""
        self.scene = scene

    def _points(self) -> np.ndarray:
        return np.array([self.scene.target.position, *self.path.waypoints], float)

    def advance(self, dt: float) -> SubjectState:
        """Move on by ``dt`` seconds; the new state."""
        self.t += dt
        path = self.path
        if path is None:
            return self.state
        if path.kind == "waypoints":
            self.state = waypoint_state(self._points(), path.speed, path.loop, self.t,
                                        path.turn_rate_max)
        else:
            self.state = self._walk(dt)
        return self.state

    def _gap(self, position: np.ndarray, heading: float) -> float:
        """Least clearance along the look-ahead from ``position`` at ``heading`` (m): the
        longer of LOOKAHEAD_S of walking and the turning radius."""
        path = self.path
        reach = max(path.speed * LOOKAHEAD_S, path.speed / path.turn_rate_max)
        d = np.linspace(0.0, reach, LOOKAHEAD_SAMPLES)[1:, None]
        line = position + d * np.array([math.cos(heading), math.sin(heading)])
        return float(subject_clearance(self.scene, line).min())

    def _walk(self, dt: float) -> SubjectState:
        """One step of the random walk: a random turn within the rate limit, or, while the
        look-ahead comes closer than the margin, the largest turn away (to the clearer side,
        kept until it is clear); no move (only the turn) if the next point is not clear."""
        path, st = self.path, self.state
        turn = path.turn_rate_max * dt
        heading = st.heading + self._rng.uniform(-turn, turn)
        if self._gap(st.position, heading) < path.margin:
            if self._away == 0.0:
                self._away = max((1.0, -1.0),
                                 key=lambda side: self._gap(st.position, st.heading + side * turn))
            heading = st.heading + self._away * turn
        else:
            self._away = 0.0
        heading = math.remainder(heading, math.tau)
        u = np.array([math.cos(heading), math.sin(heading)])
        step = st.position + path.speed * dt * u
        rate = math.remainder(heading - st.heading, math.tau) / dt
        if subject_clearance(self.scene, step)[0] < path.margin:
            return SubjectState(st.position, np.zeros(2), heading, rate)
        return SubjectState(step, path.speed * u, heading, rate)


def episode_states(scene: SceneConfig) -> list[SubjectState]:
    """The scene's subject through one episode (its boxes as they stand), step by step: the
    state at reset, then after each of ``scene.max_steps`` steps."""
    motion = SubjectMotion(scene)
    return [motion.reset()] + [motion.advance(scene.dt) for _ in range(scene.max_steps)]

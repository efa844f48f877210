"""A seeded generator of Orbit scenes: the distribution the general policy trains on.

``generate_scene(seed, cfg)`` draws a subject anywhere in the arena (the orbit circle inside
it), a shot (signed radius, altitude, speed within v^2/|r| <= a_max), one to a few starts on one
circle 6 to 18 m from the subject, and 0 to 8 boxes: some next to the orbit circle, some on the
way in from a start, the rest anywhere. Boxes keep clear of the starts, the subject and the
orbit's UAV path by margins that include the scene's box jitter, so every draw passes
:func:`orbit_sim.scene.validate` and leaves the orbit flyable for the MPC teacher. The camera,
sensors, reward, arena and limits are the base scene's, so one p(d) calibration serves every
draw (see :meth:`orbit_sim.scene.SceneConfig.calibration_key`). With ``appearance`` each scene
also gets a random look (a person-like subject takes its own shipped calibration).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from orbit_sim.appearance import random_appearance
from orbit_sim.calibrate import calibrated
from orbit_sim.scene import (
    PATH_SAMPLE_M,
    Box,
    OrbitSpec,
    SceneConfig,
    SubjectConfig,
    SubjectPath,
    Target,
    _box_point_distance,
    load_scene,
    validate,
)
from orbit_sim.subject import episode_states, path_samples

APPEARANCE_STREAM = 17
"""Second seed word of the appearance draws: ``default_rng([seed, APPEARANCE_STREAM])``."""
SUBJECT_STREAM = 23
"""Second seed word of the subject's motion: ``default_rng([seed, SUBJECT_STREAM])``."""
MIN_SEGMENT_M = 4.0
"""Shortest side of a waypoint polygon (m)."""


@dataclass(frozen=True)
class GeneratorConfig:
    """The scene distribution; every range is (low, high), drawn uniformly."""

    base: str = "paper"
    """Scene whose camera, sensors, reward, arena, period and limits every draw keeps."""
    max_boxes: int = 8
    """Most boxes in a scene; the count is drawn from 0 to it (so the empty scene occurs)."""
    near_orbit_share: float = 0.35
    """Share of the boxes placed next to the orbit circle (inside or outside it)."""
    approach_share: float = 0.35
    """Share of the boxes placed between a start and the orbit circle, near the line in."""
    orbit_block_share: float = 0.0
    """Share of the boxes placed on the orbit circle, across the UAV's path (the teacher flies
    round or over them, as in the jittered paper scene); the rest of the shares go anywhere.
    0 keeps the orbit clear, the draws unchanged."""
    box_half_xy: tuple[float, float] = (0.4, 1.5)
    """Half size of a box along x and along y (m), drawn separately."""
    box_half_z: tuple[float, float] = (0.75, 2.5)
    """Half height of a box (m): boxes stand 1.5 to 5 m tall."""
    radius: tuple[float, float] = (4.0, 10.0)
    """|orbit radius| (m); the direction (sign, PX4 semantics) is drawn 50/50."""
    altitude_margin: float = 0.3
    """Shot and start altitudes are drawn across the reward's band shrunk by this (m)."""
    speed: tuple[float, float] = (1.0, 3.0)
    """Requested tangential speed (m/s), then capped at sqrt(accel_max |r|)."""
    start_distance: tuple[float, float] = (6.0, 18.0)
    """Distance of the start circle from the subject (m)."""
    starts: tuple[int, int] = (1, 3)
    """Number of starts (episodes) on the start circle, at random bearings."""
    jitter: tuple[float, float] = (0.0, 1.0)
    """The scene's box jitter on training resets (m)."""
    jitter_share: float = 0.5
    """Share of the scenes with a non-zero jitter."""
    edge_margin: float = 1.0
    """Least distance of the orbit circle and of the starts from the arena's walls (m)."""
    orbit_clearance: float = 0.6
    """Least planar gap between a box (jittered) and the orbit circle, beyond uav_radius (m)."""
    start_clearance: float = 1.5
    """Least gap between a box (jittered) and any start, beyond uav_radius (m)."""
    target_clearance: float = 1.0
    """Least planar gap between a box (jittered) and the subject, beyond its radius (m)."""
    tries: int = 50
    """Placement attempts per box before it is dropped, and per start."""
    appearance: bool = False
    """Draw an appearance per scene (:func:`orbit_sim.appearance.random_appearance`, from its
    own stream of the seed, so the geometry of every draw is the same either way), and fly the
    camera yaw with the operator-initialised appearance tracker (the colour tracker knows only
    the paper's orange); False: today's look and tracker."""
    appearance_share: float = 1.0
    """With ``appearance``: the share of the scenes that get a random look (decided on a stream
    of their own, so the looks drawn do not change with it); the rest keep today's look and
    tracker, as domain randomisation keeps the nominal case in the mix."""
    moving_share: float = 0.0
    """Share of the scenes whose subject moves (decided on a stream of its own); 0 keeps every
    subject still and every draw today's."""
    walk_share: float = 0.5
    """Of the moving subjects, the share on a seeded random walk; the rest walk a polygon of
    waypoints from where they stand."""
    subject_speed: tuple[float, float] = (0.5, 3.0)
    """A moving subject's speed (m/s), capped at the UAV's slowest horizontal limit minus
    ``shot_room`` (2 m/s under the paper's 3 m/s; raise ``velocity_limit`` for runners)."""
    shot_room: float = 1.0
    """Horizontal speed (m/s) the velocity limit keeps beyond the subject's, for the shot's
    own motion (an Orbit's tangential speed, a Fly-by's pass)."""
    turn_rate: tuple[float, float] = (0.3, 0.5)
    """A moving subject's turn rate limit (rad/s; the shot suites use 0.4): a walk's turns,
    and how tightly a polygon's corners are rounded."""
    waypoints: tuple[int, int] = (3, 5)
    """Corners of a waypoint polygon, beyond the subject's start."""
    max_corner_deg: float = 100.0
    """Sharpest turn at a corner of a waypoint polygon (deg): a Chase swings round the
    subject at every corner, a U-turn would send it across."""
    loop_share: float = 0.5
    """Share of the waypoint paths that loop back to the start; the rest stop at their last
    corner (a subject that walks, then stands)."""
    path_edge: float = 8.0
    """Least distance of a moving subject's path from the arena's walls (m), so that the shot
    around it stays inside; its Orbit's radius is drawn up to ``path_edge - edge_margin``. A
    walk keeps it from the boxes too (``subject.path.margin`` is one distance)."""
    path_clearance: float = 1.0
    """Least gap between a waypoint path and the boxes (m, ``subject.path.margin``); a box
    keeps it plus ``target_clearance`` and its jitter from the whole path when placed."""
    velocity_limit: tuple[float, float, float] | None = None
    """The UAV's velocity limit in every draw (m/s per axis); None: the base's. The run's
    scene and ``policy.action_high`` must have the same (the env's action space)."""

    def __post_init__(self) -> None:
        if self.velocity_limit is not None:
            object.__setattr__(self, "velocity_limit", tuple(map(float, self.velocity_limit)))
            if len(self.velocity_limit) != 3 or min(self.velocity_limit) <= 0:
                raise ValueError(f"velocity_limit must be 3 values > 0, got "
                                 f"{self.velocity_limit}")
        for name in ("box_half_xy", "box_half_z", "radius", "speed", "start_distance", "starts",
                     "jitter", "subject_speed", "turn_rate", "waypoints"):
            object.__setattr__(self, name, tuple(getattr(self, name)))  # a list from JSON
            low, high = getattr(self, name)
            if not 0 <= low <= high:
                raise ValueError(f"{name} must be a range 0 <= low <= high, got {(low, high)}")
        if self.radius[0] <= 0 or self.starts[0] < 1 or self.max_boxes < 0 or self.tries < 1:
            raise ValueError("radius must be > 0, starts >= 1, max_boxes >= 0 and tries >= 1")
        if self.subject_speed[0] <= 0 or self.turn_rate[0] <= 0 or self.waypoints[0] < 1:
            raise ValueError("subject_speed and turn_rate must be > 0, waypoints >= 1")
        if self.shot_room <= 0 or self.path_clearance < 0:
            raise ValueError("shot_room must be > 0 and path_clearance >= 0")
        if self.path_edge - self.edge_margin < self.radius[0]:
            raise ValueError("path_edge - edge_margin must leave room for the least radius")
        for name in ("near_orbit_share", "approach_share", "orbit_block_share", "jitter_share",
                     "appearance_share", "moving_share", "walk_share", "loop_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1]")
        if self.near_orbit_share + self.approach_share + self.orbit_block_share > 1.0:
            raise ValueError("near_orbit_share + approach_share + orbit_block_share must be <= 1")
        if self.appearance_share != 1.0 and not self.appearance:
            raise ValueError("appearance_share needs appearance: true (no look is drawn)")


@lru_cache(maxsize=8)
def _base(name: str) -> SceneConfig:
    return calibrated(load_scene(name, calibrated=False))


def _round(x: float, digits: int = 2) -> float:
    return float(round(x, digits))


def _draw_shot(rng: np.random.Generator, cfg: GeneratorConfig, base: SceneConfig) -> OrbitSpec:
    band = base.reward
    r = _round(rng.uniform(*cfg.radius))
    alt = _round(rng.uniform(band.z_min + cfg.altitude_margin, band.z_max - cfg.altitude_margin))
    cap = math.floor(100 * math.sqrt(base.orbit.accel_max * r)) / 100
    speed = min(_round(rng.uniform(*cfg.speed)), cap)
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return dataclasses.replace(base.orbit, radius=sign * r, altitude=alt, speed=speed,
                               center=None, shot="orbit", params=())


def _draw_motion(rng: np.random.Generator, cfg: GeneratorConfig, base: SceneConfig,
                 shot: OrbitSpec) -> tuple[np.ndarray, SubjectPath, OrbitSpec]:
    """A moving subject's start and path, inside the arena shrunk by ``path_edge``, and its
    Orbit: ``shot`` with the radius redrawn up to ``path_edge - edge_margin`` and the speed
    capped at what the velocity limit leaves beyond the subject's."""
    x0, x1, y0, y1, _ = base.arena
    edge = cfg.path_edge + base.target.radius + 0.05  # 5 cm against the rounding
    lo, hi = np.array([x0 + edge, y0 + edge]), np.array([x1 - edge, y1 - edge])
    room = min(base.velocity_limit[:2])
    speed = min(_round(rng.uniform(*cfg.subject_speed)), _round(room - cfg.shot_room))
    turn = _round(rng.uniform(*cfg.turn_rate), 3)
    start = np.round(rng.uniform(lo, hi), 2)
    if rng.random() < cfg.walk_share:
        path = SubjectPath(kind="walk", speed=speed, seed=int(rng.integers(2**31)),
                           heading_deg=_round(rng.uniform(-180.0, 180.0)), turn_rate_max=turn,
                           margin=cfg.path_edge)
    else:
        n = int(rng.integers(cfg.waypoints[0], cfg.waypoints[1] + 1))
        loop = bool(rng.random() < cfg.loop_share)
        points, loop = _polygon(rng, cfg, start, lo, hi, n, loop)
        path = SubjectPath(kind="waypoints", waypoints=tuple((float(p[0]), float(p[1]))
                                                             for p in points[1:]),
                           speed=speed, loop=loop, turn_rate_max=turn,
                           margin=cfg.path_clearance)
    r = _round(rng.uniform(cfg.radius[0], min(cfg.radius[1], cfg.path_edge - cfg.edge_margin)))
    cap = math.floor(100 * min(math.sqrt(base.orbit.accel_max * r), room - speed)) / 100
    orbit = dataclasses.replace(shot, radius=math.copysign(r, shot.radius),
                                speed=min(shot.speed, cap))
    return start, path, orbit


def corner_turns(points: np.ndarray, loop: bool) -> np.ndarray:
    """The turn (deg, unsigned) at each corner of the polyline ``points`` (K, 2), and at the
    closing corners when it loops."""
    p = np.asarray(points, float)
    if loop:
        p = np.vstack([p, p[:2]])
    seg = np.diff(p, axis=0)
    heads = np.arctan2(seg[:, 1], seg[:, 0])
    return np.degrees(np.abs(np.remainder(np.diff(heads) + math.pi, math.tau) - math.pi))


def _polygon(rng: np.random.Generator, cfg: GeneratorConfig, start: np.ndarray,
             lo: np.ndarray, hi: np.ndarray, n: int, loop: bool,
             ) -> tuple[list[np.ndarray], bool]:
    """``start`` and ``n`` corners inside [lo, hi], sides of at least MIN_SEGMENT_M, turning
    by at most ``max_corner_deg``, and whether it loops: when no such polygon (closed, if
    ``loop``) is drawn in ``cfg.tries``, the longest open one that was."""
    longest = [start]
    for _ in range(cfg.tries):
        points = [start]
        for _ in range(cfg.tries * n):
            p = np.round(rng.uniform(lo, hi), 2)
            if np.linalg.norm(p - points[-1]) >= MIN_SEGMENT_M and (len(points) < 2 or (
                    corner_turns(np.array([*points[-2:], p]), False) <= cfg.max_corner_deg
            ).all()):
                points.append(p)
                if len(points) > n:
                    break
        if len(points) > n and (not loop or (
                np.linalg.norm(points[-1] - start) >= MIN_SEGMENT_M
                and (corner_turns(np.array(points), True) <= cfg.max_corner_deg).all())):
            return points, loop
        longest = max(longest, points, key=len)
    if len(longest) < 2:
        raise RuntimeError("no waypoint fits inside path_edge: check GeneratorConfig.path_edge")
    return longest, False


def subject_line(scene: SceneConfig) -> tuple[np.ndarray, float]:
    """Where the scene's moving subject goes (S, 2) and the spacing of those points (m): a
    waypoint path all along (one lap of a loop), a walk through one episode as it walks in
    ``scene`` (the walk turns away from boxes by itself)."""
    path = scene.subject.path
    if path.kind == "waypoints":
        points = np.array([scene.target.position, *path.waypoints])
        return path_samples(points, path.loop, path.speed / path.turn_rate_max,
                            PATH_SAMPLE_M), PATH_SAMPLE_M
    return np.array([st.position for st in episode_states(scene)]), path.speed * scene.dt


def footprint_gap(box: Box, xy: np.ndarray) -> np.ndarray:
    """Planar distance (m) from each point of ``xy`` (S, 2) to the box's footprint (S,)."""
    out = np.abs(np.asarray(xy, float) - np.asarray(box.center)) - np.asarray(
        box.half_extents[:2])
    return np.linalg.norm(np.maximum(out, 0.0), axis=1)


def _draw_starts(rng: np.random.Generator, cfg: GeneratorConfig, base: SceneConfig,
                 subject: np.ndarray) -> tuple[tuple[float, float], ...]:
    x0, x1, y0, y1, _ = base.arena
    m = cfg.edge_margin
    n = int(rng.integers(cfg.starts[0], cfg.starts[1] + 1))
    for _ in range(cfg.tries):
        dist = rng.uniform(*cfg.start_distance)
        starts = []
        for _ in range(cfg.tries):
            ang = rng.uniform(-math.pi, math.pi)
            xy = subject + dist * np.array([math.cos(ang), math.sin(ang)])
            if x0 + m < xy[0] < x1 - m and y0 + m < xy[1] < y1 - m:
                # 0.1 mm rounding keeps the starts on one circle within validate()'s 1 mm
                starts.append((_round(xy[0], 4), _round(xy[1], 4)))
                if len(starts) == n:
                    return tuple(starts)
        if starts:
            return tuple(starts)
    raise RuntimeError("no start fits in the arena: check GeneratorConfig.start_distance")


def _gap_to_circle(box: Box, center: np.ndarray, radius: float) -> float:
    """Least planar distance between the box footprint and the circle (0 if they cross)."""
    lo = np.array(box.center) - box.half_extents[:2]
    hi = np.array(box.center) + box.half_extents[:2]
    nearest = np.clip(center, lo, hi)
    corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    d_near = float(np.linalg.norm(nearest - center))
    d_far = float(np.max(np.linalg.norm(corners - center, axis=1)))
    if d_near <= radius <= d_far:
        return 0.0
    return d_near - radius if d_near > radius else radius - d_far


def _rect_gap(box: Box, p: np.ndarray) -> float:
    """Planar distance from a point (x, y) to the box footprint (as validate() measures it)."""
    return _box_point_distance(box, np.array([p[0], p[1], 0.0]), planar=True)


def _fits(box: Box, scene: SceneConfig, cfg: GeneratorConfig, jitter: float, kind: str,
          line: tuple[np.ndarray, float] | None = None) -> bool:
    """Whether ``box`` (moved by up to ``jitter``) keeps its clearances; from a moving
    subject's ``line`` (:func:`subject_line`) too: the path's margin plus
    ``target_clearance``."""
    slack = jitter * math.sqrt(2.0)
    if line is not None:
        points, spacing = line
        need = scene.subject.path.margin + cfg.target_clearance + slack + spacing / 2
        if footprint_gap(box, points).min() - scene.target.radius < need:
            return False
    x0, x1, y0, y1, _ = scene.arena
    c = scene.orbit_center
    if not (x0 < box.center[0] < x1 and y0 < box.center[1] < y1):
        return False
    if kind != "block" and _gap_to_circle(box, c, abs(scene.orbit.radius)) < (
            scene.uav_radius + cfg.orbit_clearance + slack):
        return False
    if _rect_gap(box, np.array(scene.target.position)) < (
            scene.target.radius + cfg.target_clearance + slack):
        return False
    # The teacher's bounding sphere (inflated as in SceneConfig.spheres) must not hold a start.
    centre, radius = box.bounding_sphere
    radius += scene.uav_radius + scene.sphere_margin + slack
    for s in scene.starts:
        if _rect_gap(box, np.array(s)) < scene.uav_radius + cfg.start_clearance + slack:
            return False
        if np.linalg.norm(np.array([*s, scene.start_altitude]) - centre) < radius:
            return False
    return True


def _draw_box(rng: np.random.Generator, cfg: GeneratorConfig, scene: SceneConfig,
              kind: str) -> Box:
    half = (_round(rng.uniform(*cfg.box_half_xy)), _round(rng.uniform(*cfg.box_half_xy)),
            _round(rng.uniform(*cfg.box_half_z)))
    c = scene.orbit_center
    r = abs(scene.orbit.radius)
    if kind == "orbit":
        side = 1.0 if rng.random() < 0.5 else -1.0
        reach = math.hypot(half[0], half[1]) + scene.uav_radius + cfg.orbit_clearance
        dist = max(r + side * (reach + rng.uniform(0.0, 1.5)), 0.0)
        ang = rng.uniform(-math.pi, math.pi)
        xy = c + dist * np.array([math.cos(ang), math.sin(ang)])
    elif kind == "block":
        ang = rng.uniform(-math.pi, math.pi)
        xy = c + (r + rng.uniform(-0.5, 0.5)) * np.array([math.cos(ang), math.sin(ang)])
    elif kind == "approach":
        start = np.array(scene.starts[int(rng.integers(len(scene.starts)))])
        u = rng.uniform(0.0, 1.0)
        d_start = float(np.linalg.norm(start - c))
        along = r + u * (d_start - r)
        v = (start - c) / d_start
        xy = c + along * v + rng.uniform(-1.5, 1.5) * np.array([-v[1], v[0]])
    else:
        x0, x1, y0, y1, _ = scene.arena
        xy = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
    return Box(center=(_round(xy[0]), _round(xy[1])), half_extents=half)


def generate_scene(seed: int, cfg: GeneratorConfig | None = None) -> SceneConfig:
    """One validated, calibrated scene; the same ``seed`` and ``cfg`` give the same scene."""
    cfg = cfg or GeneratorConfig()
    base = _base(cfg.base)
    if cfg.velocity_limit is not None:
        base = dataclasses.replace(base, velocity_limit=cfg.velocity_limit)
    rng = np.random.default_rng(seed)
    shot = _draw_shot(rng, cfg, base)
    x0, x1, y0, y1, _ = base.arena
    reach = abs(shot.radius) + cfg.edge_margin
    subject = np.array([_round(rng.uniform(x0 + reach, x1 - reach)),
                        _round(rng.uniform(y0 + reach, y1 - reach))])
    band = base.reward
    start_alt = _round(rng.uniform(band.z_min + cfg.altitude_margin,
                                   band.z_max - cfg.altitude_margin))
    jitter = _round(rng.uniform(*cfg.jitter)) if rng.random() < cfg.jitter_share else 0.0
    motion = np.random.default_rng([seed, SUBJECT_STREAM])
    path = None
    if motion.random() < cfg.moving_share:
        subject, path, shot = _draw_motion(motion, cfg, base, shot)
    scene = dataclasses.replace(
        base, name=f"gen{seed}", target=Target(position=(float(subject[0]), float(subject[1])),
                                               radius=base.target.radius,
                                               height=base.target.height,
                                               color=base.target.color),
        orbit=shot, starts=_draw_starts(rng, cfg, base, subject), start_altitude=start_alt,
        boxes=(), jitter=jitter, subject=SubjectConfig(path))
    line = None if path is None else subject_line(scene)
    n = int(rng.integers(0, cfg.max_boxes + 1))
    anywhere = 1.0 - cfg.near_orbit_share - cfg.approach_share - cfg.orbit_block_share
    # "block" last: with a 0 share the draws are those of the generator before it existed
    kinds = rng.choice(["orbit", "approach", "anywhere", "block"], size=n,
                       p=[cfg.near_orbit_share, cfg.approach_share, anywhere,
                          cfg.orbit_block_share])
    boxes: list[Box] = []
    for kind in kinds:
        for _ in range(cfg.tries):
            box = _draw_box(rng, cfg, scene, str(kind))
            if _fits(box, scene, cfg, jitter, str(kind), line):
                boxes.append(box)
                break
    scene = dataclasses.replace(scene, boxes=tuple(boxes))
    if cfg.appearance:
        scene = with_look(scene, seed, cfg.appearance_share)
    validate(scene)
    return scene


def with_look(scene: SceneConfig, seed: int, share: float = 1.0) -> SceneConfig:
    """``scene`` in a random look (:func:`orbit_sim.appearance.random_appearance` on the
    appearance stream of ``seed``) flown with the appearance tracker, for ``share`` of the
    seeds (decided on a stream of its own); for the others ``scene`` itself."""
    if np.random.default_rng([seed, APPEARANCE_STREAM, 1]).random() >= share:
        return scene
    look = random_appearance(np.random.default_rng([seed, APPEARANCE_STREAM]))
    out = dataclasses.replace(scene, appearance=look,
                              camera=dataclasses.replace(scene.camera, tracker="appearance"))
    if out.calibration_key() != scene.calibration_key():  # another subject body
        out = calibrated(dataclasses.replace(out, calibration=None))
    return out


class SceneSampler:
    """``OrbitEnv(scene_sampler=...)``: a new generated scene per reset, seeded by the env."""

    draws_starts = True
    """Each scene has its own starts: the env starts from one of them."""

    def __init__(self, cfg: GeneratorConfig | None = None) -> None:
        self.cfg = cfg or GeneratorConfig()

    def __call__(self, rng: np.random.Generator) -> SceneConfig:
        """A scene drawn with a seed taken from ``rng`` (the env's ``np_random``)."""
        return generate_scene(int(rng.integers(2**31)), self.cfg)


class LookSampler:
    """``OrbitEnv(scene_sampler=...)``: one fixed scene, in a random look (:func:`with_look`)
    for ``share`` of the resets, seeded by the env: appearance randomisation without
    generated geometry (``orbit train --scene S --random-appearance``). ``shots``, when given,
    draws the scene's shot first (``ShotMix(scene)``: a type with its example command)."""

    draws_starts = False
    """The geometry is the scene's: the env draws the start as without a sampler (on the
    start circle, ``OrbitEnv.random_start``)."""

    def __init__(self, scene: SceneConfig, share: float = 1.0,
                 shots: Callable[[np.random.Generator], SceneConfig] | None = None) -> None:
        self.scene, self.share, self.shots = scene, share, shots

    def __call__(self, rng: np.random.Generator) -> SceneConfig:
        """The scene (its shot drawn by ``shots``) in the look of a seed taken from ``rng``
        (the env's ``np_random``)."""
        scene = self.scene if self.shots is None else self.shots(rng)
        return with_look(scene, int(rng.integers(2**31)), self.share)

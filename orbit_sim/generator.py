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
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from orbit_sim.appearance import random_appearance
from orbit_sim.calibrate import calibrated
from orbit_sim.scene import (
    Box,
    OrbitSpec,
    SceneConfig,
    Target,
    _box_point_distance,
    load_scene,
    validate,
)

APPEARANCE_STREAM = 17
"""Second seed word of the appearance draws: ``default_rng([seed, APPEARANCE_STREAM])``."""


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

    def __post_init__(self) -> None:
        for name in ("box_half_xy", "box_half_z", "radius", "speed", "start_distance", "starts",
                     "jitter"):
            object.__setattr__(self, name, tuple(getattr(self, name)))  # a list from JSON
            low, high = getattr(self, name)
            if not 0 <= low <= high:
                raise ValueError(f"{name} must be a range 0 <= low <= high, got {(low, high)}")
        if self.radius[0] <= 0 or self.starts[0] < 1 or self.max_boxes < 0 or self.tries < 1:
            raise ValueError("radius must be > 0, starts >= 1, max_boxes >= 0 and tries >= 1")
        for name in ("near_orbit_share", "approach_share", "orbit_block_share", "jitter_share",
                     "appearance_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1]")
        if self.near_orbit_share + self.approach_share + self.orbit_block_share > 1.0:
            raise ValueError("near_orbit_share + approach_share + orbit_block_share must be <= 1")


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
                               center=None)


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


def _fits(box: Box, scene: SceneConfig, cfg: GeneratorConfig, jitter: float, kind: str) -> bool:
    slack = jitter * math.sqrt(2.0)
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
    scene = dataclasses.replace(
        base, name=f"gen{seed}", target=Target(position=(float(subject[0]), float(subject[1])),
                                               radius=base.target.radius,
                                               height=base.target.height,
                                               color=base.target.color),
        orbit=shot, starts=_draw_starts(rng, cfg, base, subject), start_altitude=start_alt,
        boxes=(), jitter=jitter)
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
            if _fits(box, scene, cfg, jitter, str(kind)):
                boxes.append(box)
                break
    scene = dataclasses.replace(scene, boxes=tuple(boxes))
    share_draw = np.random.default_rng([seed, APPEARANCE_STREAM, 1]).random()
    if cfg.appearance and share_draw < cfg.appearance_share:
        look = random_appearance(np.random.default_rng([seed, APPEARANCE_STREAM]))
        scene = dataclasses.replace(
            scene, appearance=look,
            camera=dataclasses.replace(scene.camera, tracker="appearance"))
        if scene.calibration_key() != base.calibration_key():  # another subject body
            scene = calibrated(dataclasses.replace(scene, calibration=None))
    validate(scene)
    return scene


class SceneSampler:
    """``OrbitEnv(scene_sampler=...)``: a new generated scene per reset, seeded by the env."""

    def __init__(self, cfg: GeneratorConfig | None = None) -> None:
        self.cfg = cfg or GeneratorConfig()

    def __call__(self, rng: np.random.Generator) -> SceneConfig:
        """A scene drawn with a seed taken from ``rng`` (the env's ``np_random``)."""
        return generate_scene(int(rng.integers(2**31)), self.cfg)

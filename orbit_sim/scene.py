"""Scene description: the world, the orbit shot, the sensors and the reward, loaded from TOML.

A scene file (``orbit_sim/scenes/<name>.toml``) holds everything that defines an experiment
except the learner. Its occlusion calibration (the polynomial p(d) of eq. 12) is read from
``<name>.calibration.json`` next to it when present (written by ``orbit calibrate``); otherwise
it is found by :meth:`SceneConfig.calibration_key` among the shipped and cached fits, or
computed on first use and cached (:func:`orbit_sim.calibrate.calibrated`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from orbit_policy.tracker import KINDS, TrackerConfig
from orbit_sim.appearance import SUBJECTS, AppearanceConfig, with_preset

SCENES_DIR = Path(__file__).parent / "scenes"
SHIPPED_CALIBRATIONS = SCENES_DIR / "calibrations"
"""Shipped p(d) fits, one ``<calibration_key>.json`` each (the paper's camera and subject)."""
DIRECTIONS = ("cw", "ccw")
"""Orbit directions seen from above; PX4's signed radius: cw > 0, ccw < 0."""


class SceneError(ValueError):
    """A scene file is malformed or describes an impossible shot; the message names the field."""


@dataclass(frozen=True)
class Box:
    """A grey, axis-aligned box obstacle standing on the ground."""

    center: tuple[float, float]
    """x, y of the box centre in the odom frame (m)."""
    half_extents: tuple[float, float, float]
    """Half sizes along x, y, z (m); the box spans z in [0, 2 * half_extents[2]]."""

    @property
    def center3(self) -> np.ndarray:
        """Centre of the box in 3D (m)."""
        return np.array([*self.center, self.half_extents[2]])

    @property
    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """The MPC's semi-expert approximation (eqs. 4-5): the sphere through the box corners."""
        return self.center3, float(np.linalg.norm(self.half_extents))


@dataclass(frozen=True)
class Target:
    """The filmed subject: a still, orange, person-sized cylinder."""

    position: tuple[float, float] = (10.0, 10.0)
    """x, y of the subject (m)."""
    radius: float = 0.3
    """Cylinder radius (m)."""
    height: float = 1.8
    """Cylinder height (m)."""
    color: tuple[float, float, float] = (1.0, 0.45, 0.0)
    """RGB colour in [0, 1]; the yaw tracker segments this hue."""

    @property
    def center3(self) -> np.ndarray:
        """Centre of the cylinder in 3D (m)."""
        return np.array([*self.position, self.height / 2])


SUBJECT_PATH_KINDS = ("waypoints", "walk")
"""How a subject moves: along waypoints at a speed, or a seeded random walk."""


@dataclass(frozen=True)
class SubjectPath:
    """How the subject moves (table ``[subject.path]``), kinematically, one step per control
    period (:mod:`orbit_sim.subject`). It starts at ``target.position``."""

    kind: str = "waypoints"
    """``waypoints`` (the polyline from ``target.position`` through ``waypoints``) or ``walk``
    (a random walk drawn from ``seed``)."""
    waypoints: tuple[tuple[float, float], ...] = ()
    """x, y (m) visited in order after ``target.position`` (kind ``waypoints``)."""
    speed: float = 1.5
    """Walking speed along the path (m/s)."""
    loop: bool = False
    """Waypoints: back to ``target.position`` and round again; else stop at the last one."""
    seed: int = 0
    """Seed of the random walk (the same walk in every episode)."""
    heading_deg: float = 0.0
    """Initial heading of the random walk (deg, from +x)."""
    turn_rate_max: float = 0.5
    """Largest turn rate (rad/s): of the random walk, also when it turns away from a box; on
    a waypoint path, how fast it turns to face the next segment (a chase swings round)."""
    margin: float = 1.0
    """Clearance kept between the subject's cylinder and the boxes and arena edges (m): the
    waypoint path is checked at load, the walk turns away before it would come closer."""


@dataclass(frozen=True)
class SubjectConfig:
    """The subject's motion (table ``[subject]``)."""

    path: SubjectPath | None = None
    """Its path (table ``[subject.path]``); None: the subject stands still."""


@dataclass(frozen=True)
class OrbitSpec:
    """The Orbit shot, with PX4 Orbit semantics (signed radius: positive is clockwise)."""

    radius: float = 6.0
    """Signed orbit radius (m): > 0 clockwise, < 0 counter-clockwise seen from above."""
    altitude: float = 2.5
    """Orbit altitude above ground (m)."""
    speed: float = 2.0
    """Requested tangential speed (m/s); limited so that v^2 / |r| <= accel_max."""
    accel_max: float = 2.0
    """Centripetal acceleration limit (m/s^2)."""
    center: tuple[float, float] | None = None
    """Orbit centre x, y (m); None means the target's position."""
    shot: str = "orbit"
    """The shot type (:mod:`orbit_sim.shots`); radius, altitude and speed mean what its module
    says (for the Orbit, the fields above)."""
    params: tuple[tuple[str, float], ...] = ()
    """The shot type's further parameters, as [name, value] pairs."""


@dataclass(frozen=True)
class CameraConfig:
    """The gimballed RGB camera and its image-based yaw tracker."""

    size: int = 84
    """Image width and height (px)."""
    fov_deg: float = 90.0
    """Horizontal and vertical field of view (deg)."""
    pitch_deg: float = -12.0
    """Fixed gimbal pitch (deg, negative looks down)."""
    near: float = 0.1
    """Near clipping plane (m)."""
    far: float = 60.0
    """Far clipping plane (m)."""
    yaw_gain: float = 0.8
    """Share of the measured bearing error to the blob corrected per step."""
    yaw_rate_max: float = 1.2
    """Gimbal yaw rate limit (rad/s)."""
    lost_hold_steps: int = 5
    """Steps the heading is held after the target leaves the image, before scanning."""
    scan_rate: float = 0.4
    """Yaw rate while scanning for a lost target (rad/s)."""
    min_blob_px: int = 2
    """Fewest orange pixels that count as a detection."""
    tracker: str = "color"
    """Yaw tracker: ``color`` (the orange threshold) or ``appearance`` (initialised from the
    operator's box around the subject at shot start; :mod:`orbit_policy.appearance_tracker`)."""

    def tracker_config(self, dt: float) -> TrackerConfig:
        """The onboard tracker's config of this camera, one image every ``dt`` seconds."""
        return TrackerConfig(kind=self.tracker, image_size=self.size, fov_deg=self.fov_deg,
                             yaw_gain=self.yaw_gain, yaw_rate_max=self.yaw_rate_max,
                             lost_hold_steps=self.lost_hold_steps, scan_rate=self.scan_rate,
                             min_blob_px=self.min_blob_px, frame_period=dt)


@dataclass(frozen=True)
class LidarConfig:
    """The 360-degree planar LiDAR, mounted at the UAV's centre."""

    beams: int = 360
    """Number of beams over 360 degrees."""
    range_max: float = 10.0
    """d_max of eq. 11 (m)."""


@dataclass(frozen=True)
class RewardConfig:
    """Coefficients and shape parameters of the reward (eqs. 8-14)."""

    sigma_d: float = 1.0
    """σ_d, orbit tracking weight (paper)."""
    sigma_z: float = 1.0
    """σ_z, altitude band weight (paper)."""
    sigma_obs: float = 0.7
    """σ_obs, LiDAR obstacle weight (paper)."""
    sigma_occ: float = 0.6
    """σ_occ, occlusion weight (paper)."""
    sigma_smooth: float = 0.0
    """σ_smooth; 0 for the paper's main runs, which excluded the term; the smooth run sets 0.2."""
    e_th: float = 9.0
    """e_th of eq. 9 (m^2): beyond a 3 m tracking error r_d is zero."""
    z_min: float = 1.5
    """Lower edge of the altitude band of eq. 10 (m)."""
    z_max: float = 4.0
    """Upper edge of the altitude band of eq. 10 (m)."""
    obs_alpha: float = 5.0
    """The constant a of eq. 11."""
    occ_beta: float = 4.0
    """β of eq. 12 on areas relative to S_actual: full occlusion scores exp(-β)."""
    collision_penalty: float = 5.0
    """Subtracted from the reward of the step that collides or leaves the arena (terminal)."""


@dataclass(frozen=True)
class Calibration:
    """p(d) of eq. 12: the unoccluded target's bounding-box area against distance."""

    coeffs: tuple[float, ...]
    """Polynomial coefficients in u = 1/d, highest power first (numpy.polyval order)."""
    d_range: tuple[float, float]
    """Distances (m) the fit was made over; p is clamped to it."""
    residual_rms: float
    """RMS residual of the fit, in image-area fractions."""

    def area(self, d: float) -> float:
        """S_actual: the expected bounding-box area (fraction of the image) at distance d."""
        d = min(max(d, self.d_range[0]), self.d_range[1])
        return max(float(np.polyval(self.coeffs, 1.0 / d)), 0.0)


@dataclass(frozen=True)
class SceneConfig:
    """A whole scene: world, shot, sensors, reward and episode logic."""

    name: str = "paper"
    """Scene name; the file is scenes/<name>.toml."""
    target: Target = field(default_factory=Target)
    """The filmed subject."""
    boxes: tuple[Box, ...] = ()
    """Grey box obstacles."""
    orbit: OrbitSpec = field(default_factory=OrbitSpec)
    """The Orbit shot."""
    starts: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.0, 20.0))
    """Named start positions x, y (m), all on the start circle around the target."""
    start_altitude: float = 2.5
    """Altitude of every start (m)."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """The camera and its yaw tracker."""
    lidar: LidarConfig = field(default_factory=LidarConfig)
    """The LiDAR."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """The reward."""
    dt: float = 0.4
    """Control period T (s)."""
    max_steps: int = 100
    """Steps per episode before truncation."""
    velocity_limit: tuple[float, float, float] = (3.0, 3.0, 1.5)
    """Action bound per base_link axis (m/s)."""
    uav_radius: float = 0.3
    """Collision radius of the UAV (m)."""
    arena: tuple[float, float, float, float, float] = (-8.0, 28.0, -8.0, 28.0, 8.0)
    """x_min, x_max, y_min, y_max, z_max (m); leaving it ends the episode."""
    jitter: float = 0.0
    """Uniform jitter of box centres on training resets (m)."""
    sphere_margin: float = 0.2
    """Margin added to each bounding sphere handed to the teacher, beyond uav_radius (m)."""
    calibration: Calibration | None = None
    """p(d): from <name>.calibration.json when present, else found by calibration_key()."""
    appearance: AppearanceConfig | None = None
    """How the scene looks (table ``[appearance]``); None: the paper's look, as rendered always."""
    subject: SubjectConfig = field(default_factory=SubjectConfig)
    """How the subject moves (still by default)."""

    @property
    def orbit_center(self) -> np.ndarray:
        """Orbit centre x, y (m)."""
        return np.array(self.orbit.center if self.orbit.center else self.target.position)

    @property
    def start_radius(self) -> float:
        """Radius of the start circle around the orbit centre (m)."""
        return float(np.linalg.norm(np.array(self.starts[0]) - self.orbit_center))

    def spheres(self) -> np.ndarray:
        """Bounding spheres (M, 4: x, y, z, r) of the boxes and the target, for the teacher.

        Each radius is inflated by the UAV's radius and ``sphere_margin``, so that a UAV centre
        on a sphere clears the solid inside it.
        """
        pad = self.uav_radius + self.sphere_margin
        rows = [(*b.bounding_sphere[0], b.bounding_sphere[1] + pad) for b in self.boxes]
        t = self.target
        rows.append((*t.center3, math.hypot(t.radius, t.height / 2) + pad))
        return np.array(rows, dtype=float)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data view, stored in checkpoints and metrics."""
        return dataclasses.asdict(self)

    def with_shot(self, radius: float | None = None, altitude: float | None = None,
                  speed: float | None = None, direction: str | None = None,
                  shot: str | None = None, params: tuple[tuple[str, float], ...] | None = None,
                  ) -> SceneConfig:
        """This scene flying another shot: the ``[orbit]`` table is the default, each given
        field overrides it (``shot``, the type, and its ``params`` too: another type without
        ``params`` takes its defaults); the result is validated (:class:`SceneError` names the
        field).

        ``radius`` is signed as in PX4 (> 0 clockwise); ``direction`` (``cw`` or ``ccw``), when
        given, sets the sign of the (given or default) radius instead.
        """
        o = self.orbit
        r = o.radius if radius is None else float(radius)
        if direction is not None:
            if direction not in DIRECTIONS:
                raise SceneError(f"orbit.direction: must be one of {DIRECTIONS}, "
                                 f"got {direction!r}")
            r = abs(r) if direction == "cw" else -abs(r)
        shot = dataclasses.replace(
            o, radius=r, altitude=o.altitude if altitude is None else float(altitude),
            speed=o.speed if speed is None else float(speed),
            shot=o.shot if shot is None else shot,
            params=(o.params if shot in (None, o.shot) else ()) if params is None else params)
        scene = dataclasses.replace(self, orbit=shot)
        validate(scene)
        return scene

    def with_appearance(self, preset: str) -> SceneConfig:
        """This scene under a named appearance preset (:data:`orbit_sim.appearance.PRESETS`)
        laid over its own ``[appearance]``; when the preset changes the subject's body the p(d)
        fit is the one stored under the new key (None if there is none: the env measures it).
        KeyError names the presets."""
        scene = dataclasses.replace(self, appearance=with_preset(self.appearance, preset))
        _check_appearance(scene.appearance)
        if scene.calibration_key() != self.calibration_key():
            scene = dataclasses.replace(scene, calibration=find_calibration(scene))
        return scene

    def calibration_key(self) -> str:
        """Hash of exactly what p(d) depends on: the camera's size, field of view and pitch,
        the subject's radius, height and body (when not the cylinder), and the altitude band
        the poses are drawn from. Where the subject stands, the boxes, the shot and the rest of
        the appearance do not change it."""
        c, t, r = self.camera, self.target, self.reward
        inputs: dict[str, Any] = {"camera": [int(c.size), float(c.fov_deg), float(c.pitch_deg)],
                                  "target": [float(t.radius), float(t.height)],
                                  "band": [float(r.z_min), float(r.z_max)]}  # 90 = 90.0
        if self.appearance is not None and self.appearance.subject != "cylinder":
            inputs["subject"] = self.appearance.subject
        blob = json.dumps(inputs, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


MAX_COORD = 1e4
"""Largest |coordinate| (m) anywhere in a scene: arena, starts, target, boxes, orbit."""
_SHOWN = 40
"""Characters of a bad value quoted in an error (the file may come from anyone)."""


def _show(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= _SHOWN else text[:_SHOWN] + "..."


def _value(tp: Any, v: Any, where: str) -> Any:
    """``v`` checked against the field type ``tp``: numbers finite, integers whole, arrays of
    the right length (as tuples); a SceneError naming ``where`` otherwise."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (types.UnionType, typing.Union):  # X | None (None only from a dict: no TOML null)
        if v is None:
            return None
        (tp,) = [a for a in args if a is not type(None)]
        return _value(tp, v, where)
    if tp is bool:
        if not isinstance(v, bool):
            raise SceneError(f"{where}: must be true or false, got {_show(v)}")
        return v
    if tp in (float, int):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SceneError(f"{where}: must be a number, got {_show(v)}")
        if tp is int and not isinstance(v, int):
            raise SceneError(f"{where}: must be an integer, got {_show(v)}")
        if not math.isfinite(v):
            raise SceneError(f"{where}: must be finite, got {v}")
        return tp(v)
    if tp is str:
        if not isinstance(v, str):
            raise SceneError(f"{where}: must be a string, got {_show(v)}")
        return v
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise SceneError(f"{where}: must be an array, got {_show(v)}")
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(v)
        elif len(v) != len(args):
            raise SceneError(f"{where}: must have {len(args)} values, got {len(v)}")
        pairs = enumerate(zip(args, v, strict=True))
        return tuple(_value(a, x, f"{where}[{i}]") for i, (a, x) in pairs)
    raise SceneError(f"{where}: cannot be set in a scene file")


def _build(cls: type, data: dict[str, Any], where: str) -> Any:
    """An instance of the scene dataclass ``cls`` from its TOML table, every field type-checked
    (``where``: the table's name in errors, "" for the top level)."""
    if not isinstance(data, dict):
        raise SceneError(f"{where or 'scene'}: must be a table, got {_show(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise SceneError(f"{where or 'scene'}: unknown field(s) {_show(sorted(unknown))}")
    hints = typing.get_type_hints(cls)
    prefix = f"{where}." if where else ""
    for name, f in fields.items():
        if name not in data and f.default is f.default_factory is dataclasses.MISSING:
            raise SceneError(f"{prefix}{name}: missing")
    return cls(**{k: _value(hints[k], v, prefix + k) for k, v in data.items()})


def _check(ok: bool, where: str, rule: str, value: Any) -> None:
    """SceneError ``where: must <rule>, got <value>`` unless ``ok``."""
    if not ok:
        raise SceneError(f"{where}: must {rule}, got {_show(value)}")


def _check_fields(scene: SceneConfig) -> None:
    """Signs, ranges and sizes of the single fields (types and finiteness are _build's)."""
    r, c, t, o = scene.reward, scene.camera, scene.target, scene.orbit
    positive = [
        ("dt", scene.dt), ("max_steps", scene.max_steps), ("uav_radius", scene.uav_radius),
        ("target.radius", t.radius), ("target.height", t.height), ("orbit.speed", o.speed),
        ("orbit.accel_max", o.accel_max), ("camera.size", c.size), ("camera.near", c.near),
        ("camera.yaw_rate_max", c.yaw_rate_max), ("camera.min_blob_px", c.min_blob_px),
        ("lidar.beams", scene.lidar.beams), ("lidar.range_max", scene.lidar.range_max),
        ("reward.e_th", r.e_th),
        *[(f"velocity_limit[{i}]", v) for i, v in enumerate(scene.velocity_limit)],
    ]
    for name, v in positive:
        _check(v > 0, name, "be > 0", v)
    non_negative = [
        ("jitter", scene.jitter), ("sphere_margin", scene.sphere_margin),
        ("camera.yaw_gain", c.yaw_gain), ("camera.lost_hold_steps", c.lost_hold_steps),
        ("camera.scan_rate", c.scan_rate), ("reward.obs_alpha", r.obs_alpha),
        ("reward.occ_beta", r.occ_beta), ("reward.collision_penalty", r.collision_penalty),
    ]
    non_negative += [(f"reward.{f.name}", getattr(r, f.name)) for f in dataclasses.fields(r)
                     if f.name.startswith("sigma_")]
    for name, v in non_negative:
        _check(v >= 0, name, "be >= 0", v)
    for i, v in enumerate(t.color):
        _check(0 <= v <= 1, f"target.color[{i}]", "lie in [0, 1]", v)
    _check(0 < c.fov_deg < 180, "camera.fov_deg", "lie in (0, 180)", c.fov_deg)
    _check(-90 <= c.pitch_deg <= 90, "camera.pitch_deg", "lie in [-90, 90]", c.pitch_deg)
    _check(c.far > c.near, "camera.far", "be > camera.near", c.far)
    _check(c.tracker in KINDS, "camera.tracker", f"be one of {KINDS}", c.tracker)
    if scene.appearance is not None:
        _check_appearance(scene.appearance)
    _check(r.z_min < r.z_max, "reward.z_max", "be > reward.z_min", r.z_max)
    x0, x1, y0, y1, z1 = scene.arena
    for i, v in enumerate(scene.arena):
        _check(abs(v) <= MAX_COORD, f"arena[{i}]", f"lie in [-{MAX_COORD:g}, {MAX_COORD:g}] m",
               v)
    _check(x0 < x1, "arena[1]", "be > arena[0] (x_max > x_min)", x1)
    _check(y0 < y1, "arena[3]", "be > arena[2] (y_max > y_min)", y1)
    _check(z1 > r.z_max, "arena[4]", "be > reward.z_max (the ceiling above the band)", z1)
    points = [("target.position", t.position),
              *[(f"starts[{j}]", s) for j, s in enumerate(scene.starts)],
              *[(f"boxes[{i}].center", b.center) for i, b in enumerate(scene.boxes)]]
    if o.center is not None:
        points.append(("orbit.center", o.center))
    for name, (x, y) in points:
        _check(x0 <= x <= x1 and y0 <= y <= y1, name, f"lie inside the arena {scene.arena}",
               (x, y))
    _check(abs(o.radius) <= MAX_COORD, "orbit.radius",
           f"lie in [-{MAX_COORD:g}, {MAX_COORD:g}] m", o.radius)


def _check_appearance(a: AppearanceConfig) -> None:
    """Ranges of the ``[appearance]`` fields."""
    _check(a.subject in SUBJECTS, "appearance.subject", f"be one of {SUBJECTS}", a.subject)
    colors = [(f"subject_colors[{i}]", c) for i, c in enumerate(a.subject_colors)]
    colors += [(f"box_colors[{i}]", c) for i, c in enumerate(a.box_colors)]
    colors += [(n, getattr(a, n)) for n in ("ground_color", "sky_color", "light_color")
               if getattr(a, n) is not None]
    for name, c in colors:
        _check(all(0 <= v <= 1 for v in c), f"appearance.{name}", "lie in [0, 1]", c)
    for name in ("ground_texture", "distractor_subject_share"):
        _check(0 <= getattr(a, name) <= 1, f"appearance.{name}", "lie in [0, 1]",
               getattr(a, name))
    for name in ("ground_tile", "exposure"):
        _check(getattr(a, name) > 0, f"appearance.{name}", "be > 0", getattr(a, name))
    for name in ("light_ambient", "light_diffuse", "light_specular", "light_distance"):
        v = getattr(a, name)
        _check(v is None or v >= 0, f"appearance.{name}", "be >= 0", v)
    _check(all(g > 0 for g in a.white_balance), "appearance.white_balance", "be > 0",
           a.white_balance)
    _check(a.noise_std >= 0, "appearance.noise_std", "be >= 0", a.noise_std)
    _check(a.blur == 0 or (a.blur > 0 and a.blur % 2 == 1), "appearance.blur",
           "be 0 or an odd kernel side", a.blur)
    _check(0 <= a.distractors <= 50, "appearance.distractors", "lie in [0, 50]", a.distractors)


def validate(scene: SceneConfig) -> None:
    """Reject scenes that describe an impossible shot; every error names the field."""
    _check_fields(scene)
    _check_subject(scene)
    o = scene.orbit
    if o.shot != "orbit":
        _check_shot(scene)
        _check_episode(scene)
        return
    if o.radius == 0:
        raise SceneError("orbit.radius: must be non-zero (its sign is the direction)")
    if o.speed <= 0:
        raise SceneError("orbit.speed: must be > 0")
    if o.accel_max <= 0:
        raise SceneError("orbit.accel_max: must be > 0")
    if o.speed**2 / abs(o.radius) > o.accel_max + 1e-9:
        raise SceneError(
            f"orbit.speed: v^2/r = {o.speed**2 / abs(o.radius):.2f} m/s^2 exceeds "
            f"orbit.accel_max = {o.accel_max} "
            f"(max speed {math.sqrt(o.accel_max * abs(o.radius)):.2f} m/s)")
    r = scene.reward
    if not r.z_min < o.altitude < r.z_max:
        raise SceneError("orbit.altitude: must lie inside the band (reward.z_min, reward.z_max)")
    if o.params:
        raise SceneError(f"orbit.params: the Orbit takes none, got {_show(o.params)}")
    _check_episode(scene)
    if np.linalg.norm(np.array(scene.starts[0]) - scene.orbit_center) < abs(o.radius) * 0.5:
        raise SceneError("starts: the start circle is too close to the target")
    if scene.subject.path is not None:
        _check_shot(scene)


def _check_shot(scene: SceneConfig) -> None:
    """The checks of the shot's module (all of an Orbit's but one are made above: its speed
    plus the subject's, checked here only when the subject moves)."""
    from orbit_policy.shot import ShotCommand
    from orbit_sim.shots import get_shot

    o = scene.orbit
    try:
        shot = get_shot(o.shot)
        problem = shot.problem(ShotCommand(o.radius, o.altitude, o.speed, o.shot, o.params),
                               scene)
    except (KeyError, ValueError) as exc:  # a KeyError's str() quotes its message
        raise SceneError(f"orbit.shot: {str(exc.args[0])[:200]}") from None
    if problem:
        raise SceneError(f"orbit.{problem}")


def _check_episode(scene: SceneConfig) -> None:
    """The start altitude, the episode's fields, the starts and the boxes."""
    r = scene.reward
    if not r.z_min < scene.start_altitude < r.z_max:
        raise SceneError("start_altitude: must lie inside the band (reward.z_min, reward.z_max)")
    if scene.dt <= 0:
        raise SceneError("dt: must be > 0")
    if scene.max_steps <= 0:
        raise SceneError("max_steps: must be > 0")
    if min(scene.velocity_limit) <= 0:
        raise SceneError("velocity_limit: every component must be > 0")
    if not scene.starts:
        raise SceneError("starts: at least one start is needed")
    radii = [np.linalg.norm(np.array(s) - scene.orbit_center) for s in scene.starts]
    if max(radii) - min(radii) > 1e-3:
        raise SceneError(f"starts: all must lie on one circle around the target, radii {radii}")
    x0, x1, y0, y1, _ = scene.arena
    for i, b in enumerate(scene.boxes):
        if min(b.half_extents) <= 0:
            raise SceneError(f"boxes[{i}].half_extents: must be > 0")
        gap_t = _box_point_distance(b, np.array([*scene.target.position, 0.0]), planar=True)
        if gap_t < scene.target.radius + scene.uav_radius:
            raise SceneError(f"boxes[{i}]: overlaps the target at {scene.target.position}")
        for j, s in enumerate(scene.starts):
            p = np.array([*s, scene.start_altitude])
            if _box_point_distance(b, p) < 2 * scene.uav_radius:
                raise SceneError(f"boxes[{i}]: overlaps starts[{j}] = {s}")
    for j, s in enumerate(scene.starts):
        if not (x0 < s[0] < x1 and y0 < s[1] < y1):
            raise SceneError(f"starts[{j}]: outside the arena {scene.arena}")


PATH_SAMPLE_M = 0.05
"""Spacing (m) at which a waypoint path is checked against the boxes."""


def with_box_offsets(scene: SceneConfig, offsets: np.ndarray) -> SceneConfig:
    """``scene`` with each box's centre moved by its x, y ``offsets`` (B, 2): a jittered
    training reset's boxes."""
    boxes = tuple(dataclasses.replace(b, center=tuple(float(v) for v in np.add(b.center, o)))
                  for b, o in zip(scene.boxes, np.asarray(offsets, float), strict=True))
    return dataclasses.replace(scene, boxes=boxes)


def subject_clearance(scene: SceneConfig, xy: np.ndarray) -> np.ndarray:
    """Planar gap (m) between the subject's cylinder centred at each point of ``xy`` (S, 2)
    and the nearest box or arena edge, (S,); negative when it overlaps one."""
    p = np.asarray(xy, float).reshape(-1, 2)
    x0, x1, y0, y1, _ = scene.arena
    gap = np.min([p[:, 0] - x0, x1 - p[:, 0], p[:, 1] - y0, y1 - p[:, 1]], axis=0)
    for b in scene.boxes:
        half = np.asarray(b.half_extents[:2])
        out = np.maximum(np.abs(p - np.asarray(b.center)) - half, 0.0)
        inside = np.min(half - np.abs(p - np.asarray(b.center)), axis=1)
        gap = np.minimum(gap, np.where(inside > 0, -inside, np.linalg.norm(out, axis=1)))
    return gap - scene.target.radius


def _check_subject(scene: SceneConfig) -> None:
    """The subject's path: its fields, and a waypoint path keeping ``margin`` from the boxes
    and the arena edges all along (a walk turns away by itself, from a clear start)."""
    path = scene.subject.path
    if path is None:
        return
    _check(path.kind in SUBJECT_PATH_KINDS, "subject.path.kind", f"be one of "
           f"{SUBJECT_PATH_KINDS}", path.kind)
    for name in ("speed", "turn_rate_max"):
        _check(getattr(path, name) > 0, f"subject.path.{name}", "be > 0", getattr(path, name))
    _check(path.margin >= 0, "subject.path.margin", "be >= 0", path.margin)
    points = [scene.target.position, *path.waypoints]
    if path.kind == "waypoints":
        from orbit_sim.subject import path_samples

        _check(len(path.waypoints) > 0, "subject.path.waypoints", "name at least one point",
               path.waypoints)
        closed = [*points, points[0]] if path.loop else points
        for i, (a, b) in enumerate(itertools.pairwise(closed)):
            _check(math.dist(a, b) > 0, f"subject.path.waypoints[{i}]",
                   "differ from the point before it", b)
        line = path_samples(np.array(points), path.loop, path.speed / path.turn_rate_max,
                            PATH_SAMPLE_M)
        gap = subject_clearance(scene, line)
        j = int(np.argmin(gap))
        _check(gap[j] >= path.margin, "subject.path.waypoints",
               f"keep subject.path.margin = {path.margin:g} m from the boxes and the arena "
               f"edges all along (closest {gap[j]:.2f} m at {np.round(line[j], 2).tolist()})",
               path.waypoints)
    _check(subject_clearance(scene, np.asarray(points[0]))[0] >= path.margin,
           "target.position", f"keep subject.path.margin = {path.margin:g} m from the boxes "
           "and the arena edges (its path starts there)", points[0])


def _box_point_distance(b: Box, p: np.ndarray, planar: bool = False) -> float:
    lo = np.array([b.center[0] - b.half_extents[0], b.center[1] - b.half_extents[1], 0.0])
    hi = np.array([b.center[0] + b.half_extents[0], b.center[1] + b.half_extents[1],
                   2 * b.half_extents[2]])
    gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    return float(np.linalg.norm(gap[:2] if planar else gap))


def scene_path(name_or_path: str | Path) -> Path:
    """The TOML file of a scene given by name (``paper``) or path."""
    p = Path(name_or_path)
    if p.suffix == ".toml":
        return p
    return SCENES_DIR / f"{name_or_path}.toml"


def calibration_path(scene_file: Path) -> Path:
    """Where the p(d) fit of a scene file is stored."""
    return scene_file.with_suffix(".calibration.json")


def load_scene(name_or_path: str | Path = "paper", calibrated: bool = True) -> SceneConfig:
    """Load, build and validate a scene; with ``calibrated`` its p(d) fit is attached: the
    file next to it, else by key (:func:`orbit_sim.calibrate.calibrated`)."""
    path = scene_path(name_or_path)
    if not path.exists():
        raise SceneError(f"scene file {path} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: not valid TOML: {e}") from e
    return scene_from_dict(data, path, calibrated)


def scene_from_dict(data: dict[str, Any], path: Path | None = None,
                    calibrated: bool = False) -> SceneConfig:
    """Build and validate a scene from its TOML table structure."""
    data = dict(data)
    try:
        sub = {
            "target": _build(Target, data.pop("target", {}), "target"),
            "orbit": _build(OrbitSpec, data.pop("orbit", {}), "orbit"),
            "camera": _build(CameraConfig, data.pop("camera", {}), "camera"),
            "lidar": _build(LidarConfig, data.pop("lidar", {}), "lidar"),
            "reward": _build(RewardConfig, data.pop("reward", {}), "reward"),
            "boxes": tuple(_build(Box, b, f"boxes[{i}]")
                           for i, b in enumerate(data.pop("boxes", []))),
        }
        look = data.pop("appearance", None)  # None from to_dict(): today's look
        if look is not None:
            sub["appearance"] = _build(AppearanceConfig, look, "appearance")
        sub["subject"] = _subject(data.pop("subject", {}))
        scene = _build(SceneConfig, data, "")
    except TypeError as e:
        raise SceneError(f"{path}: {e}") from e
    scene = dataclasses.replace(scene, **sub)
    validate(scene)
    if path is not None:
        cal = calibration_path(path)
        if cal.exists():
            scene = dataclasses.replace(scene, calibration=load_calibration(cal))
        elif calibrated:
            from orbit_sim.calibrate import calibrated as with_calibration

            scene = with_calibration(scene)
    return scene


def _subject(data: Any) -> SubjectConfig:
    """The ``[subject]`` table (its ``path`` a table or, from ``to_dict()``, None)."""
    if not isinstance(data, dict):
        raise SceneError(f"subject: must be a table, got {_show(data)}")
    data = dict(data)
    path = data.pop("path", None)
    _build(SubjectConfig, data, "subject")  # no other field: names an unknown one
    return SubjectConfig(None if path is None else _build(SubjectPath, path, "subject.path"))


def calibration_cache_dir() -> Path:
    """Where p(d) fits computed on first use are kept: ``$ORBIT_CACHE_DIR/calibrations``,
    else ``$XDG_CACHE_HOME/orbit/calibrations``, else ``~/.cache/orbit/calibrations``."""
    root = os.environ.get("ORBIT_CACHE_DIR")
    if not root:
        root = str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "orbit")
    return Path(root) / "calibrations"


def find_calibration(scene: SceneConfig) -> Calibration | None:
    """The p(d) fit stored under the scene's :meth:`SceneConfig.calibration_key`, shipped
    (``orbit_sim/scenes/calibrations``) or cached (:func:`calibration_cache_dir`); else None."""
    name = f"{scene.calibration_key()}.json"
    for folder in (SHIPPED_CALIBRATIONS, calibration_cache_dir()):
        if (folder / name).exists():
            return load_calibration(folder / name)
    return None


def load_calibration(path: Path) -> Calibration:
    """Read a p(d) fit written by ``orbit calibrate``."""
    d = json.loads(path.read_text())
    return Calibration(coeffs=tuple(d["coeffs"]), d_range=tuple(d["d_range"]),
                       residual_rms=float(d["residual_rms"]))


def scene_to_toml(scene: SceneConfig, header: str = "") -> str:
    """The scene as a scene file that :func:`load_scene` reads back to an equal scene (its
    calibration aside, which is found by key); ``header`` becomes leading comment lines."""
    data = scene.to_dict()
    data.pop("calibration")
    tables = {k: data.pop(k) for k in ("target", "orbit", "camera", "lidar", "reward")}
    orbit = tables["orbit"]  # an Orbit's file stays as before the shot types
    if orbit["shot"] == "orbit":
        del orbit["shot"]
    if not orbit["params"]:
        del orbit["params"]
    look = data.pop("appearance")
    if look is not None:
        tables["appearance"] = look
    path = data.pop("subject")["path"]
    if path is not None:
        tables["subject.path"] = path
    boxes = data.pop("boxes")
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    lines += _toml_pairs(data)
    for name, table in tables.items():
        lines += ["", f"[{name}]", *_toml_pairs(table)]
    for b in boxes:
        lines += ["", "[[boxes]]", *_toml_pairs(b)]
    return "\n".join(lines) + "\n"


def _toml_pairs(table: dict[str, Any]) -> list[str]:
    return [f"{k} = {_toml_value(v)}" for k, v in table.items() if v is not None]


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return str(v)

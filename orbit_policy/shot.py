"""How far the UAV is behind the Orbit reference, from what the UAV itself knows.

Onboard code (standard library only): the simulator hands this estimate to the policy as
``obs["shot_lag"]``, and the policy node computes it from /odom and the shot clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from orbit_msgs_py.stamp_join import StampJoin


def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi)."""
    return (a + math.pi) % math.tau - math.pi


def orbit_omega(radius: float, speed: float, accel_max: float) -> float:
    """Signed angular speed (rad/s, > 0 counter-clockwise) of an Orbit of signed ``radius``
    (m, > 0 clockwise as in PX4) at tangential ``speed`` limited by v^2 / |r| <= accel_max."""
    r = abs(radius)
    return (-1.0 if radius > 0 else 1.0) * min(speed, math.sqrt(accel_max * r)) / r


SHOT_STARTS = ("step_info", "first_image")
"""When an onboard node starts a shot: at the sim's step 0 (``/orbit/step_info``), or at the
first image of a stream (a drone; :class:`ShotLagJoin`)."""
SHOT_TYPES = ("orbit",)
"""The built-in shot types of the command before any is registered (see :data:`SHOT_PARAMS`)."""
SHOT_PARAMS: dict[str, dict[str, float]] = {"orbit": {}}
"""Shot type -> its parameters beyond radius, altitude and speed, with their defaults: the
types a command may name. :func:`orbit_sim.shots.register` adds one with its module."""


def register_shot_type(name: str, params: dict[str, float]) -> None:
    """Let commands name shot type ``name`` with these extra parameters (and defaults)."""
    SHOT_PARAMS[name] = dict(params)


@dataclass(frozen=True)
class ShotCommand:
    """The operator's shot command, what the drone is told at flight time (PX4 Orbit style).

    Onboard input: the policy may take it (``PolicyConfig.inputs``), and the sim and the
    teacher fly the reference it defines. Checked here for what needs no scene (finite, signs);
    the scene checks the rest (v^2 / |r| <= accel_max, altitude inside the band).

    Like a MAVLink command, the three numbers mean what the shot type says (its module in
    :mod:`orbit_sim.shots`): for the Orbit the signed radius, the altitude and the tangential
    speed. ``params`` holds the type's further named parameters that differ from their
    defaults; an Orbit has none, so an Orbit command is exactly today's.
    """

    radius: float
    """Signed radius (m), PX4 semantics: > 0 clockwise, < 0 counter-clockwise from above."""
    altitude: float
    """Altitude above ground (m)."""
    speed: float
    """Requested tangential speed (m/s)."""
    shot: str = "orbit"
    """The shot type, a key of :data:`SHOT_PARAMS`."""
    params: tuple[tuple[str, float], ...] = ()
    """The type's further parameters (name, value), sorted by name; a value equal to its
    default is dropped, so one command has one form."""

    def __post_init__(self) -> None:
        if self.shot not in SHOT_PARAMS:
            raise ValueError(f"shot: must be one of {tuple(SHOT_PARAMS)}, got "
                             f"{str(self.shot)[:40]!r}")
        defaults = SHOT_PARAMS[self.shot]
        given = dict(self.params)
        unknown = sorted(set(given) - set(defaults))
        if unknown or len(given) != len(self.params):
            raise ValueError(f"params: {self.shot} takes {sorted(defaults)} once each, got "
                             f"{str([k for k, _ in self.params])[:80]}")
        numbers = [(n, getattr(self, n)) for n in ("radius", "altitude", "speed")]
        for name, value in numbers + list(given.items()):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{name}: must be a number, got {str(value)[:40]!r}")
            if not math.isfinite(value):
                raise ValueError(f"{name}: must be finite, got {value!r}")
        object.__setattr__(self, "params", tuple(sorted(
            (k, float(v)) for k, v in given.items() if float(v) != defaults[k])))
        if self.radius == 0.0:
            raise ValueError("radius: must be non-zero (its sign is the direction)")
        if self.altitude <= 0.0 or self.speed <= 0.0:
            raise ValueError(f"altitude and speed must be > 0, got {self.altitude}, "
                             f"{self.speed}")

    def param(self, name: str) -> float:
        """The value of the type's further parameter ``name`` (its default if not given)."""
        return dict(self.params).get(name, SHOT_PARAMS[self.shot][name])

    def vector(self) -> tuple[float, float, float]:
        """``obs["shot"]``: signed radius, altitude, speed."""
        return (float(self.radius), float(self.altitude), float(self.speed))


ShotDeclaration = tuple[tuple[str, tuple[tuple[str, float], ...]], ...]
"""The shot types a policy tells apart (``PolicyConfig.shots``): each type's name with its
further parameters and their defaults, in the type's declared order."""


def shot_declaration(types: Any) -> ShotDeclaration:
    """``types`` (a mapping type -> {param: default}, or its tuple form) as a
    :data:`ShotDeclaration`; ValueError naming what is wrong."""
    items = types.items() if isinstance(types, Mapping) else types
    out = []
    try:
        for name, params in items:
            pairs = params.items() if isinstance(params, Mapping) else params
            out.append((str(name), tuple((str(k), float(v)) for k, v in pairs)))
    except (TypeError, ValueError):
        raise ValueError(f"shots must map shot types to their parameters' defaults, got "
                         f"{str(types)[:80]}") from None
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise ValueError(f"shots repeat a type: {names}")
    for name, params in out:
        keys = [k for k, _ in params]
        if len(set(keys)) != len(keys) or not all(math.isfinite(v) for _, v in params):
            raise ValueError(f"shots: {name}'s parameters must be distinct with finite "
                             f"defaults, got {params}")
    return tuple(out)


def shot_type_size(shots: ShotDeclaration) -> int:
    """Length of ``obs["shot_type"]``: one per type, then the longest parameter list."""
    return len(shots) + max((len(p) for _, p in shots), default=0)


def declared_problem(cmd: ShotCommand, shots: ShotDeclaration) -> str | None:
    """Why a policy declaring ``shots`` cannot take ``cmd`` (a type or parameter it does not
    know); None when it can."""
    declared = dict(shots)
    if cmd.shot not in declared:
        return f"shot: the policy knows {list(declared)}, not {cmd.shot!r}"
    unknown = sorted({k for k, _ in cmd.params} - {k for k, _ in declared[cmd.shot]})
    if unknown:
        return f"params: the policy's {cmd.shot} takes no {unknown}"
    return None


def shot_type_vector(cmd: ShotCommand, shots: ShotDeclaration) -> tuple[float, ...]:
    """``obs["shot_type"]`` of ``cmd`` for a policy declaring ``shots``: one-hot over the
    types, then the type's parameters in its declared order (a parameter the command leaves
    out at the declared default), zero-padded; ValueError if ``cmd`` is not declared."""
    problem = declared_problem(cmd, shots)
    if problem is not None:
        raise ValueError(problem)
    names = [n for n, _ in shots]
    given = dict(cmd.params)
    params = [given.get(k, default) for k, default in dict(shots)[cmd.shot]]
    onehot = [1.0 if n == cmd.shot else 0.0 for n in names]
    return tuple(onehot + params + [0.0] * (shot_type_size(shots) - len(names) - len(params)))


def declare_shot_types(shots: ShotDeclaration) -> None:
    """Let commands name the types of ``shots`` (an onboard node knows no shot module: its
    policy's declaration is what it can decode); ValueError if a type is already known with
    other parameters."""
    for name, params in shots:
        known = SHOT_PARAMS.get(name)
        if known is None:
            register_shot_type(name, dict(params))
        elif tuple(known.items()) != params:
            raise ValueError(f"shot {name}: the policy declares {dict(params)}, this process "
                             f"knows {known}")


def shot_problem(cmd: ShotCommand, accel_max: float, z_min: float, z_max: float) -> str | None:
    """Why a scene with centripetal limit ``accel_max`` and altitude band (z_min, z_max)
    cannot fly ``cmd`` (the checks of ``orbit_sim.scene.validate``; the centripetal one for an
    Orbit only); None when it can."""
    if cmd.shot == "orbit" and cmd.speed**2 / abs(cmd.radius) > accel_max + 1e-9:
        return (f"speed: v^2/r = {cmd.speed**2 / abs(cmd.radius):.2f} m/s^2 exceeds accel_max "
                f"= {accel_max:g}")
    if not z_min < cmd.altitude < z_max:
        return f"altitude: {cmd.altitude:g} m is outside the band ({z_min:g}, {z_max:g})"
    return None


@dataclass
class ShotProgress:
    """Onboard estimate of the phase lag of the Orbit reference q_d(t) (eqs. 8-9).

    The reference starts on the UAV's bearing around the subject and circles at ``omega``
    whatever the UAV does. With the camera on the subject, the UAV's bearing changes as the
    camera heading does, so the angle by which q_d(t) is ahead of the UAV is about
    ``omega * t`` minus the heading turned since the shot started: the shot clock and the
    camera heading, without the subject's position. (`orbit imitate --oracle` shows the
    teacher's action hinges on this lag, which no single image shows.)
    """

    omega: float
    """Signed angular speed of the reference (rad/s), > 0 counter-clockwise."""
    turned: float = field(default=0.0, init=False)
    """Heading turned since the shot started (rad, unwrapped)."""
    _last: float | None = field(default=None, init=False, repr=False)

    def reset(self, heading: float) -> None:
        """The shot starts with the camera at ``heading`` (rad)."""
        self.turned, self._last = 0.0, heading

    def restart(self) -> None:
        """A new shot starts at the last heading given."""
        if self._last is None:
            raise RuntimeError("call reset(heading) when the shot starts")
        self.turned = 0.0

    def update(self, heading: float) -> None:
        """The camera heading (rad) at the next step; turns of more than pi per step alias."""
        if self._last is None:
            raise RuntimeError("call reset(heading) when the shot starts")
        self.turned += wrap_angle(heading - self._last)
        self._last = heading

    def lag(self, t: float) -> float:
        """Estimated phase lag (rad, wrapped) at ``t`` seconds into the shot."""
        return wrap_angle(self.omega * t - self.turned)


@dataclass(frozen=True)
class LaggedImage:
    """An image ready to act on, with the shot lag of its stamp."""

    ns: int
    """The stamp (int ns)."""
    image: Any
    """What was passed as the image part (the node's decoded image and receipt time)."""
    lag: float
    """Estimated phase lag at the stamp (rad)."""
    shot_started: bool
    """This stamp starts a shot (the recurrent state should start afresh)."""
    joined_mid_shot: bool = False
    """The first stamp seen was not a shot's step 0: the lag counts from here."""
    odom: Any = None
    """The odometry part of the stamp, when one was given."""


@dataclass
class ShotLagJoin:
    """Joins each image with the heading (and, in the sim, the step index) of its stamp, in
    any arrival order, and gives its shot lag: the onboard half of the policy node.

    A shot starts at step 0 when steps are given (``wait_for_step``), else at the first image
    of a stream: the first one, one older than the last (a restarted source), or the next after
    :meth:`new_stream` (the node's failsafe); and at the next stamp after :meth:`new_shot` (a
    new shot command). With steps, each stamp's ``shot`` part (the sim's shot counter and the
    shot's omega, from the step info) sets omega, and a changed counter means the sim started
    a new shot at the previous stamp, where the lag restarts. At most ``max_pending`` stamps
    are kept (:class:`~orbit_msgs_py.stamp_join.StampJoin`, any part for an older stamp than
    the last joined one meaning a restarted source). An ``odom`` part (the node's decoded
    odometry) is carried with its stamp for the policy's odometry inputs.
    """

    omega: float
    """Signed angular speed of the reference (rad/s), > 0 counter-clockwise."""
    wait_for_step: bool
    """Each stamp also waits for its step index, and shots start at step 0."""
    max_pending: int = 16
    progress: ShotProgress = field(init=False)
    stamps: StampJoin = field(init=False, repr=False)
    _last_ns: int = field(default=-1, init=False, repr=False)
    _shot_ns: int | None = field(default=None, init=False, repr=False)
    _fresh: bool = field(default=True, init=False, repr=False)
    _new_shot: bool = field(default=False, init=False, repr=False)
    _count: int | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.progress = ShotProgress(self.omega)
        self.stamps = StampJoin(("image", "heading", "step") if self.wait_for_step
                                else ("image", "heading"), self.max_pending)

    def new_stream(self) -> None:
        """The image stream broke off (failsafe): without step indices, the next image
        starts a shot."""
        self._fresh = True

    def new_shot(self, omega: float) -> None:
        """A new shot command of angular speed ``omega``: the next complete stamp starts it."""
        self.omega = self.progress.omega = omega
        self._new_shot = True

    def add(self, ns: int, *, image: Any = None, heading: float | None = None,
            step: int | None = None, odom: Any = None,
            shot: tuple[int, float] | None = None) -> LaggedImage | None:
        """Store the given parts of stamp ``ns``; the stamp's image and lag once it is
        complete (each stamp once), else None."""
        self.stamps.add(ns, image=image, heading=heading, step=step, odom=odom, shot=shot)
        if not self.stamps.ready(ns):
            return None
        return self._lagged(ns, self.stamps.take(ns))

    def _lagged(self, ns: int, parts: dict[str, Any]) -> LaggedImage:
        step, heading = parts.get("step"), parts["heading"]
        count, omega = parts.get("shot", (None, None))
        if omega is not None:
            self.omega = self.progress.omega = omega
        fresh = self._fresh or ns < self._last_ns
        started = step == 0 or (step is None and fresh) or self._new_shot
        mid_shot = not started and (self._shot_ns is None or ns < self._shot_ns)
        changed = (not (started or mid_shot) and None not in (count, self._count)
                   and count != self._count)
        if started or mid_shot:
            self.progress.reset(heading)
            self._shot_ns = ns
        else:
            if changed:  # the sim started it at the previous stamp
                self.progress.restart()
                self._shot_ns = self._last_ns
            self.progress.update(heading)
        self._last_ns, self._fresh, self._new_shot, self._count = ns, False, False, count
        lag = self.progress.lag((ns - self._shot_ns) / 1e9)
        return LaggedImage(ns, parts["image"], lag, started or changed, mid_shot,
                           parts.get("odom"))

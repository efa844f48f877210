"""The onboard LiDAR collision shield: limit a velocity command so the UAV keeps its clearance.

PX4 Collision Prevention (CP_DIST) semantics, for a horizontal 360-degree LiDAR in base_link:
for every return within reach, only the velocity component toward that return is limited, so
that flying the command for one control period plus a margin keeps at least ``clearance``
from it; the components tangential to it are kept. The vertical velocity is limited the same
way by the altitude floor and ceiling. A stale scan (or none yet) or an unknown altitude means
hover.

A horizontal LiDAR sees nothing below its plane: once the UAV has climbed above a box, the box
top is invisible to it, yet the UAV's own radius still reaches it. So the shield remembers the
returns of the last ``memory`` seconds in the odometry frame (:class:`ReturnMemory`) and keeps
those the current scan passes over as obstacles while their tops may still reach the UAV, and
keeps the UAV above them (see :class:`ReturnMemory`).

The shield never adds velocity of its own: the result is never faster than the command
(``removed >= 0``).

The shield node's inputs (:class:`ShieldInputs`): an input's age is the longer of its stamp
age (the node clock's now minus its header stamp) and its receipt age (the steady clock's now
minus when it arrived), so a dead source, a stopped clock (sim time before the first
``/clock`` or after the sim stalls) and a skewed one all make it stale; a message stamped more
than ``future_tolerance`` ahead of the node clock is refused. Each scan is paired with the
odometry of its exact stamp (:class:`~orbit_msgs_py.stamp_join.StampJoin`), in either arrival
order, for the memory.

Onboard code: numpy and the standard library only (no ROS, simulator, MPC or torch), so the
shield node and ``orbit eval --shield`` run the same code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from orbit_msgs_py.names import STEP_S
from orbit_msgs_py.stamp_join import StampJoin

PASSES = 8
"""Passes before the final scaling (2-D: they converge in a few)."""
SURFACE_GAP = 0.5
"""Longest chord (m) between the two neighbours of a return for them to count as one surface."""
TOLERANCE = 1e-9
"""Excess toward a return (m/s) and change of the command (m/s) that count as none."""
SEEN_TOLERANCE = 0.2
"""A remembered return counts as seen by the current scan if a beam next to its bearing ends
at most this much (m) beyond it."""
ODOM_JUMP = 5.0
"""An odometry jump (m) between two remembered scans: odometry was reset; forget them."""


@dataclass(frozen=True)
class ShieldConfig:
    """Parameters of the collision shield (the shield node's ROS parameters, same defaults)."""

    enabled: bool = True
    """False passes every command through unchanged (for comparisons)."""
    clearance: float = 0.8
    """Minimum distance (m) to keep from every LiDAR return, measured from the LiDAR (the UAV
    centre); the UAV's own radius is part of it."""
    margin: float = 0.1
    """Time (s) beyond one control period that a command must be safe for (latency, a late
    next command)."""
    period: float = STEP_S
    """Control period (s): how long a command is held (the default scene's ``dt``; ``orbit
    launch`` gives the shield node the sim scene's)."""
    floor: float = 1.0
    """Lowest altitude (m, odom z) the command may descend to."""
    ceiling: float = 7.0
    """Highest altitude (m, odom z) the command may climb to."""
    scan_timeout: float = 1.0
    """A scan (or altitude) older than this (s) is stale: the shield commands hover. Older by
    its stamp (node clock) or by its arrival (steady clock), see :class:`Received`; a
    lockstep sim, whose clock stops while it waits for the policy, must re-publish the
    waiting step more often (its ``lockstep_resend``)."""
    future_tolerance: float = STEP_S
    """How far (s) a scan's or odometry's stamp may be ahead of the node clock (clock skew;
    one sim step: a step's ``/clock`` may arrive after its scan; ``orbit launch`` gives the
    shield node the sim scene's ``dt``); one further ahead is
    dropped as invalid (so is every stamped message before a sim's first ``/clock``, while
    the node clock reads 0)."""
    beams: int = 360
    """Beams a scan must have (the node drops other scans as malformed)."""
    uav_radius: float = 0.3
    """The UAV's collision radius (m): a remembered return below the LiDAR plane counts while
    its top may be less than this below the UAV's centre."""
    memory: float = 10.0
    """How long (s, scan stamps) returns are remembered in the odometry frame, so that an
    obstacle which has dropped below the LiDAR plane (a box the UAV climbed above) still
    limits the command; 0 forgets every scan at once."""

    def __post_init__(self) -> None:
        if not (self.clearance > 0 and self.margin >= 0 and self.period > 0
                and self.scan_timeout > 0 and self.beams > 0 and self.memory >= 0
                and self.future_tolerance >= 0 and 0 <= self.uav_radius < self.clearance):
            raise ValueError(f"shield: clearance, period, scan_timeout, beams > 0; margin, "
                             f"memory, future_tolerance >= 0; 0 <= uav_radius < clearance "
                             f"(got {self})")
        if not self.floor < self.ceiling:
            raise ValueError(f"shield: floor {self.floor} must be below ceiling {self.ceiling}")

    @property
    def horizon(self) -> float:
        """``period + margin`` (s): how long a command must keep the clearance."""
        return self.period + self.margin


@dataclass(frozen=True)
class ShieldResult:
    """The limited command and what the shield did to it."""

    velocity: np.ndarray
    """The limited base_link velocity (3,), m/s."""
    changed: bool
    """Whether it differs from the command."""
    removed: float
    """Speed removed, ``|command| - |velocity|`` (m/s, >= 0)."""
    reason: str
    """``clear``, ``disabled``, ``no scan``, ``stale scan``, ``no altitude``, or the limits that
    acted joined by ``+`` (``obstacle``, ``floor``, ``below``: over a remembered return below
    the LiDAR plane, ``ceiling``)."""


def beam_directions(angles: np.ndarray) -> np.ndarray:
    """Unit vectors (n, 2) in the horizontal base_link plane of beams at ``angles`` (rad)."""
    a = np.asarray(angles, dtype=float)
    return np.stack([np.cos(a), np.sin(a)], axis=1)


def approach_directions(points: np.ndarray, returns: np.ndarray) -> np.ndarray:
    """Candidate approach directions (n, 3, 2; unit) of each return: its beam's direction and
    the normals, facing away from the UAV, of the surface segments to its two neighbours
    (where the neighbour is a return less than ``SURFACE_GAP`` away; else the beam again).

    ``points`` (n, 2) are the returns in base_link, in beam order around the scan; ``returns``
    (n,) marks the beams that hit something.
    """
    rays = points / np.maximum(np.hypot(points[:, 0], points[:, 1]), TOLERANCE)[:, None]
    out = [rays]
    for shift in (1, -1):
        seg = np.roll(points, shift, axis=0) - points
        length = np.hypot(seg[:, 0], seg[:, 1])
        normal = np.stack([seg[:, 1], -seg[:, 0]], axis=1) / np.maximum(length, TOLERANCE)[:, None]
        normal *= np.where(np.sum(normal * points, axis=1) < 0, -1.0, 1.0)[:, None]
        ok = returns & np.roll(returns, shift) & (length < SURFACE_GAP) & (length > TOLERANCE)
        out.append(np.where(ok[:, None], normal, rays))
    return np.stack(out, axis=1)


def rotate(xy: np.ndarray, yaw: float) -> np.ndarray:
    """Horizontal vectors (..., 2) rotated by ``yaw`` (rad) about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)


class ReturnMemory:
    """The returns of the scans of the last ``horizon`` seconds, kept in the odometry frame:
    each one's position, approach directions (:func:`approach_directions`), the time it was
    seen and ``z_clear``, the lowest altitude from which a later scan passed over it (its top
    is below that; +inf until a scan does)."""

    def __init__(self, horizon: float) -> None:
        self.horizon = horizon
        self.clear()

    def clear(self) -> None:
        """Forget every return."""
        self.t = np.zeros(0)
        self.xy = np.zeros((0, 2))
        self.directions = np.zeros((0, 3, 2))
        self.z_clear = np.zeros(0)
        self.last_xy: np.ndarray | None = None

    def add(self, t: float, ranges: np.ndarray, angles: np.ndarray, range_max: float,
            pose: tuple[float, float, float], altitude: float) -> None:
        """Take a scan (base_link; no return: >= ``range_max``) taken at time ``t`` (s) from
        ``pose`` (x, y, yaw in odom) at ``altitude``: the remembered returns within its range
        that it passes over get ``z_clear <= altitude``; its own returns are remembered; the
        expired ones forgotten. A scan older than the last one (a restarted clock) or an
        odometry jump first forgets everything."""
        xy = np.array(pose[:2], dtype=float)
        if len(self.t) and (t < self.t[-1] or np.hypot(*(xy - self.last_xy)) > ODOM_JUMP):
            self.clear()
        self.last_xy = xy
        r = np.asarray(ranges, dtype=float)
        returns = r < range_max
        if len(self.t):
            local = rotate(self.xy - xy, -pose[2])
            inside = np.hypot(local[:, 0], local[:, 1]) < range_max - SEEN_TOLERANCE
            over = inside & unseen(local, np.where(returns, r, np.inf), angles)
            self.z_clear[over] = np.minimum(self.z_clear[over], altitude)
        points = beam_directions(angles) * np.where(returns, r, 0.0)[:, None]
        directions = approach_directions(points, returns)[returns]
        keep = self.t >= t - self.horizon
        self.t = np.concatenate([self.t[keep], np.full(len(directions), t)])
        self.xy = np.concatenate([self.xy[keep], rotate(points[returns], pose[2]) + xy])
        self.directions = np.concatenate([self.directions[keep], rotate(directions, pose[2])])
        self.z_clear = np.concatenate([self.z_clear[keep], np.full(len(directions), np.inf)])

    def recall(self, pose: tuple[float, float, float], reach: float,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The remembered returns within ``reach`` (m) of ``pose``: positions and directions
        in its base_link, and their ``z_clear``."""
        local = self.xy - np.array(pose[:2], dtype=float)
        near = np.hypot(local[:, 0], local[:, 1]) < reach
        points = rotate(local[near], -pose[2])
        directions = rotate(self.directions[near], -pose[2])
        # The beam toward a return is the one from here; its surface normals stay.
        directions[:, 0] = points / np.maximum(np.hypot(points[:, 0], points[:, 1]),
                                               TOLERANCE)[:, None]
        return points, directions, self.z_clear[near]


def unseen(points: np.ndarray, ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Which ``points`` (m, 2; base_link) the scan does not see: the beams at and next to each
    one's bearing all end more than ``SEEN_TOLERANCE`` beyond it (they pass over it)."""
    n = len(ranges)
    if n < 2 or not len(points):
        return np.zeros(len(points), dtype=bool)
    step = (angles[-1] - angles[0]) / (n - 1)
    bearing = np.arctan2(points[:, 1], points[:, 0])
    beam = np.rint((bearing - angles[0]) / step).astype(int)
    nearest = np.min([ranges[(beam + k) % n] for k in (-1, 0, 1)], axis=0)
    return nearest > np.hypot(points[:, 0], points[:, 1]) + SEEN_TOLERANCE


def limit_horizontal(v: np.ndarray, directions: np.ndarray, bounds: np.ndarray,
                     ranges: np.ndarray) -> np.ndarray:
    """The horizontal velocity (2,) for which every return i meets one of its constraints
    ``d_ik . v <= b_ik`` (``directions`` (n, K, 2), ``bounds`` (n, K) >= 0, ``ranges`` (n,)).

    Each pass takes the nearest return that meets none, and its least violated constraint k,
    and removes the excess of the component along it, ``v -= (d_ik . v - b_ik) d_ik``: a
    projection onto that half-plane, which keeps the tangential component. Every half-plane
    holds 0, so a projection never makes ``|v|`` larger. Where the passes have not converged
    (a corner), a final scaling of ``v`` toward 0 (each return's best factor
    ``b_ik / (d_ik . v)``, the smallest over the returns) makes every return clear.
    """
    v = np.array(v, dtype=float)
    for _ in range(PASSES):
        excess = directions @ v - bounds
        best = np.argmin(excess, axis=1)
        least = excess[np.arange(len(best)), best]
        violated = least > TOLERANCE
        if not violated.any():
            return v
        i = int(np.argmin(np.where(violated, ranges, np.inf)))
        v -= least[i] * directions[i, best[i]]
    toward = directions @ v
    factor = np.where(toward > bounds, bounds / np.maximum(toward, TOLERANCE), 1.0)
    return v * float(np.min(factor.max(axis=1), initial=1.0))


class Shield:
    """Limits base_link velocity commands from the latest scan and the altitude."""

    def __init__(self, cfg: ShieldConfig | None = None) -> None:
        self.cfg = cfg or ShieldConfig()
        self.memory = ReturnMemory(self.cfg.memory)

    def remember(self, t: float, ranges: np.ndarray, angles: np.ndarray, range_max: float,
                 pose: tuple[float, float, float], altitude: float) -> None:
        """Remember a scan taken at time ``t`` (s) from the odometry ``pose`` (x, y, yaw) at
        ``altitude`` (m; :meth:`ReturnMemory.add`)."""
        self.memory.add(t, ranges, np.asarray(angles, dtype=float), range_max, pose, altitude)

    def limit(self, command: np.ndarray, ranges: np.ndarray | None, angles: np.ndarray | None,
              altitude: float | None, scan_age: float | None, range_max: float = np.inf,
              pose: tuple[float, float, float] | None = None) -> ShieldResult:
        """Limit ``command`` (3,) m/s given the scan ``ranges``/``angles`` (n,) in base_link
        (no return: +inf or >= ``range_max``; None: no scan yet), the altitude (m; None:
        unknown), the scan's age (s) and the odometry ``pose`` (x, y, yaw) of the scan, for
        the remembered returns (None: none)."""
        cmd = np.asarray(command, dtype=float).reshape(3)
        cfg = self.cfg
        if not cfg.enabled:
            return ShieldResult(cmd.copy(), False, 0.0, "disabled")
        if ranges is None or scan_age is None:
            return self._hover(cmd, "no scan")
        if scan_age > cfg.scan_timeout:
            return self._hover(cmd, "stale scan")
        if altitude is None:
            return self._hover(cmd, "no altitude")
        r = np.asarray(ranges, dtype=float)
        if np.isnan(r).any():
            raise ValueError("scan ranges contain NaN")
        if r.shape != np.shape(angles):
            raise ValueError(f"{r.shape} ranges for {np.shape(angles)} angles")
        tau = cfg.horizon
        returns = r < range_max
        points = beam_directions(angles) * np.where(returns, r, 0.0)[:, None]
        # The straight path 0 -> tau v keeps the clearance c from the return w_i if, for any
        # unit d, d . (w_i - tau v) >= c (as |w_i - P| >= d . (w_i - P), and the path's two
        # ends bound it). So the component of v along d may be at most
        # b = max(d . w_i - c, 0) / tau (none once inside the clearance). d is the beam (the
        # component toward the return) or the normal of the surface it lies on (so that
        # sliding along a wall is kept); one of them suffices. A return already inside c gets
        # the beam's bound 0: the UAV gets no closer to it. Returns beyond reach of
        # c + tau |v| are left out.
        reach = cfg.clearance + tau * float(np.linalg.norm(cmd[:2])) + SURFACE_GAP
        near = returns & (r < reach)
        p, d = points[near], approach_directions(points, returns)[near]
        top = -np.inf  # the highest a hidden return within c may reach (m)
        if pose is not None:
            # Remembered returns the scan passes over are below its plane, their tops below
            # z_clear; one still counts while its top may reach the UAV (z_clear > z - radius).
            mp, md, mz = self.memory.recall(pose, reach)
            hidden = unseen(mp, np.where(returns, r, np.inf), np.asarray(angles, dtype=float))
            mp, md, mz = mp[hidden], md[hidden], mz[hidden]
            tall = mz > altitude - cfg.uav_radius
            p, d = np.concatenate([p, mp[tall]]), np.concatenate([d, md[tall]])
            top = float(np.max(mz[np.hypot(mp[:, 0], mp[:, 1]) < cfg.clearance], initial=-np.inf))
        facing = np.sum(d * p[:, None], axis=2)
        # A surface whose plane passes closer than c guarantees less than c: the beam instead.
        plane_too_close = (facing < cfg.clearance)[..., None]
        d = np.where(plane_too_close, d[:, :1], d)
        facing = np.where(plane_too_close[..., 0], facing[:, :1], facing)
        bounds = np.maximum(facing - cfg.clearance, 0.0) / tau
        out = cmd.copy()
        out[:2] = limit_horizontal(cmd[:2], d, bounds, np.hypot(p[:, 0], p[:, 1]))
        # The altitude the same way: floor <= z + tau v_z <= ceiling (no approach beyond them),
        # and z + tau v_z - radius >= top over a hidden return within c (a box top below the
        # LiDAR plane).
        vz_max = max(cfg.ceiling - altitude, 0.0) / tau
        vz_floor = -max(altitude - cfg.floor, 0.0) / tau
        vz_below = -max(altitude - cfg.uav_radius - top, 0.0) / tau
        out[2] = min(max(cmd[2], vz_floor, vz_below), vz_max)
        reasons = [name for name, hit in (
            ("obstacle", np.abs(out[:2] - cmd[:2]).max() > TOLERANCE),
            ("floor", cmd[2] < vz_floor), ("below", cmd[2] < vz_below),
            ("ceiling", cmd[2] > vz_max)) if hit]
        return self._result(cmd, out, "+".join(reasons) or "clear")

    def _hover(self, cmd: np.ndarray, reason: str) -> ShieldResult:
        return self._result(cmd, np.zeros(3), reason)

    @staticmethod
    def _result(cmd: np.ndarray, out: np.ndarray, reason: str) -> ShieldResult:
        changed = bool(np.abs(out - cmd).max() > TOLERANCE)
        removed = max(float(np.linalg.norm(cmd) - np.linalg.norm(out)), 0.0)
        return ShieldResult(out, changed, removed, reason)


@dataclass(frozen=True)
class Received:
    """When one input's last message was stamped and when it arrived."""

    stamp_ns: int
    """Its header stamp (ns, the sender's clock: sim time under ``use_sim_time``, else wall)."""
    receipt_s: float
    """When it arrived (s, the receiver's steady clock)."""

    def age(self, now_ns: int, steady_s: float) -> float:
        """Seconds since it was stamped (node clock ``now_ns``) or since it arrived (steady
        clock ``steady_s``), whichever is longer: a stopped or lagging node clock leaves the
        receipt age growing, a sender whose clock runs ahead the stamp age."""
        return max((now_ns - self.stamp_ns) * 1e-9, steady_s - self.receipt_s)


class ShieldInputs:
    """The shield node's inputs, ROS-free: the latest scan and odometry, each with its
    :class:`Received`, and the scans paired with the odometry of their stamps.

    A scan and the odometry of the same stamp (the sim stamps every message of a step alike)
    are joined in either arrival order; the pair is remembered (:meth:`Shield.remember`) and
    the pose is the latest scan's for the memory in :meth:`limit` (None until its odometry is
    in: the memory is then left out). Odometry stamped unlike any scan (a drone whose LiDAR and
    odometry are not stamped together) pairs none, so nothing is remembered. Times: ``now_ns``
    is the node clock, ``steady_s`` the steady clock, at the call.
    """

    def __init__(self, shield: Shield) -> None:
        self.shield = shield
        self.cfg = shield.cfg
        self.ranges: np.ndarray | None = None
        """The latest scan's ranges (None before the first)."""
        self.angles = np.zeros(0)
        """Its beam angles (rad)."""
        self._geometry: tuple[float, float, int] | None = None
        self.range_max = np.inf
        self.scan: Received | None = None
        self.scan_pose: tuple[float, float, float] | None = None
        """The odometry pose (x, y, yaw) of the latest scan's stamp (None: not in yet)."""
        self.odom: Received | None = None
        self.altitude: float | None = None
        """The latest odometry's z (m)."""
        self.join = StampJoin(("scan", "odom"))
        self.future_stamps = 0
        """Messages refused for a stamp more than ``future_tolerance`` ahead."""

    def _check_stamp(self, what: str, stamp_ns: int, now_ns: int) -> None:
        lead = (stamp_ns - now_ns) * 1e-9
        if lead > self.cfg.future_tolerance:
            self.future_stamps += 1
            raise ValueError(f"{what} stamped {lead:.3g} s ahead of the node clock (more than "
                             f"future_tolerance {self.cfg.future_tolerance:g} s)")

    def add_scan(self, ranges: np.ndarray, angle_min: float, angle_increment: float,
                 range_max: float, stamp_ns: int, now_ns: int, steady_s: float) -> None:
        """Take a scan; ValueError (nothing taken) for one stamped too far ahead."""
        self._check_stamp("scan", stamp_ns, now_ns)
        geometry = (angle_min, angle_increment, len(ranges))
        if geometry != self._geometry:
            self._geometry = geometry
            self.angles = angle_min + angle_increment * np.arange(len(ranges))
        if self.scan is None or stamp_ns != self.scan.stamp_ns:
            self.scan_pose = None
        self.ranges, self.range_max = ranges, range_max
        self.scan = Received(stamp_ns, steady_s)
        self._pair(stamp_ns, scan=(ranges, self.angles, range_max))

    def add_odom(self, pose: tuple[float, float, float], altitude: float, stamp_ns: int,
                 now_ns: int, steady_s: float) -> None:
        """Take an odometry pose (x, y, yaw) and altitude; ValueError (nothing taken) for one
        stamped too far ahead."""
        self._check_stamp("odometry", stamp_ns, now_ns)
        self.odom, self.altitude = Received(stamp_ns, steady_s), altitude
        self._pair(stamp_ns, odom=(pose, altitude))

    def _pair(self, stamp_ns: int, **part: tuple) -> None:
        self.join.add(stamp_ns, **part)
        if not self.join.ready(stamp_ns):
            return
        parts = self.join.take(stamp_ns)
        ranges, angles, range_max = parts["scan"]
        pose, altitude = parts["odom"]
        self.shield.remember(stamp_ns * 1e-9, ranges, angles, range_max, pose, altitude)
        if self.scan is not None and stamp_ns == self.scan.stamp_ns:
            self.scan_pose = pose

    def age(self, now_ns: int, steady_s: float) -> float | None:
        """The age (s) of the older of scan and odometry (inf without odometry), None before
        the first scan."""
        if self.scan is None:
            return None
        odom = np.inf if self.odom is None else self.odom.age(now_ns, steady_s)
        return max(self.scan.age(now_ns, steady_s), odom)

    def limit(self, command: np.ndarray, now_ns: int, steady_s: float) -> ShieldResult:
        """:meth:`Shield.limit` of ``command`` with the latest scan, the altitude while the
        odometry is fresh (else None: hover) and the latest scan's pose."""
        fresh = self.odom is not None and self.odom.age(now_ns, steady_s) <= self.cfg.scan_timeout
        return self.shield.limit(command, self.ranges, self.angles,
                                 self.altitude if fresh else None,
                                 None if self.scan is None else self.scan.age(now_ns, steady_s),
                                 self.range_max, self.scan_pose)

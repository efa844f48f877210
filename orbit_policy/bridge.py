"""The flight-stack bridge, ROS-free: what to stream to the flight stack at each tick.

The policy (or the shield after it) commands a velocity in base_link, once per image. A
flight stack wants a steady setpoint stream: PX4 leaves offboard mode when the stream drops
below 2 Hz and takes its offboard-loss action after ``COM_OF_LOSS_T`` (1 s by default)
without setpoints. :class:`Bridge` holds the last fresh command with its arrival time and,
at each tick of a stream of ``rate_hz``, returns the :class:`Setpoint` to send: the held
command in the output's frame, or zero velocity once the command is stale. A tick sends
zero when the command will be older than ``command_timeout`` before the next tick, so the
first zero goes out no later than ``command_timeout`` after the last fresh command. Before
the first command the stream is zero too (PX4 wants setpoints streaming before it is
switched to offboard). Time is passed in explicitly (seconds of a monotonic clock).

Outputs (``BridgeConfig.output``):

* ``twist``: the base_link command as a plain ``geometry_msgs/Twist`` (what ``/cmd_vel``
  carries), angular z the yaw rate of ``yaw_source`` tracker (zero with ``odom``);
* ``mavros``: MAVROS ``setpoint_velocity/cmd_vel`` (``TwistStamped``), whose linear part
  MAVROS reads as local ENU and converts to NED itself. The base_link command is rotated by
  the camera heading (the yaw of ``/odom``) into ENU; ``frame_id`` is :data:`MAVROS_FRAME`
  (``map``, the frame MAVROS publishes its local position in; MAVROS does not read the
  setpoint's frame_id);
* ``ardupilot``: ArduPilot's DDS ``/ap/cmd_vel`` (``TwistStamped``) in the body frame, which
  ArduPilot selects with ``frame_id`` :data:`ARDUPILOT_BODY_FRAME` (``base_link``; ``map``
  would be ENU): the base_link command unrotated.

The angular z comes from ``BridgeConfig.yaw_source``. With ``odom`` (the default, for the sim
that turns its own camera), for ``mavros`` and ``ardupilot`` it is the yaw rate of the camera
heading: the wrapped difference of the last two odometry headings over the difference of
their stamps (0 until two headings with increasing stamps are in; ``twist`` sends 0). The
sim's odometry carries no yaw rate of its own, and the heading is turned by the sim's image
tracker, so this is the rate that tracker turned the camera over the last odometry period; on
a real airframe it is only whatever the airframe already does. With ``tracker`` it is the
last yaw rate of the onboard tracker node (:mod:`orbit_policy.tracker_node`), for every
output, while it is fresh: from ``command_timeout`` after it arrived on (before the first one
too) the yaw rate is 0 while the velocity goes on (the setpoint says ``stale_yaw``), so a dead
tracker leaves the camera still instead of turning at its last rate. Both outputs depend on the
heading, so the heading goes stale like the command: a tick sends zero (hold) while the last
heading arrived more than ``command_timeout`` before the next tick (before the first one too),
so a dead odometry stream neither rotates the command by a frozen yaw nor keeps the drone
turning at the last rate. Each :class:`Setpoint` says why it was sent (``reason``).

Onboard: standard library and numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from orbit_policy.shot import wrap_angle

OUTPUTS = ("twist", "mavros", "ardupilot")
YAW_SOURCES = ("odom", "tracker")
"""Where the setpoints' yaw rate comes from: the odometry heading's rate, or the tracker node."""
MAVROS_FRAME = "map"
"""frame_id of the MAVROS setpoints: local ENU, MAVROS's ``local_position`` frame."""
ARDUPILOT_BODY_FRAME = "base_link"
"""frame_id that makes ArduPilot's ``/ap/cmd_vel`` a body-frame command."""
OUTPUT_TOPICS = {
    "twist": "flight/cmd_vel",
    "mavros": "mavros/setpoint_velocity/cmd_vel",
    "ardupilot": "/ap/cmd_vel",
}
"""Default output topic per output; ``twist`` gets a name of its own so that the bridge's
output never collides with its input ``cmd_vel``. ``twist`` and ``mavros`` are relative,
resolved in the node's namespace like the contract's names (a MAVROS of ``/drone1`` listens on
``/drone1/mavros/...``); ArduPilot's DDS client names its topics itself, under ``/ap``."""
FRAME_IDS = {"twist": "", "mavros": MAVROS_FRAME, "ardupilot": ARDUPILOT_BODY_FRAME}
"""frame_id of each output's setpoints (a Twist has none)."""


@dataclass(frozen=True)
class BridgeConfig:
    """Configuration of the bridge (the same defaults as the node's parameters)."""

    output: str = "twist"
    """What the bridge streams: one of :data:`OUTPUTS`."""
    rate_hz: float = 20.0
    """Setpoint stream rate (Hz); PX4 offboard needs more than 2 Hz."""
    command_timeout: float = 0.5
    """Zero velocity goes out no later than this (s) after the last fresh command (or, for
    ``mavros`` and ``ardupilot``, the last odometry heading), yaw rate 0 no later than this
    after the tracker's last (``yaw_source`` tracker); keep it below the flight stack's own
    timeout (PX4 ``COM_OF_LOSS_T``, 1 s by default)."""
    yaw_source: str = "odom"
    """One of :data:`YAW_SOURCES`: ``odom`` (the heading's rate, the sim that turns its own
    camera) or ``tracker`` (the tracker node's yaw rate, zero once older than
    ``command_timeout``)."""

    def __post_init__(self) -> None:
        if self.output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}, got {self.output!r}")
        if self.yaw_source not in YAW_SOURCES:
            raise ValueError(f"yaw_source must be one of {YAW_SOURCES}, got "
                             f"{self.yaw_source!r}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        if not (math.isfinite(self.command_timeout) and self.command_timeout >= self.period):
            raise ValueError(f"command_timeout must be at least one stream period "
                             f"({self.period:g} s), got {self.command_timeout}")

    @property
    def period(self) -> float:
        """Stream period (s)."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class Setpoint:
    """One message of the stream: linear velocity and yaw rate in ``frame_id``."""

    linear: np.ndarray
    """Velocity (3,), m/s, in ``frame_id`` (base_link for ``twist``)."""
    yaw_rate: float
    """Angular z, rad/s."""
    frame_id: str
    """The output's frame (:data:`FRAME_IDS`)."""
    held: bool
    """True when it carries a fresh command, False for the zero of a stale or missing one."""
    reason: str
    """Why: ``command`` (held), or the zero's cause: ``no command``, ``stale command``, ``no
    heading``, ``stale heading`` (:class:`Bridge`), ``shutdown``."""
    stale_yaw: bool = False
    """True when the held command went out with yaw rate 0 because the tracker's is missing or
    stale (``yaw_source`` tracker)."""


def base_to_enu(velocity: np.ndarray, yaw: float) -> np.ndarray:
    """A base_link velocity rotated by the heading ``yaw`` about +z into local ENU."""
    c, s = math.cos(yaw), math.sin(yaw)
    x, y, z = velocity
    return np.array([c * x - s * y, s * x + c * y, z], dtype=np.float64)


@dataclass
class Bridge:
    """Holds the last command and heading; says what to send at each tick."""

    cfg: BridgeConfig
    """The bridge's configuration."""
    command: np.ndarray | None = field(default=None, init=False)
    """The last fresh base_link command (None before the first one)."""
    command_t: float = field(default=-math.inf, init=False)
    """Its arrival time (s)."""
    yaw: float | None = field(default=None, init=False)
    """The last camera heading (rad), None before the first odometry."""
    yaw_rate: float = field(default=0.0, init=False)
    """Yaw rate of the camera heading over the last odometry period (rad/s)."""
    yaw_stamp: float = field(default=-math.inf, init=False)
    """Stamp (s) of the last heading."""
    heading_t: float = field(default=-math.inf, init=False)
    """Arrival time (s, the clock of the commands' times) of the last heading."""
    tracker_rate: float = field(default=0.0, init=False)
    """The tracker's last yaw rate (rad/s; ``yaw_source`` tracker)."""
    tracker_t: float = field(default=-math.inf, init=False)
    """Its arrival time (s)."""
    next_tick: float = field(default=-math.inf, init=False)
    """When the next stream tick is due (s)."""

    def on_command(self, velocity: np.ndarray, t: float) -> None:
        """A fresh base_link command (3,) arrived at ``t``."""
        v = np.asarray(velocity, dtype=np.float64)
        if v.shape != (3,) or not np.isfinite(v).all():
            raise ValueError(f"command must be 3 finite values, got {v!r}")
        self.command, self.command_t = v.copy(), float(t)

    def on_heading(self, yaw: float, stamp: float, t: float) -> None:
        """The camera heading ``yaw`` (rad) of odometry stamped ``stamp`` (s), arrived at
        ``t``."""
        if not (math.isfinite(yaw) and math.isfinite(stamp)):
            raise ValueError(f"heading and stamp must be finite, got {yaw}, {stamp}")
        if self.yaw is not None and stamp > self.yaw_stamp:
            self.yaw_rate = wrap_angle(yaw - self.yaw) / (stamp - self.yaw_stamp)
        elif self.yaw is not None and stamp < self.yaw_stamp:
            self.yaw_rate = 0.0  # a restarted stream: no rate until the next heading
        self.yaw, self.yaw_stamp, self.heading_t = float(yaw), float(stamp), float(t)

    def on_yaw_rate(self, rate: float, t: float, age: float = 0.0) -> bool:
        """The tracker's yaw rate ``rate`` (rad/s) arrived at ``t``, ``age`` s after its
        image's stamp; False (not taken) when it is older than ``command_timeout`` already (a
        backed-up image stream), so it cannot pass for fresh."""
        if not (math.isfinite(rate) and math.isfinite(age)):
            raise ValueError(f"yaw rate and age must be finite, got {rate}, {age}")
        if age > self.cfg.command_timeout:
            return False
        self.tracker_rate, self.tracker_t = float(rate), float(t)
        return True

    def _fresh(self, arrived: float, t: float) -> bool:
        """Whether what arrived at ``arrived`` will not be older than ``command_timeout``
        when the tick after ``t`` replaces this one."""
        return t + self.cfg.period - arrived <= self.cfg.command_timeout

    def fresh(self, t: float) -> bool:
        """Whether the held command may still be sent at ``t``: it will not be older than
        ``command_timeout`` when the next tick replaces it."""
        return self.command is not None and self._fresh(self.command_t, t)

    def setpoint(self, t: float) -> Setpoint:
        """What to send at ``t``: the held command in the output's frame, or zero."""
        output = self.cfg.output
        frame = FRAME_IDS[output]
        if not self.fresh(t):
            return self.zero("no command" if self.command is None else "stale command")
        if output != "twist" and self.yaw is None:
            return self.zero("no heading")
        if output != "twist" and not self._fresh(self.heading_t, t):
            return self.zero("stale heading")
        linear = base_to_enu(self.command, self.yaw) if output == "mavros" else self.command.copy()
        if self.cfg.yaw_source == "odom":
            rate = 0.0 if output == "twist" else self.yaw_rate
            return Setpoint(linear, rate, frame, held=True, reason="command")
        fresh = self._fresh(self.tracker_t, t)
        return Setpoint(linear, self.tracker_rate if fresh else 0.0, frame, held=True,
                        reason="command", stale_yaw=not fresh)

    def zero(self, reason: str = "shutdown") -> Setpoint:
        """Zero velocity and yaw rate in the output's frame, sent for ``reason``."""
        return Setpoint(np.zeros(3), 0.0, FRAME_IDS[self.cfg.output], held=False, reason=reason)

    def tick(self, t: float) -> Setpoint | None:
        """The setpoint of the stream tick due at ``t``, or None before it is due.

        Ticks are due ``period`` apart from the first; a call up to a quarter period early
        counts (a timer whose first call was late), and after a stall the schedule restarts
        from ``t`` instead of catching up with a burst.
        """
        period = self.cfg.period
        if t < self.next_tick - 0.25 * period:
            return None
        self.next_tick += period
        if self.next_tick <= t:
            self.next_tick = t + period
        return self.setpoint(t)

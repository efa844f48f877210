"""How far the UAV is behind the Orbit reference, from what the UAV itself knows.

Onboard code (standard library only): the simulator reports this estimate to the policy as
``info["shot_lag"]``, and the policy node computes it from /odom and the shot clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi)."""
    return (a + math.pi) % math.tau - math.pi


def orbit_omega(radius: float, speed: float, accel_max: float) -> float:
    """Signed angular speed (rad/s, > 0 counter-clockwise) of an Orbit of signed ``radius``
    (m, > 0 clockwise as in PX4) at tangential ``speed`` limited by v^2 / |r| <= accel_max."""
    r = abs(radius)
    return (-1.0 if radius > 0 else 1.0) * min(speed, math.sqrt(accel_max * r)) / r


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

    def update(self, heading: float) -> None:
        """The camera heading (rad) at the next step; turns of more than pi per step alias."""
        if self._last is None:
            raise RuntimeError("call reset(heading) when the shot starts")
        self.turned += wrap_angle(heading - self._last)
        self._last = heading

    def lag(self, t: float) -> float:
        """Estimated phase lag (rad, wrapped) at ``t`` seconds into the shot."""
        return wrap_angle(self.omega * t - self.turned)

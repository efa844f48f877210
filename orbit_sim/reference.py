"""The Orbit reference q_d(t) (taxonomy of ref. [3], PX4 Orbit semantics)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from orbit_policy.shot import orbit_omega
from orbit_sim.scene import OrbitSpec


@dataclass(frozen=True)
class OrbitReference:
    """A time-parameterised circle starting at the UAV's initial bearing.

    PX4 semantics: the sign of the radius is the direction (> 0 clockwise seen from above),
    and the tangential speed is limited so that v^2 / |r| <= a_max.
    """

    center: np.ndarray
    """Orbit centre x, y (m)."""
    radius: float
    """|r| (m)."""
    altitude: float
    """z of the circle (m)."""
    omega: float
    """Signed angular speed (rad/s), > 0 counter-clockwise."""
    phase0: float
    """Bearing of q_d(0) from the centre (rad)."""

    @classmethod
    def from_spec(cls, spec: OrbitSpec, center: np.ndarray, start: np.ndarray) -> OrbitReference:
        """The reference for a shot that starts with the UAV at ``start`` (x, y[, z])."""
        omega = orbit_omega(spec.radius, spec.speed, spec.accel_max)
        phase0 = math.atan2(start[1] - center[1], start[0] - center[0])
        return cls(np.asarray(center, float), abs(spec.radius), spec.altitude, omega, phase0)

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """q_d(t): (3,) for a scalar t, (len(t), 3) for an array."""
        t = np.asarray(t, dtype=float)
        ang = self.phase0 + self.omega * t
        out = np.stack([self.center[0] + self.radius * np.cos(ang),
                        self.center[1] + self.radius * np.sin(ang),
                        np.full_like(ang, self.altitude)], axis=-1)
        return out

    def horizon(self, t: float, steps: int, dt: float) -> np.ndarray:
        """q_d at t + dt, ..., t + steps * dt: the MPC's reference over its horizon (steps, 3)."""
        return self.position(t + dt * np.arange(1, steps + 1))

    def radial_error(self, q: np.ndarray) -> float:
        """Horizontal distance from the circle (m), signed: > 0 outside."""
        return float(np.hypot(q[0] - self.center[0], q[1] - self.center[1]) - self.radius)

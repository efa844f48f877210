"""GroundTruth: the privileged state of one step, for the teacher, the reward and the metrics.

Never an input of a learned policy (that is :mod:`orbit_policy.observation`): OrbitEnv hands
it in ``info["ground_truth"]``, and the teacher node builds it from the sim's topics.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """The full state s_t of one step (odom frame); equal when every field is."""

    q: np.ndarray
    """UAV position (3,), m."""
    yaw: float
    """UAV (camera) heading, rad."""
    a_prev: np.ndarray
    """World-frame velocity executed into this step (3,), m/s (the MPC's previous action)."""
    spheres: np.ndarray
    """Obstacle bounding spheres (N, 4): x, y, z, radius (m)."""
    q_ref: np.ndarray
    """Reference horizon (H, 3): q_d at the next H steps, m."""
    t: float = 0.0
    """Time into the shot, s."""
    step: int = 0
    """Step index in the episode."""
    target: np.ndarray | None = None
    """The subject's centre (3,), m (None where the source does not know it)."""
    q_d: np.ndarray | None = None
    """The reference position at this step (3,), m."""
    target_velocity: np.ndarray | None = None
    """The subject's velocity (3,), m/s (None where the source does not know it)."""
    sphere_velocity: np.ndarray | None = None
    """Velocity of each of ``spheres`` (N, 3), m/s, the teacher predicts them with over its
    horizon; None: all still."""

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GroundTruth):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name))
                   for f in fields(self))

"""The reward terms of the paper (eqs. 8-14), each a pure function."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from orbit_sim.scene import RewardConfig

TERMS = ("orbit", "altitude", "obstacle", "occlusion", "smoothness")


def orbit_reward(q: np.ndarray, q_d: np.ndarray, e_th: float) -> float:
    """r_d: orbit tracking, linear in the squared error below the threshold e_th."""
    e = np.asarray(q) - np.asarray(q_d)
    e_d = float(e @ e)  # eq. 8
    return 0.0 if e_d >= e_th else 1.0 - e_d / e_th  # eq. 9


def altitude_reward(z: float, z_min: float, z_max: float) -> float:
    """r_z: -0.5 outside the altitude band, 0 inside it."""
    return -0.5 if (z >= z_max or z <= z_min) else 0.0  # eq. 10


def obstacle_reward(d_lidar_min: float, d_max: float, alpha: float) -> float:
    """r_obs: exponential penalty on the shortest LiDAR return."""
    return -math.exp(-alpha * d_lidar_min / d_max)  # eq. 11


def occlusion_reward(s_actual: float, s_measured: float, beta: float) -> float:
    """r_occ: how much of the expected bounding box is visible.

    Eq. 12 on areas relative to S_actual, so that β does not depend on the distance: a fully
    visible target scores 1, a fully hidden one exp(-β).
    """
    if s_actual <= 0.0:
        return 1.0 if s_measured <= 0.0 else math.exp(-beta)
    return math.exp(-beta * ((s_actual - s_measured) / s_actual) ** 2)  # eq. 12


def smoothness_reward(a_prev: np.ndarray, a: np.ndarray) -> float:
    """r_smooth: cosine similarity of consecutive actions; 0 if either is zero."""
    n = math.sqrt(float(a_prev @ a_prev) * float(a @ a))
    return 0.0 if n < 1e-9 else float(a_prev @ a) / n  # eq. 13


@dataclass(frozen=True)
class RewardTerms:
    """The five terms of one step, unweighted."""

    orbit: float
    altitude: float
    obstacle: float
    occlusion: float
    smoothness: float

    def total(self, cfg: RewardConfig, with_smoothness: bool = True) -> float:
        """Eq. 14, optionally without the smoothness term (what Table I reports)."""
        r = (cfg.sigma_d * self.orbit + cfg.sigma_z * self.altitude
             + cfg.sigma_obs * self.obstacle + cfg.sigma_occ * self.occlusion)  # eq. 14
        return r + cfg.sigma_smooth * self.smoothness if with_smoothness else r

    def as_dict(self) -> dict[str, float]:
        """Term name -> value."""
        return {name: getattr(self, name) for name in TERMS}


Tracking = Callable[[np.ndarray, np.ndarray, RewardConfig], float]
"""A shot's tracking term r_d(q, q_d, cfg) (:meth:`orbit_sim.shots.Shot.tracking_reward`)."""


def reward_terms(cfg: RewardConfig, q: np.ndarray, q_d: np.ndarray, d_lidar_min: float,
                 d_max: float, s_actual: float, s_measured: float, a_prev: np.ndarray,
                 a: np.ndarray, tracking: Tracking | None = None) -> RewardTerms:
    """All five terms for one step; the first is ``tracking`` (the shot's; default eq. 9)."""
    return RewardTerms(
        orbit=orbit_reward(q, q_d, cfg.e_th) if tracking is None else tracking(q, q_d, cfg),
        altitude=altitude_reward(float(q[2]), cfg.z_min, cfg.z_max),
        obstacle=obstacle_reward(d_lidar_min, d_max, cfg.obs_alpha),
        occlusion=occlusion_reward(s_actual, s_measured, cfg.occ_beta),
        smoothness=smoothness_reward(a_prev, a),
    )

"""Episode metrics, computed the same way for every controller (MPC, policy, baseline)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from orbit_sim.rewards import TERMS
from orbit_sim.scene import SceneConfig

ORBIT_PHASE_TOLERANCE = 1.0
"""The orbit phase starts at the first step within this distance (m) of the orbit circle."""
SHOT_PHASE_TOLERANCE = 1.0
"""The shot phase starts at the first step within this distance (m) of the reference q_d."""


@dataclass
class EpisodeMetrics:
    """Accumulates the per-step ``info`` of OrbitEnv and summarises an episode."""

    scene: SceneConfig
    rewards: list[float] = field(default_factory=list)
    terms: dict[str, list[float]] = field(default_factory=lambda: {t: [] for t in TERMS})
    visible: list[bool] = field(default_factory=list)
    radial: list[float] = field(default_factory=list)
    tracking: list[float] = field(default_factory=list)
    altitude: list[float] = field(default_factory=list)
    z: list[float] = field(default_factory=list)
    clearance: list[float] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    subject: list[np.ndarray] = field(default_factory=list)
    """The subject's x, y at every step (the start's too)."""
    reference: list[np.ndarray] = field(default_factory=list)
    """q_d at every step (the start's too)."""
    collisions: int = 0

    def add(self, info: dict[str, Any]) -> None:
        """Record one step's info (from reset, it only records the start position)."""
        gt = info["ground_truth"]
        self.positions.append(np.array(gt.q))
        if gt.target is not None and gt.q_d is not None:
            self.subject.append(np.array(gt.target[:2]))
            self.reference.append(np.array(gt.q_d))
        if gt.step == 0:
            return
        self.rewards.append(info["reward_no_smooth"])
        for name, value in info["terms"].items():
            self.terms[name].append(value)
        self.visible.append(bool(info["visible"]))
        self.radial.append(info["radial_error"])
        self.tracking.append(info["tracking_error"])
        self.altitude.append(info["altitude_error"])
        self.z.append(float(gt.q[2]))
        self.clearance.append(info["clearance"])
        self.collisions += int(info["collision"])

    def summary(self) -> dict[str, Any]:
        """The eval metrics of one episode (see docs/method.md, Eval metrics)."""
        radial, alt = np.array(self.radial), np.array(self.altitude)
        near = np.flatnonzero(np.hypot(radial, alt) <= ORBIT_PHASE_TOLERANCE)
        start = int(near[0]) if near.size else len(radial)
        band = self.scene.reward
        z = np.array(self.z)
        tracking = np.array(self.tracking)
        close = np.flatnonzero(tracking <= SHOT_PHASE_TOLERANCE)
        shot_start = int(close[0]) if close.size else len(tracking)

        def rmse(x: np.ndarray) -> float | None:
            return float(np.sqrt(np.mean(x**2))) if x.size else None

        return {
            "steps": len(self.rewards),
            "mean_reward": float(np.mean(self.rewards)) if self.rewards else 0.0,
            "return_no_smooth": float(np.sum(self.rewards)),
            **{f"mean_{k}": float(np.mean(v)) if v else 0.0 for k, v in self.terms.items()},
            "visible_share": float(np.mean(self.visible)) if self.visible else 0.0,
            "orbit_phase_start_step": start + 1 if near.size else None,
            "radius_rmse_m": rmse(radial[start:]),
            "altitude_rmse_m": rmse(alt[start:]),
            "altitude_in_band_share": float(np.mean((z > band.z_min) & (z < band.z_max)))
            if z.size else 0.0,
            "shot_phase_start_step": shot_start + 1 if close.size else None,
            "tracking_rmse_m": rmse(tracking[shot_start:]),
            "distance_rmse_m": rmse(radial[shot_start:]),
            "min_clearance_m": float(np.min(self.clearance)) if self.clearance else None,
            "collisions": self.collisions,
            "mean_cosine_smoothness": float(np.mean(self.terms["smoothness"][1:]))
            if len(self.terms["smoothness"]) > 1 else 0.0,
        }

"""Ornstein-Uhlenbeck exploration noise (the process N of Algorithm 1)."""

from __future__ import annotations

from typing import Any

import numpy as np


class OUNoise:
    """x_{k+1} = x_k + theta (mu - x_k) dt + sigma sqrt(dt) eps_k, eps_k ~ N(0, I).

    Stationary std: sigma sqrt(dt / (2 theta dt - (theta dt)^2)). Reset to mu at the start
    of every episode. Values are in normalised action units; scale by action_high.
    """

    def __init__(
        self,
        size: int = 3,
        theta: float = 0.15,
        sigma: float = 0.2,
        dt: float = 1.0,
        mu: float = 0.0,
        seed: int | None = None,
    ) -> None:
        if not 0 < theta * dt <= 1:
            raise ValueError(f"theta * dt must be in (0, 1], got {theta * dt!r}")
        if sigma < 0:
            raise ValueError(f"sigma must be >= 0, got {sigma!r}")
        self.theta, self.sigma, self.dt, self.mu = theta, sigma, dt, mu
        self.rng = np.random.default_rng(seed)
        self.x = np.full(size, mu, dtype=np.float64)

    @property
    def stationary_std(self) -> float:
        td = self.theta * self.dt
        return self.sigma * float(np.sqrt(self.dt / (2 * td - td * td)))

    def reset(self) -> None:
        self.x[:] = self.mu

    def reseed(self, seed: int) -> None:
        """Restart the random stream from ``seed`` (a rollout actor's per-episode seed)."""
        self.rng = np.random.default_rng(seed)

    def sample(self) -> np.ndarray:
        """Advance one step and return the new value (float32 copy)."""
        eps = self.rng.standard_normal(self.x.shape)
        self.x += self.theta * (self.mu - self.x) * self.dt + self.sigma * np.sqrt(self.dt) * eps
        return self.x.astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        """Plain-Python state (process value and RNG), storable by save_training_state."""
        return {"x": self.x.tolist(), "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        x = np.asarray(state["x"], dtype=np.float64)
        if x.shape != self.x.shape:
            raise ValueError(f"OU state has shape {x.shape}, expected {self.x.shape}")
        self.x[:] = x
        self.rng.bit_generator.state = state["rng"]

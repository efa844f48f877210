"""Fly one episode of OrbitEnv with any controller and collect its eval metrics."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from orbit_policy.observation import Observation
from orbit_sim.env import OrbitEnv
from orbit_sim.ground_truth import GroundTruth
from orbit_sim.metrics import EpisodeMetrics


class Controller(Protocol):
    """A learned (onboard) controller: it is handed its declared observation keys only."""

    @property
    def inputs(self) -> tuple[str, ...]: ...

    def reset(self) -> None: ...

    def act(self, obs: Observation) -> np.ndarray: ...


class Teacher(Protocol):
    """A privileged controller (the MPC): it is handed the step's GroundTruth."""

    privileged: Literal[True]

    def reset(self) -> None: ...

    def act(self, gt: GroundTruth) -> np.ndarray: ...


def controller_input(controller: Controller | Teacher, obs: Observation,
                     info: dict[str, Any]) -> Observation | GroundTruth:
    """What ``controller`` may see of a step: the GroundTruth for a teacher, else only the
    observation keys it declares."""
    if getattr(controller, "privileged", False):
        return info["ground_truth"]
    return {k: obs[k] for k in controller.inputs}


@runtime_checkable
class SafetyFilter(Protocol):
    """A controller wrapper that limits the action from the UAV's onboard sensors (the
    shield: the step's LiDAR scan and odometry in ``info``) and adds metrics of its own to
    each episode's."""

    def limit(self, action: np.ndarray, info: dict[str, Any]) -> np.ndarray: ...

    def episode_metrics(self) -> dict[str, float]: ...


@dataclass
class EpisodeResult:
    """What one evaluated episode produced."""

    metrics: dict[str, Any]
    positions: np.ndarray
    step_ms: list[float] = field(default_factory=list)
    subject: np.ndarray | None = None
    """The subject's x, y per step (N, 2), where the env knows it."""
    reference: np.ndarray | None = None
    """The reference q_d per step (N, 3), where the env knows it."""


def run_episode(env: OrbitEnv, controller: Controller | Teacher, start: tuple[float, float],
                seed: int = 0, progress: Any = None, options: dict[str, Any] | None = None,
                ) -> EpisodeResult:
    """Fly from ``start`` until the episode ends; ``progress`` is an optional tqdm bar;
    ``options`` are more reset options (e.g. ``shot``)."""
    obs, info = env.reset(seed=seed, options={**(options or {}), "start": start})
    controller.reset()
    metrics = EpisodeMetrics(env.scene)
    metrics.add(info)
    step_ms = []
    done = False
    while not done:
        t0 = time.perf_counter()
        action = controller.act(controller_input(controller, obs, info))
        if isinstance(controller, SafetyFilter):
            action = controller.limit(action, info)
        step_ms.append(1e3 * (time.perf_counter() - t0))
        obs, _, terminated, truncated, info = env.step(action)
        metrics.add(info)
        done = terminated or truncated
        if progress is not None:
            progress.update(1)
            progress.set_postfix(r=f"{info['reward_no_smooth']:+.2f}",
                                 vis=int(info["visible"]), ms=f"{step_ms[-1]:.1f}")
    summary = metrics.summary()
    summary["controller_ms_median"] = float(np.median(step_ms))
    if isinstance(controller, SafetyFilter):
        summary.update(controller.episode_metrics())
    summary["start"] = list(start)
    return EpisodeResult(summary, np.array(metrics.positions), step_ms,
                         np.array(metrics.subject), np.array(metrics.reference))

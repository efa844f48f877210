"""Fly one episode with a controller and measure it: ``orbit eval`` and ``orbit demo``."""

from __future__ import annotations

import json
from pathlib import Path

from orbit_policy.shot import ShotDeclaration
from orbit_sim.env import OrbitEnv
from orbit_sim.plot import plot_trajectories
from orbit_sim.rollout import Controller, EpisodeResult
from orbit_sim.scene import SceneConfig


def make_controller(name: str, scene: SceneConfig, checkpoint: str | None = None,
                    backend: str = "torch") -> Controller:
    """``mpc`` (the teacher, ground truth) or ``policy`` (the actor, images only: a policy
    file, or an exported artifact with ``backend`` onnx or torchscript)."""
    if name == "mpc":
        from orbit_mpc.teacher import MPCTeacher

        return MPCTeacher.for_scene(scene)
    if name == "policy":
        from orbit_policy.controller import load_controller

        return load_controller(checkpoint, backend)
    raise ValueError(f"unknown controller {name!r}: choose mpc or policy")


def policy_shots(name: str, checkpoint: str | None, backend: str = "torch",
                 ) -> ShotDeclaration | None:
    """The shot types a policy's ``obs["shot_type"]`` is over (its ``PolicyConfig.shots``),
    for the env it flies in; None for the MPC or a policy without that input (the env's
    default, every registered type)."""
    if name != "policy":
        return None
    from orbit_policy.controller import load_controller

    cfg = load_controller(checkpoint, backend).cfg
    return cfg.shots if "shot_type" in cfg.inputs else None


def write_episode(result: EpisodeResult, env: OrbitEnv, label: str, out: Path) -> None:
    """``metrics.json`` and ``trajectory.png`` of one episode into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(result.metrics, indent=2) + "\n")
    guides = [("subject", result.subject)] if env.subject.moving else []
    plot_trajectories(env.scene, [(label, result.positions)], out / "trajectory.png",
                      title=f"{label} from {result.metrics['start']}", guides=guides)

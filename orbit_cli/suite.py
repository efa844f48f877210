"""``orbit eval --suite DIR``: a controller and the MPC teacher on every start of every scene.

Episode j of a scene file starts from its ``starts[j]`` and resets the env with seed
``seed + j``, so the controller and the teacher meet the same jittered boxes. Per scene and
overall: the mean per-step reward (Table I's, without the smoothness term), its ratio to the
MPC's (ratio of the means), the visible share, the radius and altitude RMSE against the
commanded shot over the orbit phase (:mod:`orbit_sim.metrics`), collisions and early ends
(episodes ended before ``max_steps`` by a collision or by leaving the arena).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from orbit_policy.shot import ShotDeclaration
from orbit_sim.env import OrbitEnv
from orbit_sim.rollout import Controller, run_episode
from orbit_sim.scene import SceneConfig, SceneError, load_scene

ControllerFactory = Callable[[SceneConfig], Controller]
"""Builds the controller for one scene: ``make(scene) -> Controller`` (wrappers compose)."""


@dataclass(frozen=True)
class SuiteConfig:
    """How the suite is flown."""

    seed: int = 0
    """Seed of episode 0 of every scene; episode j resets with ``seed + j`` (box jitter)."""
    max_steps: int | None = None
    """Override of every scene's ``max_steps`` (quick looks, tests); None keeps the files'."""
    progress: bool = True
    """Show a tqdm bar (stderr) while the episodes run."""
    appearance: str | None = None
    """Appearance preset (orbit_sim.appearance.PRESETS) every scene is flown under; None keeps
    each file's own look."""
    shots: ShotDeclaration | None = None
    """The shot types ``obs["shot_type"]`` is over: the flown policy's ``PolicyConfig.shots``
    (:func:`orbit_cli.evaluate.policy_shots`); None: every registered type."""


SHIELD_METRICS = ("shield_active_share", "shield_speed_removed")
"""Per-episode metrics of a controller flying behind the shield (``--shield``), averaged."""


def suite_scenes(folder: Path, max_steps: int | None = None, appearance: str | None = None,
                 ) -> list[SceneConfig]:
    """Every ``*.toml`` scene of ``folder``, by file name, loaded, validated and calibrated,
    under the ``appearance`` preset when one is named."""
    files = sorted(Path(folder).glob("*.toml"))
    if not files:
        raise SceneError(f"{folder}: no scene files (*.toml)")
    scenes = [load_scene(f) for f in files]
    if appearance is not None:
        scenes = [s.with_appearance(appearance) for s in scenes]
    if max_steps is not None:
        scenes = [dataclasses.replace(s, max_steps=max_steps) for s in scenes]
    return scenes


def _episode(env: OrbitEnv, controller: Controller, start: tuple[float, float], seed: int,
             bar: Any) -> dict[str, Any]:
    m = {**run_episode(env, controller, start, seed=seed, progress=bar).metrics,
         "shot": env.scene.orbit.shot}
    if bar is not None:  # an early end leaves steps of the bar's total unflown
        bar.update(env.scene.max_steps - m["steps"])
    return {"start": list(start), "seed": seed, "mean_reward": m["mean_reward"],
            "visible_share": m["visible_share"], "radius_rmse_m": m["radius_rmse_m"],
            "altitude_rmse_m": m["altitude_rmse_m"], "collisions": m["collisions"],
            **{k: m[k] for k in SHOT_METRICS},
            "early_end": m["steps"] < env.scene.max_steps, "steps": m["steps"],
            **{k: m[k] for k in SHIELD_METRICS if k in m}}


def _rms(values: list[float | None]) -> float | None:
    """Root mean square of the per-episode RMSEs of the episodes that reached the orbit."""
    v = [x for x in values if x is not None]
    return float(math.sqrt(np.mean(np.square(v)))) if v else None


def aggregate(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """The summary of some episodes of one controller."""
    return {"episodes": len(episodes),
            "mean_reward": float(np.mean([e["mean_reward"] for e in episodes])),
            "visible_share": float(np.mean([e["visible_share"] for e in episodes])),
            "radius_rmse_m": _rms([e["radius_rmse_m"] for e in episodes]),
            "altitude_rmse_m": _rms([e["altitude_rmse_m"] for e in episodes]),
            "orbit_not_reached": sum(e["radius_rmse_m"] is None for e in episodes),
            **shot_aggregate(episodes),
            "collisions": int(sum(e["collisions"] for e in episodes)),
            "early_ends": int(sum(e["early_end"] for e in episodes)),
            **{k: float(np.mean([e[k] for e in episodes])) for k in SHIELD_METRICS
               if all(k in e for e in episodes)}}


SHOT_METRICS = ("shot", "tracking_rmse_m", "distance_rmse_m", "min_clearance_m",
                "mean_cosine_smoothness")
"""Per-episode metrics of the shot family (:mod:`orbit_sim.metrics`) the suite keeps."""


def shot_aggregate(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """The shot metrics of some episodes (of reports that hold them): RMS of the tracking and
    distance RMSEs over the episodes that reached the shot, the least clearance and the mean
    smoothness (no times: an episode's figures are deterministic, the reference's cache
    holds them)."""
    if not all("tracking_rmse_m" in e for e in episodes):
        return {}
    return {"shots": sorted({e["shot"] for e in episodes}),
            "tracking_rmse_m": _rms([e["tracking_rmse_m"] for e in episodes]),
            "distance_rmse_m": _rms([e["distance_rmse_m"] for e in episodes]),
            "shot_not_reached": sum(e["tracking_rmse_m"] is None for e in episodes),
            "min_clearance_m": min(e["min_clearance_m"] for e in episodes),
            "mean_cosine_smoothness": float(np.mean([e["mean_cosine_smoothness"]
                                                     for e in episodes]))}


def _ratio(ours: float, mpc: float) -> float | None:
    """Ratio of mean rewards; None where the MPC's mean is not positive (no meaningful ratio)."""
    return ours / mpc if mpc > 0 else None


Reference = dict[str, list[dict[str, Any]]]
"""The reference's episodes per scene name (:func:`reference_episodes`), to fly it once."""


def reference_episodes(report: dict[str, Any]) -> Reference:
    """The episodes of a ``run_suite(..., label="mpc")`` report, per scene: what
    ``run_suite(reference=...)`` compares with instead of flying the MPC again (the MPC is
    deterministic per episode)."""
    return {name: [{k: v for k, v in e.items() if k != "mpc_mean_reward"}
                   for e in row["episode_detail"]] for name, row in report["scenes"].items()}


def _reference_of(reference: Reference, scene: SceneConfig, cfg: SuiteConfig,
                  ) -> list[dict[str, Any]]:
    episodes = reference.get(scene.name) or []
    held = [(e["start"], e["seed"]) for e in episodes]
    if held != [(list(s), cfg.seed + j) for j, s in enumerate(scene.starts)]:
        raise SceneError(f"{scene.name}: the cached reference does not hold this scene's "
                         "episodes (the suite or the seed changed): compute it again")
    return episodes


def run_suite(folder: Path, make: ControllerFactory, cfg: SuiteConfig = SuiteConfig(),
              label: str = "controller", make_teacher: ControllerFactory | None = None,
              reference: Reference | None = None) -> dict[str, Any]:
    """Fly ``make(scene)`` and the reference ``make_teacher(scene)`` (default: the MPC teacher
    of each scene) on every episode of the suite in ``folder``; returns the report dict. With
    ``label == "mpc"`` the controller is the reference: it is flown once, ratio 1. With
    ``reference`` (the episodes of an earlier run of the reference with the same ``cfg``) the
    reference is not flown: the controller is compared with those episodes."""
    if make_teacher is None:
        from orbit_mpc.teacher import MPCTeacher

        make_teacher = MPCTeacher.for_scene
    scenes = suite_scenes(folder, cfg.max_steps, cfg.appearance)
    alone = label == "mpc" or reference is not None
    runs = [(label, make)] if alone else [(label, make), ("mpc", make_teacher)]
    total = sum(len(s.starts) * s.max_steps for s in scenes) * len(runs)
    t0 = time.perf_counter()
    per_scene: dict[str, Any] = {}
    ours_all: list[dict[str, Any]] = []
    mpc_all: list[dict[str, Any]] = []
    with tqdm(total=total, desc=f"suite {label}", disable=not cfg.progress) as bar:
        for scene in scenes:
            env = OrbitEnv(scene, shots=cfg.shots)
            try:
                flown = []
                for name, factory in runs:
                    bar.set_description(f"{scene.name}: {name}")
                    ctrl = factory(env.scene)
                    flown.append([_episode(env, ctrl, tuple(s), cfg.seed + j, bar)
                                  for j, s in enumerate(scene.starts)])
            finally:
                env.close()
            ours = flown[0]
            mpc = flown[-1] if reference is None else _reference_of(reference, scene, cfg)
            ours_all += ours
            mpc_all += mpc
            row = aggregate(ours)
            row["mpc"] = aggregate(mpc)
            row["ratio_to_mpc"] = _ratio(row["mean_reward"], row["mpc"]["mean_reward"])
            row["episode_detail"] = [{**e, "mpc_mean_reward": m["mean_reward"]}
                                     for e, m in zip(ours, mpc, strict=True)]
            per_scene[scene.name] = row
    overall = aggregate(ours_all)
    mpc_overall = aggregate(mpc_all)
    ratios = [r["ratio_to_mpc"] for r in per_scene.values() if r["ratio_to_mpc"] is not None]
    return {"controller": label, "suite": str(folder), **overall,
            "ratio_to_mpc": _ratio(overall["mean_reward"], mpc_overall["mean_reward"]),
            "min_scene_ratio": min(ratios) if ratios else None, "mpc": mpc_overall,
            "scenes": per_scene, "seed": cfg.seed, "max_steps": cfg.max_steps,
            "appearance": cfg.appearance,
            "wall_s": time.perf_counter() - t0}


def fmt_or_dash(v: float | None, spec: str) -> str:
    """``format(v, spec)``, or ``-`` for a missing value."""
    return "-" if v is None else format(v, spec)


def suite_table(report: dict[str, Any]) -> str:
    """The report as a Markdown table: one row per scene and one for the whole suite."""
    head = ("| scene | episodes | reward | MPC reward | ratio | visible | radius RMSE (m) | "
            "altitude RMSE (m) | collisions | early ends | MPC collisions |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    rows = [*report["scenes"].items(), ("**all**", report)]
    for name, r in rows:
        lines.append(
            f"| {name} | {r['episodes']} | {r['mean_reward']:+.3f} | "
            f"{r['mpc']['mean_reward']:+.3f} | {fmt_or_dash(r['ratio_to_mpc'], '.3f')} | "
            f"{r['visible_share']:.2f} | {fmt_or_dash(r['radius_rmse_m'], '.2f')} | "
            f"{fmt_or_dash(r['altitude_rmse_m'], '.2f')} | {r['collisions']} | {r['early_ends']} | "
            f"{r['mpc']['collisions']} |")
    return "\n".join(lines)


def shot_table(report: dict[str, Any]) -> str:
    """The shot metrics of the report's controller as a Markdown table, a row per scene and
    one for the whole suite."""
    head = ("| scene | shot | tracking RMSE (m) | distance RMSE (m) | not reached | visible | "
            "min clearance (m) | smoothness | collisions |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, r in [*report["scenes"].items(), ("**all**", report)]:
        lines.append(
            f"| {name} | {', '.join(r['shots'])} | {fmt_or_dash(r['tracking_rmse_m'], '.2f')} | "
            f"{fmt_or_dash(r['distance_rmse_m'], '.2f')} | {r['shot_not_reached']} | "
            f"{r['visible_share']:.2f} | {r['min_clearance_m']:.2f} | "
            f"{r['mean_cosine_smoothness']:.3f} | {r['collisions']} |")
    return "\n".join(lines)


def write_suite(report: dict[str, Any], out: Path) -> str:
    """``suite.json`` and ``suite.md`` (the table, and the shot metrics' when the report
    holds them) into ``out``; returns the table."""
    out.mkdir(parents=True, exist_ok=True)
    table = suite_table(report)
    if "tracking_rmse_m" in report:
        table += f"\n\nShot metrics of {report['controller']}:\n\n{shot_table(report)}"
    (out / "suite.json").write_text(json.dumps(report, indent=2) + "\n")
    preset = report.get("appearance")
    under = f" under appearance {preset}" if preset else ""
    (out / "suite.md").write_text(
        f"# `orbit eval --suite {report['suite']}`: {report['controller']}{under}\n\n"
        f"{table}\n")
    return table

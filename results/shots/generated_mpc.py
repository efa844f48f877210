"""results/shots/generated_mpc.{json,md}: the MPC teacher on the generated shots.

    PYTHONPATH=$PWD python results/shots/generated_mpc.py [--scenes 20] [--moving-share 1 0]

For each moving share (default: every subject moving, then every subject still) and shot
type, draws ``--scenes`` episodes the way ``orbit train --shot <shot> --scenes random`` does
(``collection_env``: a generated scene and a command drawn for it by
:class:`orbit_sim.shots.base.ShotMix`), and flies the run's training teacher (one MPC for
every draw, ``n_spheres = max_boxes + 1``) from the scene's first start, box jitter as in
training. Tabulates per shot the collisions, early ends (a collision or leaving the arena),
MPC fallbacks (a solve that failed: the shifted plan or hover flown), mean reward, tracking
RMSE over the shot phase, visible share and least clearance; per episode the subject and the
command.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from orbit_sim.env import OrbitEnv
from orbit_sim.generator import GeneratorConfig
from orbit_sim.rollout import run_episode
from orbit_sim.scene import SceneConfig, load_scene
from orbit_sim.shot_suite import SHOT_SUITES
from orbit_trainer.config import TrainConfig
from orbit_trainer.loop import collection_env


def describe(scene: SceneConfig) -> dict[str, Any]:
    """The draw's subject and command, for the per-episode table."""
    path = scene.subject.path
    o = scene.orbit
    return {"scene": scene.name, "subject": "still" if path is None else
            f"{path.kind}{' loop' if path.loop else ''} {path.speed:g} m/s",
            "command": [o.radius, o.altitude, o.speed, dict(o.params)],
            "boxes": len(scene.boxes), "jitter": scene.jitter}


def fly(shot: str, gen: GeneratorConfig, n: int) -> dict[str, Any]:
    """``n`` drawn episodes of ``shot`` with the training teacher."""
    base = load_scene("paper")
    train_env, teacher = collection_env(TrainConfig(scenes="random", shot=shot,
                                                    generator=gen), base)
    train_env.close()
    rng = np.random.default_rng(SHOT_SUITES.index(shot))
    episodes = []
    for i in range(n):
        scene = train_env.scene_sampler(rng)
        env = OrbitEnv(scene)
        fallbacks = teacher.mpc.stats.get("fallbacks", 0)
        try:
            m = run_episode(env, teacher, tuple(scene.starts[0]), seed=i).metrics
        finally:
            env.close()
        episodes.append({**describe(scene), "mean_reward": m["mean_reward"],
                         "collisions": m["collisions"], "steps": m["steps"],
                         "early_end": m["steps"] < scene.max_steps,
                         "mpc_fallbacks": teacher.mpc.stats.get("fallbacks", 0) - fallbacks,
                         "tracking_rmse_m": m["tracking_rmse_m"],
                         "visible_share": m["visible_share"],
                         "min_clearance_m": m["min_clearance_m"]})
    rmse = [e["tracking_rmse_m"] for e in episodes if e["tracking_rmse_m"] is not None]
    return {"episodes": episodes,
            "collisions": sum(e["collisions"] for e in episodes),
            "early_ends": sum(e["early_end"] for e in episodes),
            "mpc_fallbacks": sum(e["mpc_fallbacks"] for e in episodes),
            "steps": sum(e["steps"] for e in episodes),
            "mean_reward": float(np.mean([e["mean_reward"] for e in episodes])),
            "min_mean_reward": float(min(e["mean_reward"] for e in episodes)),
            "tracking_rmse_m": float(np.mean(rmse)) if rmse else None,
            "visible_share": float(np.mean([e["visible_share"] for e in episodes])),
            "min_clearance_m": float(min(e["min_clearance_m"] for e in episodes))}


def table(report: dict[str, Any]) -> str:
    """The Markdown page: per moving share, the summary, then every episode."""
    lines = [
        "# The MPC teacher on generated shots, moving and still subjects", "",
        f"`PYTHONPATH=$PWD python results/shots/generated_mpc.py` on {report['date']} "
        f"({report['machine']}, {report['wall_s'] / 60:.1f} min). Per moving share and shot "
        f"type {report['scenes']} episodes drawn as `orbit train --shot <shot> --scenes random` "
        "draws them (a generated scene, `GeneratorConfig(moving_share=...)`, and a command drawn "
        "for it), flown by the training teacher from the scene's first start with the box "
        "jitter of training. Mean reward per step; tracking RMSE over the shot phase (mean over "
        "the episodes); an early end is a collision or leaving the arena."]
    for share, shots in report["shares"].items():
        lines += ["", f"## moving_share {share}", "",
                  "| shot | episodes | collisions | early ends | MPC fallbacks / steps | "
                  "mean reward | worst episode | tracking RMSE (m) | visible | "
                  "min clearance (m) |", "|---|---|---|---|---|---|---|---|---|---|"]
        for shot, r in shots.items():
            rmse = "-" if r["tracking_rmse_m"] is None else f"{r['tracking_rmse_m']:.2f}"
            lines.append(
                f"| {shot} | {len(r['episodes'])} | {r['collisions']} | {r['early_ends']} | "
                f"{r['mpc_fallbacks']} / {r['steps']} | {r['mean_reward']:+.3f} | "
                f"{r['min_mean_reward']:+.3f} | {rmse} | {r['visible_share']:.2f} | "
                f"{r['min_clearance_m']:.2f} |")
        lines += ["", "Per episode:", "",
                  "| shot | scene | subject | command (radius, altitude, speed, params) | "
                  "boxes | jitter | mean reward | collisions | tracking RMSE (m) |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for shot, r in shots.items():
            for e in r["episodes"]:
                rad, alt, speed, params = e["command"]
                extra = "".join(f", {k} {v:g}" for k, v in params.items())
                rmse = "-" if e["tracking_rmse_m"] is None else f"{e['tracking_rmse_m']:.2f}"
                lines.append(f"| {shot} | {e['scene']} | {e['subject']} | {rad:g}, {alt:g}, "
                             f"{speed:g}{extra} | {e['boxes']} | {e['jitter']:g} | "
                             f"{e['mean_reward']:+.3f} | {e['collisions']} | {rmse} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    """Measure and write generated_mpc.json and generated_mpc.md."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=20, help="episodes per shot type and share")
    ap.add_argument("--moving-share", type=float, nargs="+", default=[1.0, 0.0])
    ap.add_argument("--out", default="results/shots")
    args = ap.parse_args()
    t0 = time.perf_counter()
    shares = {f"{share:g}": {shot: fly(shot, GeneratorConfig(moving_share=share), args.scenes)
                             for shot in SHOT_SUITES} for share in args.moving_share}
    report = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "machine": f"{platform.platform()}, {len(os.sched_getaffinity(0))} CPUs",
              "scenes": args.scenes, "generator": dataclasses.asdict(GeneratorConfig()),
              "shares": shares, "wall_s": time.perf_counter() - t0}
    out = Path(args.out)
    (out / "generated_mpc.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "generated_mpc.md").write_text(table(report))
    print(table(report))


if __name__ == "__main__":
    main()

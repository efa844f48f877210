"""``orbit demo`` (``make demo``): the learned policy flies the Orbit shot through the real graph.

1. ``orbit launch fly-compare`` from [0, 0]: the sim node and the policy node (the committed
   image-only checkpoint, or ``checkpoint``) as separate processes over DDS, the teacher node
   computing a_MPC alongside; the sim node writes the run's metrics;
2. the MPC teacher flies the same shot in-process, for its metrics alongside;
3. a summary table, ``trajectory.png`` (both paths, top-down), ``scene.png`` and
   ``metrics.json``.

Without a committed checkpoint, step 1 is skipped and the teacher flies alone.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from orbit_cli.evaluate import make_controller
from orbit_policy.controller import DEFAULT_CHECKPOINT
from orbit_sim.env import OrbitEnv
from orbit_sim.plot import plot_trajectories
from orbit_sim.rollout import run_episode

TABLE_KEYS = ("mean_reward", "visible_share", "radius_rmse_m", "altitude_rmse_m",
              "min_clearance_m", "collisions", "mean_cosine_smoothness")
DEMO_START = (0.0, 0.0)


def summary_table(rows: dict[str, dict]) -> str:
    """A fixed-width table: one column per run, one line per metric."""
    names = list(rows)
    lines = [f"{'metric':<24}" + "".join(f"{n:>26}" for n in names)]
    for key in TABLE_KEYS:
        cells = []
        for n in names:
            v = rows[n].get(key)
            cells.append(f"{v:>26.3f}" if isinstance(v, float) else f"{v!s:>26}")
        lines.append(f"{key:<24}" + "".join(cells))
    return "\n".join(lines)


def fly_policy_through_graph(out: Path, scene: str, steps: int, checkpoint: Path,
                             ) -> dict[str, Any]:
    """Run the fly-compare profile from DEMO_START; the sim node's first episode summary."""
    summary = out / "graph_summary.json"
    start = f"{DEMO_START[0]:g},{DEMO_START[1]:g}"
    cmd = [sys.executable, "-m", "orbit_cli.launch", "fly-compare", "--steps", str(steps),
           "--set", f"policy.checkpoint={checkpoint}",
           "--set", f"sim.start={start}", "--set", f"sim.scene={scene}",
           "--set", f"teacher.scene={scene}", "--summary", str(summary),
           "--domain-id", str(os.getpid() % 100 + 1)]
    print(f"flying the policy through the graph: {' '.join(cmd[1:])}", flush=True)
    subprocess.run(cmd, check=True)
    return json.loads(summary.read_text())["episodes"][0]


def run_demo(out: Path, scene: str = "paper", checkpoint: Path = DEFAULT_CHECKPOINT) -> int:
    """Fly, print the summary table, write the plots and ``metrics.json``."""
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    env = OrbitEnv(scene)
    results: dict[str, dict] = {}
    paths: list[tuple[str, np.ndarray]] = []
    if checkpoint.exists():
        episode = fly_policy_through_graph(out, scene, env.scene.max_steps, checkpoint)
        label = f"policy (graph) from {list(DEMO_START)}"
        results[label] = {k: v for k, v in episode.items() if k != "positions"}
        paths.append((label, np.array(episode["positions"])))
    else:
        print(f"no trained policy at {checkpoint}: the teacher flies alone "
              "(train one with `orbit experiment paper` or `orbit train`)")
    teacher = make_controller("mpc", env.scene)
    starts = [DEMO_START] if results else list(env.scene.starts)
    for start in starts:
        label = f"mpc from {list(start)}"
        with tqdm(total=env.scene.max_steps, desc=label, mininterval=0.5) as bar:
            r = run_episode(env, teacher, start, progress=bar)
        results[label] = r.metrics
        paths.append((label, r.positions))
    title = f"learned policy ({checkpoint.stem}) vs MPC teacher" if results else "MPC teacher"
    plot_trajectories(env.scene, paths, out / "trajectory.png", title=title)
    plot_trajectories(env.scene, [], out / "scene.png", title=f"scene {env.scene.name!r}")
    (out / "metrics.json").write_text(json.dumps(results, indent=2) + "\n")
    env.close()
    print(summary_table(results))
    print(f"wrote {out / 'trajectory.png'}, {out / 'scene.png'} and {out / 'metrics.json'} "
          f"in {time.perf_counter() - t0:.1f} s")
    return 0

"""``orbit bench scale``: env steps collected and learner updates per second with 0, 1, 2 ...
rollout actors, and through the graph with 1 and 2 sim + teacher graphs into one trainer
node, side by side in one run (docs/scale.md)."""

from __future__ import annotations

import importlib.util
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from orbit_cli.bench_train import loop_rate
from orbit_cli.launch import (
    SIM_MODULE,
    Graph,
    apply_overrides,
    complete_params,
    load_profile,
    replicate_graphs,
    reserve_domain_id,
)
from orbit_policy.checkpoint import load_training_state
from orbit_trainer.bench import bench_updates
from orbit_trainer.config import ScaleConfig

GRAPH_TIMEOUT_S = 600.0

LEARNING_STARTS = 64
"""Steps before the training runs update; collected untimed, before the timed steps."""
NO_UPDATES = 10**9
"""learning_starts of the collection-only runs: the learner never updates."""


def bench_scale(steps: int = 300, scene: str = "paper",
                max_actors: int | None = None) -> dict[str, Any]:
    """For 0 (the single process) up to ``max_actors`` (default: the cores) rollout actors:
    ``train_*``, a training run (one update per collected step; ``train_other_ms_per_step``:
    the learner's wall time per step besides its updates, i.e. collecting (0 actors) or
    waiting for and taking in the actors' chunks) and ``collect_steps_per_s``, the same
    without updates (what the actors can collect). Each times ``steps`` env steps
    after an untimed warm-up of at least one episode and LEARNING_STARTS stored steps
    (Ray's start, the actors' MPC builds).
    Prints the table; returns it with the learner's pure update rate for reference."""
    cores = os.cpu_count() or 1
    top = cores if max_actors is None else max_actors
    if importlib.util.find_spec("ray") is None:
        print("ray is absent (pip install -e '.[scale]'): the single process only")
        top = 0
    rows = []
    for n in range(top + 1):
        scale = ScaleConfig(actors=n)
        train = loop_rate(steps, scene=scene, scale=scale, learning_starts=LEARNING_STARTS,
                          warmup_steps=LEARNING_STARTS)
        collect = loop_rate(steps, scene=scene, scale=scale, learning_starts=NO_UPDATES,
                            warmup_steps=LEARNING_STARTS)
        rows.append({"actors": n, "train_steps_per_s": train["loop_steps_per_s"],
                     "train_updates_per_s": train["loop_updates_per_s"],
                     "train_update_ms": train["update_ms"],
                     "train_other_ms_per_step": train["collect_ms_per_step"],
                     "collect_steps_per_s": collect["loop_steps_per_s"],
                     "collect_ms_per_step": 1e3 / collect["loop_steps_per_s"]})
    graphs = [graph_rate(k, steps, scene) for k in (1, 2)]
    pure = bench_updates(threads=1, n_updates=40)
    print(f"{'actors':>6} {'train steps/s':>14} {'train updates/s':>16} {'collect steps/s':>16}")
    for r in rows:
        print(f"{r['actors']:>6} {r['train_steps_per_s']:>14.1f} "
              f"{r['train_updates_per_s']:>16.1f} {r['collect_steps_per_s']:>16.1f}")
    print(f"{'graphs':>6} {'steps/s':>14} {'updates/s':>16}")
    for g in graphs:
        print(f"{g['graphs']:>6} {g['graph_steps_per_s']:>14.1f} {g['graph_updates_per_s']:>16.1f}")
    single = rows[0]
    return {
        "cores": cores, "steps": steps, "rows": rows, "graphs": graphs,
        "pure_updates_per_s": pure["updates_per_s"], "ms_update_median": pure["ms_update_median"],
        "updates_gain_vs_single": {r["actors"]: r["train_updates_per_s"]
                                   / single["train_updates_per_s"] for r in rows[1:]},
        "collect_gain_vs_1_actor": {r["actors"]: r["collect_steps_per_s"]
                                    / rows[1]["collect_steps_per_s"] for r in rows[2:]},
    }


def graph_rate(graphs: int, steps: int, scene: str = "paper") -> dict[str, Any]:
    """The ``train`` profile with ``graphs`` namespaced sim + teacher graphs into one trainer
    node (``orbit launch train --graphs K``), ``steps`` lockstep steps per sim: every sim's
    steps per second of its own, from its first to its last step (start-up excluded), summed,
    and the trainer's updates over the longest sim's time."""
    domain, lock = reserve_domain_id()
    with lock, tempfile.TemporaryDirectory(prefix="orbit-bench-scale-") as tmp:
        work = Path(tmp)
        profile = load_profile("train")
        apply_overrides(profile, [f"{node}.scene={scene}" for node in ("sim", "teacher",
                                                                      "trainer")]
                        + [f"trainer.out={work / 'run'}", "trainer.learning_starts=64"],
                        steps=steps)
        complete_params(profile)
        replicate_graphs(profile, graphs)
        sims = [spec.name for spec in profile.nodes if spec.module == SIM_MODULE]
        for name in sims:
            profile.node(name).params["summary_path"] = str(work / f"{name}.json")
        graph = Graph(profile, domain)
        graph.start()
        deadline = time.monotonic() + GRAPH_TIMEOUT_S
        try:
            while (any(graph.procs[name].poll() is None for name in sims)
                   and time.monotonic() < deadline):
                time.sleep(0.2)
        finally:
            codes = graph.stop()
        if any(codes.get(name) != 0 for name in sims) or codes.get("trainer") != 0:
            raise RuntimeError(f"graph run failed (exit codes {codes}):\n"
                               f"{graph.last_lines('trainer')}")
        summaries = [json.loads((work / f"{name}.json").read_text()) for name in sims]
        updates = load_training_state(work / "run" / "state.pt")["agent"]["num_updates"]
    window = max(s["wall_s"] for s in summaries)
    return {"graphs": graphs, "graph_steps": sum(s["steps"] for s in summaries),
            "graph_steps_per_s": sum(s["steps_per_s"] for s in summaries),
            "graph_updates": updates, "graph_updates_per_s": updates / window}

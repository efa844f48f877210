"""``orbit bench train``: update throughput, and the in-process loop against it."""

from __future__ import annotations

import tempfile
import time
from typing import Any

import torch

from orbit_policy.config import PolicyConfig
from orbit_trainer.bench import bench_updates
from orbit_trainer.config import DDPGConfig, ScaleConfig, TrainConfig
from orbit_trainer.loop import make_trainer


def loop_rate(steps: int = 300, threads: int = 1, scene: str = "paper",
              scale: ScaleConfig | None = None, learning_starts: int = 64,
              warmup_steps: int | None = None) -> dict[str, float]:
    """Run the real training loop (env + MPC + act + store + update; with ``scale.actors``,
    the learner fed by rollout actors) for ``steps`` env steps, timing collection and updates
    apart. With ``warmup_steps``, untimed episodes come first, until one has ended and the
    buffer holds that many steps (Ray's start, the actors' MPC builds, no updates yet)."""
    with tempfile.TemporaryDirectory() as d:
        trainer = make_trainer(TrainConfig(scene=scene, out=d, torch_threads=threads),
                               DDPGConfig(learning_starts=learning_starts,
                                          buffer_size=steps + 500), PolicyConfig(), scale)
        torch.set_num_threads(threads)
        while warmup_steps is not None and (trainer.episode == 0
                                            or len(trainer.buffer) < warmup_steps):
            trainer.run_episode()
        first_step = trainer.collected_steps
        updates = first_update = trainer.agent.num_updates
        update_s = 0.0
        t0 = time.perf_counter()
        while trainer.collected_steps - first_step < steps:
            row = trainer.run_episode()
            n = row["updates"] - updates
            updates = row["updates"]
            if row["updates_per_s"] > 0:
                update_s += n / row["updates_per_s"]
        wall = time.perf_counter() - t0
        collected = trainer.collected_steps - first_step
        trainer.close()
    updates -= first_update
    return {"loop_steps_per_s": collected / wall, "loop_updates_per_s": updates / wall,
            "collect_ms_per_step": 1e3 * (wall - update_s) / collected,
            "update_ms": 1e3 * update_s / max(updates, 1)}


def bench_train(steps: int = 300) -> dict[str, Any]:
    """Updates/s at batch 64 (small trunk) with 1 and 2 torch threads, then the in-process
    loop with 1 thread, and what those rates mean for a 200-episode distilled run."""
    one = bench_updates(threads=1, n_updates=40)
    two = bench_updates(threads=2, n_updates=40)
    loop = loop_rate(steps)
    full_steps = 200 * 100
    # A collection process beside the updates could hide at most the collection share.
    overlap_gain = loop["collect_ms_per_step"] / (loop["collect_ms_per_step"]
                                                  + loop["update_ms"])
    return {
        "updates_per_s": one["updates_per_s"], "updates_per_s_2_threads": two["updates_per_s"],
        "updates_per_cpu_s": one["updates_per_cpu_s"], **loop,
        "collection_process_max_gain": overlap_gain,
        "est_200_episode_run_min": full_steps / loop["loop_steps_per_s"] / 60,
        "actor_params": one["actor_params"], "batch_size": one["batch_size"],
    }

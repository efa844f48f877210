"""results/visual/first_runs.md: how the first visual-robustness training runs learn (issue 17).

    PYTHONPATH=$PWD python results/visual/first_runs.py [--runs runs/general/seed0 ...]

For each run directory (default: the general experiment's seed 0 and the two visual runs), per
block of 20 training episodes: the mean per-step reward of the collected episodes, their
collision share and the mean distillation loss ||mu(o) - a_MPC||^2 of the updates (eq. 7's
second term, ``distill_loss`` in episodes.csv). The run directories are not committed; their
episodes.csv are copied to results/visual/logs/ so the table can be rebuilt.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path

import numpy as np

RUNS = {
    "general seed 0 (no appearance randomisation, no augmentation)": "runs/general/seed0",
    "augmentation shift,color,noise": "runs/visual/aug_s0",
    "random appearance + augmentation": "runs/visual/randaug_s0",
}
"""Label -> run directory (its config.json tells the full settings)."""
BLOCK = 20
"""Episodes per row."""


def blocks(rows: list[dict[str, str]]) -> list[dict[str, float]]:
    """Per block of :data:`BLOCK` episodes: first episode, mean reward, collision share, mean
    distill loss (episodes without updates left out of the last)."""
    out = []
    for lo in range(0, len(rows) - len(rows) % BLOCK, BLOCK):
        sel = rows[lo:lo + BLOCK]
        losses = [float(r["distill_loss"]) for r in sel if r["distill_loss"] not in ("", "nan")]
        out.append({"episode": lo + 1,
                    "mean_reward": float(np.mean([float(r["mean_reward"]) for r in sel])),
                    "collisions": float(np.mean([float(r["collision"]) for r in sel])),
                    "distill_loss": float(np.mean(losses)) if losses else float("nan")})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/visual")
    ap.add_argument("--max-episodes", type=int, default=160)
    args = ap.parse_args()
    out = Path(args.out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    table: dict[str, list[dict[str, float]]] = {}
    for label, run in RUNS.items():
        src = Path(run) / "episodes.csv"
        log = out / "logs" / f"{Path(run).name}_{Path(run).parent.name}_episodes.csv"
        if src.exists():
            shutil.copyfile(src, log)
        with log.open() as f:
            table[label] = blocks(list(csv.DictReader(f))[:args.max_episodes])
    lines = ["# The first visual-robustness runs: how fast each imitates the teacher", "",
             "`PYTHONPATH=$PWD python results/visual/first_runs.py` (from the runs' episodes.csv,"
             " copied to [logs/](logs)). Every run: random generated scenes, inputs image, shot,"
             " shot lag, altitude, λ 5, 4 updates per step; the visual runs add what their"
             " label says. Per block of 20 training episodes: mean reward per step of the"
             " collected episodes / their collision share / mean distill loss of the updates.",
             "", "| episodes | " + " | ".join(table) + " |",
             "|---|" + "---|" * len(table)]
    n = max(len(v) for v in table.values())
    for i in range(n):
        cells = []
        for v in table.values():
            b = v[i] if i < len(v) else None
            cells.append(f"{b['mean_reward']:+.2f} / {b['collisions']:.2f} / "
                         f"{b['distill_loss']:.3f}" if b else "")
        lines.append(f"| {i * BLOCK + 1}-{(i + 1) * BLOCK} | " + " | ".join(cells) + " |")
    (out / "first_runs.md").write_text("\n".join(lines) + "\n")
    (out / "first_runs.json").write_text(json.dumps(table, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""Print the trials' evaluation tables (mean score over the two paper starts, by episode).

Run from the repository root: ``python results/trials/table.py``. Compares the committed
experiment's distilled runs of seeds 0-2 (``results/paper/logs/distilled/seed*``: updates
from step 250, Q normalisation) with the ``orbit train`` defaults on the same seeds
(``results/trials/default_seed*``: updates from step 1000, no normalisation) and the single
Q-normalisation trial (``norm``, seed 0).
"""

from __future__ import annotations

import csv
import statistics
from pathlib import Path

HERE = Path(__file__).parent
PAPER_LOGS = HERE.parent / "paper" / "logs" / "distilled"
SEEDS = (0, 1, 2)
"""The seeds both configurations were run with."""
CONFIGS = {
    "experiment (start 250, normalise-q)": [PAPER_LOGS / f"seed{s}" / "eval.csv" for s in SEEDS],
    "defaults (start 1000)": [HERE / f"default_seed{s}" / "eval.csv" for s in SEEDS],
    "normalise-q, start 1000": [HERE / "norm" / "eval.csv"],
}


def scores(path: Path) -> dict[int, float]:
    """Episode -> mean eval score over the starts."""
    by_episode: dict[int, list[float]] = {}
    with path.open() as f:
        for row in csv.DictReader(f):
            by_episode.setdefault(int(row["episode"]), []).append(float(row["mean_reward"]))
    return {e: sum(v) / len(v) for e, v in by_episode.items()}


def cell(values: list[float]) -> str:
    """Mean ± std over the seeds that reached the episode (their count if not all)."""
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.2f}"
    return f"{statistics.mean(values):.2f} ± {statistics.pstdev(values):.2f}"


def main() -> None:
    runs = {name: [scores(p) for p in paths if p.exists()] for name, paths in CONFIGS.items()}
    print("| episode | " + " | ".join(f"{n} ({len(r)} seeds)" for n, r in runs.items()) + " |")
    print("| --- |" + " --- |" * len(runs))
    for episode in range(10, 201, 10):
        cells = [cell([s[episode] for s in seeds if episode in s]) for seeds in runs.values()]
        print(f"| {episode} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

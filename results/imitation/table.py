"""Print the imitation tables from the reports of ``orbit imitate`` (``--probe``, ``--oracle``)
kept here.

Run from the repository root: ``python results/imitation/table.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).parent


def print_inputs(report: dict) -> None:
    """The held-out losses of a probe or oracle report, one row per input set."""
    print("| inputs | best held-out loss | final |")
    print("| --- | --- | --- |")
    for inputs, v in report["inputs"].items():
        print(f"| {inputs} | {v['best_heldout_loss']:.3f} | {v['final_heldout_loss']:.3f} |")


def main() -> None:
    print("| actor | zero-action loss | DDPG actor's loss | fitted: best held-out (update) "
          "| fitted: final | fit time | mean reward: fitted / DDPG actor / MPC "
          "| fitted actor collides |")
    print("| --- |" + " --- |" * 7)
    for path in sorted(HERE.glob("*/imitation.json")):
        r = json.loads(path.read_text())
        best = min(r["curve"][1:], key=lambda c: c["heldout_loss"])
        ev = r["eval"]
        collides = sum(m["collisions"] > 0 for m in ev["imitation"]["per_start"].values())
        print(f"| {path.parent.name} ({r['policy']['trunk']}, {r['policy']['recurrent']}) | "
              f"{r['zero_action_loss']:.3f} | {r['run_policy_heldout_loss']:.3f} | "
              f"{best['heldout_loss']:.3f} ({best['update']}) | {r['final_heldout_loss']:.3f} | "
              f"{r['fit_s'] / 60:.1f} min | {ev['imitation']['mean_reward']:.2f} / "
              f"{ev['run_policy']['mean_reward']:.2f} / {ev['mpc']['mean_reward']:.2f} | "
              f"{collides} of {len(ev['imitation']['per_start'])} starts |")

    for name, what in (("probe", "Probe heads on the frozen image features"),
                       ("oracle", "Oracle heads on ground-truth state features")):
        path = HERE / name / f"{name}.json"
        if path.exists():
            r = json.loads(path.read_text())
            print(f"\n{what} ({r['train']} + {r['heldout']} held-out transitions, zero-action "
                  f"loss {r['zero_action_loss']:.3f}):\n")
            print_inputs(r)

if __name__ == "__main__":
    main()

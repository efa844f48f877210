"""results/general/teacher_margin.md: the training teacher with more obstacle margin.

    PYTHONPATH=$PWD python results/general/teacher_margin.py [--suite orbit_sim/scenes/suite]

Flies the training teacher of ``orbit train --teacher-margin M`` (``collection_env``: the
scene's env, the MPC with ``sphere_margin`` M) from every start of every dev-suite scene that
has boxes, for M = 0, 0.25 and 0.5 m, and tabulates the least clearance, the mean reward and
the collisions per episode: how much wider a berth the student is taught, and at what cost.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

from orbit_sim.rollout import run_episode
from orbit_sim.scene import load_scene
from orbit_trainer.config import TrainConfig
from orbit_trainer.loop import collection_env

MARGINS = (0.0, 0.25, 0.5)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="orbit_sim/scenes/suite")
    parser.add_argument("--out", default="results/general/teacher_margin.md")
    args = parser.parse_args()
    t0 = time.perf_counter()
    rows = []
    for path in sorted(Path(args.suite).glob("*.toml")):
        scene = load_scene(str(path))
        if not scene.boxes:
            continue
        for start in scene.starts:
            cells = []
            for margin in MARGINS:
                env, teacher = collection_env(TrainConfig(scene=str(path),
                                                          teacher_margin=margin), scene)
                m = run_episode(env, teacher, tuple(start)).metrics
                env.close()
                cells.append(f"{m['min_clearance_m']:.2f} m, {m['mean_reward']:.3f}"
                             + (f", {m['collisions']} coll." if m["collisions"] else ""))
            rows.append(f"| {scene.name} | {start[0]:g}, {start[1]:g} | " + " | ".join(cells)
                        + " |")
    wall = time.perf_counter() - t0
    lines = ["# The training teacher with more obstacle margin", "",
             f"`PYTHONPATH=$PWD python results/general/teacher_margin.py` on "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} ({platform.platform()}, "
             f"{wall / 60:.1f} min). The MPC teacher of `orbit train --teacher-margin M` from "
             f"every start of the dev-suite scenes with boxes ({args.suite}): least clearance "
             "to any obstacle and mean reward per step (collisions if any).", "",
             "| scene | start | " + " | ".join(f"M = {m:g} m" for m in MARGINS) + " |",
             "|---|---|" + "---|" * len(MARGINS), *rows, ""]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

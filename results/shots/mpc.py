"""results/shots/mpc.{json,md} and the trajectory figures: the MPC teacher on every shot suite.

    PYTHONPATH=$PWD python results/shots/mpc.py [--out results/shots]

Flies ``orbit eval --suite orbit_sim/scenes/shots/<shot> --controller mpc`` for the Orbit,
the Chase and the Fly-by (every start of every scene, seed 0) and writes, per suite and scene,
the tracking RMSE against the shot's reference, the distance-to-subject RMSE (both over the
shot phase, from the first step within 1 m of q_d), the visible share and its ratio to the
calibrated ceiling (the unoccluded visible share of the scenes' p(d) fit), collisions, the
least clearance and the median MPC solve time; then one top-down figure per shot of its
``walking_boxes`` scene's first episode, with the subject's path and the reference.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from orbit_cli.suite import SuiteConfig, run_suite
from orbit_mpc.teacher import MPCTeacher
from orbit_sim.env import OrbitEnv
from orbit_sim.plot import plot_trajectories
from orbit_sim.rollout import run_episode
from orbit_sim.scene import SHIPPED_CALIBRATIONS, SceneConfig, load_scene
from orbit_sim.shot_suite import SHOT_SUITES

SUITES = Path("orbit_sim/scenes/shots")
FIGURE_SCENE = "walking_boxes"
"""The scene each shot's figure shows (a subject walking among boxes)."""
TARGETS = {"tracking_rmse_m": 0.5, "share_of_ceiling": 0.9, "collisions": 0,
           "solve_ms_median": 2.0}
"""Issue 15's targets for the MPC teacher on every shot suite."""


class TimedTeacher(MPCTeacher):
    """The MPC teacher, keeping every solve's own time (``MPCResult.solve_ms``)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.solve_ms: list[float] = []

    def solve(self, gt: Any) -> Any:
        result = super().solve(gt)
        self.solve_ms.append(result.solve_ms)
        return result


def ceiling(scene_file: Path) -> float:
    """The calibrated ceiling of a scene: its p(d) fit's unoccluded visible share."""
    key = load_scene(scene_file).calibration_key()
    return json.loads((SHIPPED_CALIBRATIONS / f"{key}.json").read_text())["report"][
        "unoccluded_visible_share"]


def suite(shot: str) -> dict[str, Any]:
    """One shot's suite with the MPC, its report with the solve times and the ceiling."""
    folder = SUITES / shot
    teachers: list[TimedTeacher] = []

    def make(scene: SceneConfig) -> TimedTeacher:
        teachers.append(TimedTeacher.for_scene(scene))
        return teachers[-1]

    report = run_suite(folder, make, SuiteConfig(progress=False), label="mpc")
    top = ceiling(next(iter(sorted(folder.glob("*.toml")))))
    report["calibrated_ceiling"] = top
    report["share_of_ceiling"] = report["visible_share"] / top
    report["solve_ms_median"] = float(np.median([ms for t in teachers for ms in t.solve_ms]))
    for row in report["scenes"].values():
        row["share_of_ceiling"] = row["visible_share"] / top
    return report


def figure(shot: str, out: Path) -> Path:
    """The first episode of the shot's figure scene: UAV, reference and subject, top-down."""
    scene = load_scene(SUITES / shot / f"{FIGURE_SCENE}.toml")
    env = OrbitEnv(scene)
    try:
        start = tuple(scene.starts[0])
        r = run_episode(env, MPCTeacher.for_scene(env.scene), start, seed=0)
    finally:
        env.close()
    return plot_trajectories(
        scene, [("MPC teacher", r.positions)], out / f"trajectory_{shot}.png",
        title=f"{shot}: {FIGURE_SCENE}, MPC from {list(start)}",
        guides=[("subject", r.subject), ("reference q_d", r.reference)])


def _cell(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def table(report: dict[str, Any]) -> str:
    """The Markdown page."""
    lines = [
        "# The MPC teacher on the shot suites (issue 15)", "",
        f"`PYTHONPATH=$PWD python results/shots/mpc.py` on {report['date']} "
        f"({report['machine']}, 1-min load average {report['load_average_1min_before']:.2f} "
        "before the run: above 0 other jobs shared the cores, and the times are upper bounds). "
        "`orbit eval --suite orbit_sim/scenes/shots/<shot> --controller mpc`, every start of "
        "every scene, seed 0. Tracking and distance RMSE over the shot phase (from the first "
        "step within 1 m of q_d); visible share against the calibrated ceiling (the "
        f"unoccluded visible share of the p(d) fit, {report['ceiling']:.3f}). Targets: "
        f"tracking RMSE <= {TARGETS['tracking_rmse_m']} m, visible share >= "
        f"{TARGETS['share_of_ceiling']} of the ceiling, {TARGETS['collisions']} collisions, "
        f"solve median <= {TARGETS['solve_ms_median']} ms.", "",
        "| suite | episodes | tracking RMSE (m) | distance RMSE (m) | visible | of ceiling | "
        "collisions | min clearance (m) | solve median (ms) | mean reward |",
        "|---|---|---|---|---|---|---|---|---|---|"]
    for shot, r in report["suites"].items():
        lines.append(
            f"| {shot} | {r['episodes']} | {_cell(r['tracking_rmse_m'])} | "
            f"{_cell(r['distance_rmse_m'])} | {r['visible_share']:.2f} | "
            f"{r['share_of_ceiling']:.2f} | {r['collisions']} | {r['min_clearance_m']:.2f} | "
            f"{r['solve_ms_median']:.2f} | {r['mean_reward']:+.3f} |")
    lines += ["", "Per scene (two episodes each):", "",
              "| suite | scene | tracking RMSE (m) | distance RMSE (m) | visible | of ceiling "
              "| collisions | min clearance (m) |", "|---|---|---|---|---|---|---|---|"]
    for shot, r in report["suites"].items():
        for name, row in r["scenes"].items():
            lines.append(
                f"| {shot} | {name} | {_cell(row['tracking_rmse_m'])} | "
                f"{_cell(row['distance_rmse_m'])} | {row['visible_share']:.2f} | "
                f"{row['share_of_ceiling']:.2f} | {row['collisions']} | "
                f"{row['min_clearance_m']:.2f} |")
    lines += ["", f"Figures (`{FIGURE_SCENE}`, first start): "
              + ", ".join(f"[{shot}](trajectory_{shot}.png)" for shot in report["suites"]),
              ""]
    return "\n".join(lines)


def main() -> None:
    """Measure and write mpc.json, mpc.md and the figures."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="results/shots")
    out = Path(ap.parse_args().out)
    out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    suites = {shot: suite(shot) for shot in SHOT_SUITES}
    report = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "machine": f"{platform.platform()}, {len(os.sched_getaffinity(0))} CPUs",
              "load_average_1min_before": load,
              "ceiling": next(iter(suites.values()))["calibrated_ceiling"],
              "targets": TARGETS, "suites": suites}
    report["figures"] = [str(figure(shot, out)) for shot in SHOT_SUITES]
    report["wall_s"] = time.perf_counter() - t0
    (out / "mpc.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "mpc.md").write_text(table(report))
    print(table(report))


if __name__ == "__main__":
    main()

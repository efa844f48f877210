"""results/visual/baseline.{json,md}: the starting point of issue 17, measured.

    PYTHONPATH=$PWD python results/visual/baseline.py [--out results/visual]

1. The committed policies (image-only default, shot-lag) and the MPC teacher on the paper
   scene's two starts under every appearance preset (``orbit eval --appearance``), each as a
   ratio to its own clean reward, with the colour yaw tracker (the default), and the MPC once
   more with the appearance tracker. The camera effects apply to the camera image, which the
   policy and the yaw tracker both see (issue 17's table perturbed the policy's image only and
   left the tracker on the clean one).
2. The camera-yaw trackers with the MPC flying (ground truth: the trajectory does not depend
   on the images, so the trackers alone differ): visible share per start with the colour and
   the appearance tracker, on the paper scene, on the blue person (the calibrated ceiling is
   its p(d) fit's unoccluded visible share), on the same person in orange (where the colour
   tracker works) and under each preset.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path
from typing import Any

from orbit_cli.evaluate import make_controller
from orbit_sim.appearance import BLUE_PERSON, PRESETS, AppearanceConfig
from orbit_sim.env import OrbitEnv
from orbit_sim.rollout import run_episode
from orbit_sim.scene import SHIPPED_CALIBRATIONS, SceneConfig, load_scene

CONTROLLERS = {"default": ("policy", None, "color"),
               "shot_lag": ("policy", "orbit_policy/checkpoints/shot_lag.safetensors", "color"),
               "mpc": ("mpc", None, "color"),
               "mpc, appearance tracker": ("mpc", None, "appearance")}
"""Label -> (controller, checkpoint as ``orbit eval`` takes them, camera-yaw tracker)."""
TRACKERS = ("color", "appearance")


def _fly(scene: SceneConfig, controller: str, checkpoint: str | None) -> list[dict[str, Any]]:
    """One episode per start of ``scene`` (seed 0), its metrics."""
    env = OrbitEnv(scene)
    try:
        out = []
        for start in env.scene.starts:
            ctrl = make_controller(controller, env.scene, checkpoint)
            m = run_episode(env, ctrl, tuple(start), seed=0).metrics
            out.append({k: m[k] for k in ("mean_reward", "visible_share", "collisions",
                                          "steps")})
        return out
    finally:
        env.close()


def _mean(episodes: list[dict[str, Any]], key: str) -> float:
    return sum(e[key] for e in episodes) / len(episodes)


def presets(paper: SceneConfig, controllers: dict[str, tuple[str, str | None, str]] = CONTROLLERS,
            ) -> dict[str, Any]:
    """Part 1: every controller (label -> :data:`CONTROLLERS`' tuple) under every preset."""
    out: dict[str, Any] = {}
    for label, (controller, checkpoint, tracker) in controllers.items():
        rows = {}
        for preset in PRESETS:
            scene = _with_tracker(paper.with_appearance(preset), tracker)
            eps = _fly(scene, controller, checkpoint)
            rows[preset] = {"episodes": eps, "mean_reward": _mean(eps, "mean_reward"),
                            "visible_share": _mean(eps, "visible_share"),
                            "collisions": sum(e["collisions"] for e in eps)}
        clean = rows["clean"]["mean_reward"]
        for row in rows.values():
            row["ratio_to_clean"] = row["mean_reward"] / clean
        out[label] = rows
    return out


def _with_tracker(scene: SceneConfig, tracker: str) -> SceneConfig:
    return dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, tracker=tracker))


def trackers(paper: SceneConfig) -> dict[str, Any]:
    """Part 2: visible share with the MPC flying, both trackers, per condition."""
    conditions = {"paper": paper,
                  "blue_person": paper.with_appearance("person"),
                  "orange_person": dataclasses.replace(
                      paper, appearance=AppearanceConfig(subject="person"), calibration=None)}
    conditions |= {f"preset {p}": paper.with_appearance(p) for p in PRESETS
                   if p not in ("clean", "person")}
    out: dict[str, Any] = {}
    for name, scene in conditions.items():
        row = {}
        for tracker in TRACKERS:
            eps = _fly(_with_tracker(scene, tracker), "mpc", None)
            row[tracker] = [e["visible_share"] for e in eps]
        row["difference"] = [a - c for a, c in zip(row["appearance"], row["color"], strict=True)]
        out[name] = row
    key = conditions["blue_person"].calibration_key()
    ceiling = json.loads((SHIPPED_CALIBRATIONS / f"{key}.json").read_text())["report"][
        "unoccluded_visible_share"]
    out["blue_person"]["calibrated_ceiling"] = ceiling
    out["blue_person"]["share_of_ceiling"] = [v / ceiling for v in out["blue_person"]
                                              ["appearance"]]
    return out


def preset_table(p: dict[str, Any]) -> list[str]:
    """Part 1's rows: per preset each controller's ratio to its clean reward (collisions),
    then the clean rewards."""
    lines = ["| preset | " + " | ".join(p) + " |", "|---|" + "---|" * len(p)]
    for preset in PRESETS:
        cells = []
        for label in p:
            r = p[label][preset]
            hit = f" ({r['collisions']} coll.)" if r["collisions"] else ""
            cells.append(f"{r['ratio_to_clean']:.2f}x{hit}")
        lines.append(f"| {preset} | " + " | ".join(cells) + " |")
    return [*lines, "", "Clean rewards: " + ", ".join(
        f"{label} {p[label]['clean']['mean_reward']:+.3f}" for label in p) + "."]


def table(report: dict[str, Any]) -> str:
    """The Markdown page."""
    p = report["presets"]
    lines = [
        "# Visual robustness: the starting point (issue 17)", "",
        f"`PYTHONPATH=$PWD python results/visual/baseline.py` on {report['date']} "
        f"({report['machine']}). Paper scene, starts [0, 0] and [0, 20], seed 0; the camera "
        "effects apply to the camera image, which the policy and the colour yaw tracker both "
        "see.", "",
        "## The committed controllers under each appearance preset", "",
        "Mean reward per step (both starts) as a ratio to the controller's own clean reward, "
        "with the colour yaw tracker unless named; collisions in brackets when there are any.",
        "",
        *preset_table(p), "",
        "## Camera-yaw trackers, MPC flying", "",
        "Visible share per start ([0, 0] / [0, 20]) with the colour tracker and the appearance "
        "tracker.", "",
        "| condition | colour | appearance | appearance - colour |", "|---|---|---|---|"]
    for name, row in report["trackers"].items():
        def pair(v: list[float]) -> str:
            return " / ".join(f"{x:+.2f}" if x < 0 else f"{x:.2f}" for x in v)

        lines.append(f"| {name} | {pair(row['color'])} | {pair(row['appearance'])} | "
                     f"{pair(row['difference'])} |")
    b = report["trackers"]["blue_person"]
    lines += ["", f"Blue person: calibrated ceiling (unoccluded visible share of its p(d) fit) "
              f"{b['calibrated_ceiling']:.2f}; the appearance tracker reaches "
              + " / ".join(f"{v:.2f}" for v in b["share_of_ceiling"]) + " of it.", ""]
    return "\n".join(lines)


def main() -> None:
    """Measure and write baseline.json and baseline.md."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="results/visual")
    out = Path(ap.parse_args().out)
    paper = load_scene("paper")
    t0 = time.perf_counter()
    report = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "machine": f"{platform.platform()}, {len(__import__('os').sched_getaffinity(0))}"
                         " CPUs",
              "presets_table": {name: dict(fields) for name, fields in PRESETS.items()},
              "blue_person": BLUE_PERSON,
              "presets": presets(paper), "trackers": trackers(paper)}
    report["wall_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    (out / "baseline.json").write_text(json.dumps(report, indent=2, default=list) + "\n")
    (out / "baseline.md").write_text(table(report))
    print(table(report))


if __name__ == "__main__":
    main()

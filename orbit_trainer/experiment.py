"""``orbit experiment paper``: the paper's experiments, over seeds, resumable.

1. learning curves (Fig. 3): distilled vs baseline DDPG, with the MPC's reward as a line;
2. Table I: mean per-step reward from [0, 0] and [0, 20], without the smoothness term;
3. top-down trajectories (Figs. 1, 2): distilled vs MPC, and smooth + recurrent vs MPC;
4. occlusion and safety: visible_share, min_clearance_m, collisions, smoothness;
5. our target: distilled with the onboard shot-lag estimate as a second input ("lag").

Each training run is an ``orbit train`` run directory under ``--runs``, started as its own
process (``--jobs`` at a time, one torch thread each), so a killed experiment resumes where
its runs stopped. The report is rebuilt from the run directories every time.
"""

from __future__ import annotations

import csv
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from orbit_mpc.teacher import MPCTeacher
from orbit_policy.checkpoint import read_policy_file
from orbit_policy.config import PolicyConfig
from orbit_policy.controller import DEFAULT_CHECKPOINT, PolicyController
from orbit_sim.env import OrbitEnv
from orbit_sim.generator import GeneratorConfig
from orbit_sim.plot import plot_trajectories
from orbit_sim.rollout import EpisodeResult, run_episode
from orbit_sim.scene import load_scene
from orbit_trainer.config import ExperimentConfig, RunSpec
from orbit_trainer.loop import config_changes

if TYPE_CHECKING:
    from orbit_trainer.general import GeneralConfig

NAMES = {"mpc": "MPC (teacher)", "distilled": "MPC-distilled DDPG", "baseline": "Baseline DDPG",
         "smooth": "distilled + smoothness + GRU", "lag": "distilled + shot lag input"}
"""The report's controllers and their labels, in table order."""
CONTROLLERS = tuple(NAMES)


def run_trainings(cfg: ExperimentConfig | GeneralConfig, specs: list[RunSpec] | None = None,
                  ) -> dict[str, float]:
    """Start (or resume) every run of ``specs`` (default: all of ``cfg.specs()``), ``cfg.jobs``
    at a time; returns wall seconds per run."""
    pending = list(cfg.specs() if specs is None else specs)
    running: list[tuple[RunSpec, subprocess.Popen, float]] = []
    walls: dict[str, float] = {}
    runs = Path(cfg.runs)
    while pending or running:
        while pending and len(running) < cfg.jobs:
            spec = pending.pop(0)
            d = spec.directory(runs)
            d.mkdir(parents=True, exist_ok=True)
            cmd = [sys.executable, "-m", "orbit_cli.main", "train", "--scene", cfg.scene,
                   "--episodes", str(spec.episodes), "--seed", str(spec.seed), "--out", str(d),
                   "--no-progress", *spec.args]
            log = (d / "train.log").open("a")
            print(f"start {spec.name} seed {spec.seed}: {' '.join(cmd[2:])}", flush=True)
            running.append((spec, subprocess.Popen(cmd, stdout=log, stderr=log), time.time()))
        time.sleep(2.0)
        for item in list(running):
            spec, proc, t0 = item
            if proc.poll() is None:
                continue
            running.remove(item)
            walls[f"{spec.name}/seed{spec.seed}"] = time.time() - t0
            status = "done" if proc.returncode == 0 else f"FAILED ({proc.returncode})"
            print(f"{status}: {spec.name} seed {spec.seed} in {time.time() - t0:.0f} s",
                  flush=True)
    return walls


def checkpointed(run: Path) -> tuple[int, dict[str, Any] | None]:
    """The episode of a run directory's last checkpoint (0 without one: what a resumed run
    goes on from) and its episodes.csv row (None if not logged). The log may hold a few later
    episodes, which a kill cut off before their checkpoint and a resumed run writes again."""
    ckpt = run / "last.safetensors"
    if not ckpt.exists():
        return 0, None
    episode = int(read_policy_file(ckpt)[1]["training"]["episode"])
    rows = [r for r in read_csv(run / "episodes.csv") if r["episode"] == episode]
    return episode, (rows[-1] if rows else None)


def read_csv(path: Path) -> list[dict[str, Any]]:
    """Rows of a run's CSV log, numbers parsed; of rows a resumed run wrote again for the same
    episode (and start), the last."""
    if not path.exists():
        return []
    with path.open() as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        parsed: dict[str, Any] = {}
        for k, v in r.items():
            try:
                parsed[k] = float(v)
            except (TypeError, ValueError):
                parsed[k] = v
        out.append(parsed)
    latest = {(r.get("episode"), r.get("start")): r for r in out}
    return sorted(latest.values(), key=lambda r: r.get("episode", 0))


def eval_controller(env: OrbitEnv, controller: Any) -> dict[str, EpisodeResult]:
    """Episodes from each paper start."""
    return {f"{s[0]:g},{s[1]:g}": run_episode(env, controller, tuple(s)) for s in env.scene.starts}


def _mean_std(values: list[float]) -> tuple[float, float]:
    return float(np.mean(values)), float(np.std(values))


def learning_curves(cfg: ExperimentConfig, mpc_score: float, out: Path) -> dict[str, Any]:
    """Fig. 3: eval score (mean per-step reward, both starts) against episode, mean ± std."""
    import matplotlib.pyplot as plt

    runs = Path(cfg.runs)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    curves: dict[str, Any] = {}
    for name, color in (("distilled", "tab:orange"), ("baseline", "tab:blue"),
                        ("smooth", "tab:purple"), ("lag", "tab:red")):
        per_seed_eval, per_seed_train = [], []
        for s in cfg.seeds:
            d = runs / name / f"seed{s}"
            ev = read_csv(d / "eval.csv")
            by_ep: dict[float, list[float]] = {}
            steps: dict[float, float] = {}
            for r in ev:
                by_ep.setdefault(r["episode"], []).append(r["mean_reward"])
                steps[r["episode"]] = r["env_steps"]
            if by_ep:
                per_seed_eval.append({e: float(np.mean(v)) for e, v in by_ep.items()})
                axes[1].plot([steps[e] for e in by_ep], list(per_seed_eval[-1].values()),
                             color=color, lw=0.8, alpha=0.7,
                             label=name if len(per_seed_eval) == 1 else None)
            tr = read_csv(d / "episodes.csv")
            if tr:
                per_seed_train.append(np.array([r["mean_reward"] for r in tr]))
        if per_seed_eval:
            # Each episode averages the seeds that reached it (a run may still be going).
            eps = sorted(set().union(*per_seed_eval))
            vals = [[c[e] for c in per_seed_eval if e in c] for e in eps]
            mean = np.array([np.mean(v) for v in vals])
            std = np.array([np.std(v) for v in vals])
            axes[0].plot(eps, mean, color=color, label=f"{name} ({len(per_seed_eval)} seeds)")
            axes[0].fill_between(eps, mean - std, mean + std, color=color, alpha=0.2)
            curves[name] = {"episodes": eps, "mean": mean.tolist(), "std": std.tolist(),
                            "seeds": [len(v) for v in vals]}
        k = 10
        per_seed_train = [t for t in per_seed_train if len(t) >= k]
        if per_seed_train:
            sm = [np.convolve(t, np.ones(k) / k, mode="valid") for t in per_seed_train]
            n = max(len(s) for s in sm)
            x = np.arange(k, k + n)
            cols = [[s[i] for s in sm if i < len(s)] for i in range(n)]
            mean = np.array([np.mean(c) for c in cols])
            std = np.array([np.std(c) for c in cols])
            axes[2].plot(x, mean, color=color, label=name)
            axes[2].fill_between(x, mean - std, mean + std, color=color, alpha=0.2)
    for ax, xlabel in zip(axes, ("episode", "environment steps", "episode"), strict=True):
        ax.axhline(mpc_score, color="tab:green", ls="--", label="MPC teacher")
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("mean per-step reward (no smoothness)")
    axes[0].set_title("deterministic eval from [0, 0] and [0, 20]; mean ± std")
    axes[1].set_title("the same evals against environment steps, per seed")
    axes[2].set_title("training episodes (random starts, OU noise; 10-ep mean)")
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=110)
    plt.close(fig)
    return curves


def first_episode_reaching(curve: dict[str, Any] | None, level: float) -> float | None:
    """First evaluated episode whose seed-mean score reaches ``level``."""
    if not curve:
        return None
    for e, m in zip(curve["episodes"], curve["mean"], strict=True):
        if m >= level:
            return e
    return None


TARGET_EPISODES = 100
"""Our target: the learner at or above the MPC from every start within this many episodes."""


def per_start_evals(d: Path) -> dict[int, dict[str, float]]:
    """A run's evaluations: episode -> start -> mean reward."""
    out: dict[int, dict[str, float]] = {}
    for r in read_csv(d / "eval.csv"):
        out.setdefault(int(r["episode"]), {})[r["start"]] = r["mean_reward"]
    return out


def target_check(cfg: ExperimentConfig, mpc: dict[str, float]) -> dict[str, Any]:
    """Per variant: the seed-mean eval per start at TARGET_EPISODES, the first evaluated
    episode at which that mean reaches the MPC's score of the start, and per seed the first
    episode at which it is at or above the MPC from every start."""
    out: dict[str, Any] = {}
    for name in CONTROLLERS[1:]:
        runs = {s.seed: per_start_evals(s.directory(Path(cfg.runs)))
                for s in cfg.specs() if s.name == name}
        runs = {seed: ev for seed, ev in runs.items() if ev}
        if not runs:
            continue
        starts: dict[str, Any] = {}
        for st, level in mpc.items():
            eps = sorted({e for ev in runs.values() for e in ev if st in ev[e]})
            means = {e: float(np.mean([ev[e][st] for ev in runs.values() if st in ev.get(e, {})]))
                     for e in eps}
            at = max((e for e in eps if e <= TARGET_EPISODES), default=None)
            starts[st] = {"episode": at, "seed_mean": means.get(at),
                          "first_at_mpc": next((e for e in eps if means[e] >= level), None)}
        both = {seed: next((e for e in sorted(ev) if all(
            ev[e].get(st, -np.inf) >= level for st, level in mpc.items())), None)
            for seed, ev in runs.items()}
        out[name] = {"starts": starts, "seeds_first_at_mpc_everywhere": both,
                     "seeds_within_target": sum(e is not None and e <= TARGET_EPISODES
                                                for e in both.values()),
                     "seeds": len(runs)}
    return out


def report(cfg: ExperimentConfig, walls: dict[str, float] | None = None) -> dict[str, Any]:
    """Evaluate every finished run and the MPC, and write JSON, CSV, PNGs and a README."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = load_scene(cfg.scene)
    env = OrbitEnv(scene)
    starts = [f"{s[0]:g},{s[1]:g}" for s in scene.starts]
    mpc = eval_controller(env, MPCTeacher.for_scene(scene))
    rows: list[dict[str, Any]] = []
    for st, r in mpc.items():
        rows.append({**r.metrics, "controller": "mpc", "seed": "", "start": st})
    trajectories: dict[str, dict[str, EpisodeResult]] = {"mpc": mpc}
    runs = Path(cfg.runs)
    run_info: dict[str, Any] = {}
    for spec in cfg.specs():
        d = spec.directory(runs)
        ckpt = d / "last.safetensors"
        if not ckpt.exists():
            continue
        done, row = checkpointed(d)
        complete = done >= spec.episodes
        run_info[f"{spec.name}/seed{spec.seed}"] = {
            "episodes": done, "budget": spec.episodes, "complete": complete,
            **{k: row[k] if row else None for k in ("wall_s", "env_steps", "updates")},
            "config": run_settings(d / "config.json")}
        copy_logs(d, out / "logs" / spec.name / f"seed{spec.seed}")
        if not complete:
            continue  # a run cut short is in the curves and the run table, not the tables
        res = eval_controller(env, PolicyController.from_checkpoint(str(ckpt)))
        if spec.seed == cfg.seeds[0]:
            trajectories[spec.name] = res
        for st, r in res.items():
            rows.append({**r.metrics, "controller": spec.name, "seed": spec.seed, "start": st})
    env.close()

    keys = ["mean_reward", "visible_share", "min_clearance_m", "collisions",
            "mean_cosine_smoothness", "radius_rmse_m", "altitude_rmse_m", "steps"]
    with (out / "eval.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["controller", "seed", "start", *keys],
                           extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)

    summary: dict[str, Any] = {}
    for ctrl in CONTROLLERS:
        for st in starts:
            sel = [r for r in rows if r["controller"] == ctrl and r["start"] == st]
            if not sel:
                continue
            summary.setdefault(ctrl, {})[st] = {
                k: _mean_std([float(r[k]) for r in sel if r[k] is not None])
                if any(r[k] is not None for r in sel) else None for k in keys}
            summary[ctrl][st]["n"] = len(sel)
    mpc_score = float(np.mean([summary["mpc"][st]["mean_reward"][0] for st in starts]))
    installed = install_policies(cfg, rows, run_info) if cfg.install_default else {}
    curves = learning_curves(cfg, mpc_score, out)

    for name, label in NAMES.items():
        if name in trajectories and name != "mpc" and name != "baseline":
            for st, r in trajectories[name].items():
                plot_trajectories(scene, [("MPC", trajectories["mpc"][st].positions),
                                          (label, r.positions)],
                                  out / f"trajectory_{name}_{st.replace(',', '_')}.png",
                                  title=f"{label} vs MPC from [{st}] (seed {cfg.seeds[0]})")
    result = {"scene": cfg.scene, "seeds": list(cfg.seeds), "summary": summary,
              "learning_curves": curves, "runs": run_info, "walls_this_call_s": walls or {},
              "mpc_score": mpc_score, "installed_policies": installed,
              "episodes_to_mpc_level": {n: first_episode_reaching(curves.get(n), mpc_score)
                                        for n in CONTROLLERS[1:] if n in curves},
              "target": target_check(cfg, {st: summary["mpc"][st]["mean_reward"][0]
                                           for st in starts}),
              "machine": {"platform": platform.platform(), "processor": platform.processor(),
                          "python": platform.python_version(),
                          "cpus": os.cpu_count()}}
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "README.md").write_text(render_readme(cfg, result, starts))
    return result


def generator_changes(train: dict[str, Any]) -> list[str]:
    """``field old -> new`` for each ``GeneratorConfig`` field a run's recorded ``train``
    section changed from the default."""
    default = json.loads(json.dumps(asdict(GeneratorConfig())))
    mine = {"generator": train.get("generator", default)}
    return [c.removeprefix("generator.") for c in config_changes({"generator": default}, mine)]


def run_settings(path: Path) -> str:
    """The options that tell the experiment's variants apart, as a run recorded them."""
    if not path.exists():
        return "n/a"
    c = json.loads(path.read_text())
    ddpg, policy, train = c["ddpg"], PolicyConfig.from_dict(c["policy"]), c["train"]
    inputs = "".join(f", {k.replace('_', ' ')} input" for k in policy.vector_inputs)
    smooth = train["sigma_smooth"] if train["sigma_smooth"] is not None else "of the scene"
    extras = [*(["augment " + ",".join(ddpg["augment"])] if ddpg.get("augment") else []),
              *([f"teacher margin {train['teacher_margin']:g} m"]
                if train.get("teacher_margin") else []),
              *(["generated scenes"] if train.get("scenes") == "random" else []),
              *generator_changes(train)]
    return (f"λ {ddpg['distill_lambda']:g}, starts {ddpg['learning_starts']}, "
            f"normalise_q {ddpg.get('normalise_q', False)}, OU σ {ddpg['ou_sigma']:g}, "
            f"batch {ddpg['batch_size']}, "
            f"train_every {ddpg.get('train_every', 1)}, "
            f"updates/step {ddpg.get('updates_per_step', 1)}, {policy.recurrent}, "
            f"σ_smooth {smooth}{inputs}" + "".join(f", {e}" for e in extras))


RUN_LOGS = ("config.json", "episodes.csv", "eval.csv")
"""What the report keeps of each run directory (its checkpoints and buffer stay in --runs)."""


def copy_logs(run: Path, dest: Path) -> None:
    """Copy a run's configuration and CSV logs next to the report."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in RUN_LOGS:
        if (run / name).exists():
            shutil.copyfile(run / name, dest / name)


INSTALLED = {"distilled": "default.safetensors", "lag": "shot_lag.safetensors"}
"""The policy files the best seed of a variant is copied to, next to DEFAULT_CHECKPOINT: the
image-only policy used when none is named, and the shot-lag policy."""


def install_policies(cfg: ExperimentConfig, rows: list[dict[str, Any]],
                     run_info: dict[str, Any]) -> dict[str, dict]:
    """Install the best seed of each variant of :data:`INSTALLED` whose runs are all
    complete; what was installed, by variant."""
    out = {}
    for name, file in INSTALLED.items():
        specs = [s for s in cfg.specs() if s.name == name]
        if specs and all(run_info.get(f"{name}/seed{s.seed}", {}).get("complete")
                         for s in specs):
            out[name] = install_best_seed(cfg, rows, specs[0],
                                          DEFAULT_CHECKPOINT.with_name(file))
    return out


def install_best_seed(cfg: ExperimentConfig, rows: list[dict[str, Any]], spec: RunSpec,
                      dest: Path) -> dict[str, Any]:
    """Copy the last checkpoint of the best seed of variant ``spec.name`` to ``dest``: of the
    seeds that collide from neither start, the one with the best mean reward over both (any
    seed if all collide)."""
    scores: dict[int, list[float]] = {}
    collided: set[int] = set()
    for r in rows:
        if r["controller"] == spec.name:
            scores.setdefault(int(r["seed"]), []).append(float(r["mean_reward"]))
            if float(r["collisions"]) > 0:
                collided.add(int(r["seed"]))
    seed = max(scores, key=lambda s: (s not in collided, np.mean(scores[s])))
    src = RunSpec(spec.name, seed, spec.episodes, ()).directory(Path(cfg.runs))
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src / "last.safetensors", dest)
    return {"seed": seed, "source": str(src / "last.safetensors"), "installed": str(dest),
            "mean_reward": float(np.mean(scores[seed])), "collision_free": seed not in collided}


def _fmt(cell: tuple[float, float] | None, digits: int = 3) -> str:
    if cell is None:
        return "n/a"
    m, s = cell
    return f"{m:.{digits}f} ± {s:.{digits}f}" if s > 0 else f"{m:.{digits}f}"


def render_readme(cfg: ExperimentConfig, result: dict[str, Any], starts: list[str]) -> str:
    """The report's Markdown: Table I, the occlusion/safety table, the runs, the figures."""
    s = result["summary"]
    names = NAMES
    lines = ["# The paper's experiments, reproduced in the orbit paper scene", "",
             "Generated by `orbit experiment paper` (orbit_trainer/experiment.py); rerun it to "
             "regenerate this folder from the run directories.", "",
             "Policies are evaluated deterministically (no exploration noise), from their last "
             "checkpoint, one episode per start; ± is the standard deviation over seeds.", "",
             "## Table I: mean per-step reward, without the smoothness term", "",
             "| controller | " + " | ".join(f"[{st}]" for st in starts) + " | seeds |",
             "| --- | " + " | ".join("---" for _ in starts) + " | --- |"]
    for ctrl in CONTROLLERS:
        if ctrl in s:
            cells = [_fmt(s[ctrl][st]["mean_reward"]) if st in s[ctrl] else "n/a"
                     for st in starts]
            n = s[ctrl][starts[0]]["n"] if starts[0] in s[ctrl] else 0
            lines.append(f"| {names[ctrl]} | " + " | ".join(cells) + f" | {n} |")
    lines += ["", "## Occlusion and safety", "",
              "| controller | start | visible_share | min_clearance_m | collisions | "
              "mean_cosine_smoothness | radius_rmse_m |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for ctrl in CONTROLLERS:
        for st in starts:
            if ctrl in s and st in s[ctrl]:
                c = s[ctrl][st]
                lines.append(f"| {names[ctrl]} | [{st}] | {_fmt(c['visible_share'], 2)} | "
                             f"{_fmt(c['min_clearance_m'], 2)} | {_fmt(c['collisions'], 1)} | "
                             f"{_fmt(c['mean_cosine_smoothness'], 2)} | "
                             f"{_fmt(c['radius_rmse_m'], 2)} |")
    lines += ["", "## Learning curves (Fig. 3)", "", "![learning curves](learning_curves.png)", "",
              f"MPC level (its mean eval score over both starts): {result['mpc_score']:.3f}. "
              "First evaluated episode at which the seed-mean eval score reaches it: "
              + ", ".join(f"{k}: {v if v is not None else 'never'}"
                          for k, v in result["episodes_to_mpc_level"].items()) + ".", "",
              f"## Our target: at or above the MPC from every start within {TARGET_EPISODES} "
              "episodes", "",
              "| controller | " + " | ".join(
                  f"[{st}] seed mean at ep. ≤ {TARGET_EPISODES} | [{st}] first ep. ≥ MPC"
                  for st in starts) + " | seeds ≥ MPC everywhere by ep. "
              f"{TARGET_EPISODES} | per seed: first ep. ≥ MPC everywhere |",
              "| --- | " + " | ".join("--- | ---" for _ in starts) + " | --- | --- |"]
    for name, t in result["target"].items():
        cells = []
        for st in starts:
            c = t["starts"][st]
            mean = "n/a" if c["seed_mean"] is None else f"{c['seed_mean']:.3f} (ep. {c['episode']})"
            cells += [mean, str(c["first_at_mpc"] or "never")]
        seeds = ", ".join(f"{s}: {e or 'never'}" for s, e in
                          t["seeds_first_at_mpc_everywhere"].items())
        lines.append(f"| {names[name]} | " + " | ".join(cells)
                     + f" | {t['seeds_within_target']} of {t['seeds']} | {seeds} |")
    lines += ["", "## Trajectories (Figs. 1, 2)", ""]
    for f in sorted(Path(cfg.out).glob("trajectory_*.png")):
        lines.append(f"![{f.stem}]({f.name})")
    installed = result["installed_policies"]
    if not installed:
        lines += ["", "No policy was installed: no variant of `orbit_trainer.experiment."
                  "INSTALLED` has all its runs complete (or `--no-install-default`)."]
    for name, d in installed.items():
        lines += ["", f"`orbit_policy/checkpoints/{INSTALLED[name]}` is the last checkpoint "
                  f"of {names[name]} seed {d['seed']}, the seed whose final policy scores best "
                  f"here ({d['mean_reward']:.3f})"
                  + (" of those that do not collide." if d["collision_free"] else
                     "; every seed collides from some start.")]
    lines += ["", "## Runs", "", "Only complete runs (episodes = budget) enter the tables; "
              "a run cut short shows in the learning curves up to where it got. Each run's "
              "configuration and CSV logs (every loss, reward term and evaluation) are in "
              "[`logs/`](logs).", "",
              "| run | episodes / budget | env steps | updates | wall time | its config.json |",
              "| --- | --- | --- | --- | --- | --- |"]
    for name, r in result["runs"].items():
        wall = f"{r['wall_s'] / 60:.1f} min" if r["wall_s"] else "n/a"
        lines.append(f"| {name} | {r['episodes']} / {r['budget']} | {r['env_steps']:.0f} | "
                     f"{r['updates']:.0f} | {wall} | {r['config']} |")
    lines += ["", "Each run is `orbit train --scene " + cfg.scene
              + " --episodes N --seed S --out DIR` with these arguments:", ""]
    commands = {spec.name: " ".join(spec.args) for spec in cfg.specs()}
    lines += [f"- {name}: `{args}`" for name, args in commands.items()]
    m = result["machine"]
    lines += ["", f"Machine: {m['platform']}, {m['cpus']} CPUs, Python {m['python']}, no GPU. "
              "Wall time is the training loop's own time "
              "(collection + updates; the periodic evaluations not counted), "
              f"{cfg.jobs} runs in parallel, one torch thread each.", ""]
    return "\n".join(lines)

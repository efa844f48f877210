"""``orbit experiment general``: the general policy of issue 12 over seeds, resumable.

Each seed is an ``orbit train --scenes random`` run directory under ``--runs`` (``seed<S>``;
the image-only variant under ``image_only/seed<S>``), started as its own process like the runs
of ``orbit experiment paper`` (:func:`orbit_trainer.experiment.run_trainings`): a complete run
is reused, a partial one resumed. Every ``suite_every`` episodes a run's current actor flies
the dev suite (:class:`SuiteCurve`, ``suite_eval.csv`` in the run); the MPC's side of the suite
is deterministic per episode, so it is flown once per experiment and cached as JSON in the
runs directory (:func:`mpc_reference`). The report (README.md, results.json, suite_curve.png,
trajectories) is rebuilt from the run directories every time.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import platform
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from orbit_cli.suite import (
    Reference,
    SuiteConfig,
    reference_episodes,
    run_suite,
    suite_scenes,
    write_suite,
)
from orbit_mpc.teacher import MPCTeacher
from orbit_policy.controller import DEFAULT_CHECKPOINT, PolicyController
from orbit_sim.env import OrbitEnv
from orbit_sim.plot import plot_trajectories
from orbit_sim.rollout import run_episode
from orbit_sim.scene import load_scene
from orbit_trainer.config import RunSpec, integer
from orbit_trainer.experiment import (
    checkpointed,
    copy_logs,
    eval_controller,
    read_csv,
    run_settings,
    run_trainings,
)
from orbit_trainer.loop import ActorController, CsvLog

if TYPE_CHECKING:
    from orbit_trainer.loop import Trainer

GENERAL_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("general.safetensors")
"""Where the best seed is installed when it meets every target (default.safetensors stays)."""

SUITE_FIELDS = ["episode", "env_step", "ratio_to_mpc", "min_scene_ratio", "collisions",
                "early_ends", "mean_reward", "radius_rmse_m", "altitude_rmse_m",
                "orbit_not_reached", "wall_s"]
"""The columns of a run's ``suite_eval.csv``, one row per dev-suite evaluation."""


@dataclass(frozen=True)
class SuiteCurveConfig:
    """The dev-suite learning curve of one run (``orbit train --suite-every K``)."""

    suite: str = "orbit_sim/scenes/suite"
    """Folder of scene files flown at each evaluation."""
    every: int = 0
    """Evaluate every this many episodes (and after the last); 0 = off, ``orbit train``'s
    default, so a normal run pays nothing."""
    cache: str = ""
    """JSON file of the MPC's suite episodes (computed on first use, reused while the suite,
    ``seed`` and ``max_steps`` are unchanged); "" = ``suite_mpc.json`` in the run directory."""
    seed: int = 0
    """Reset seed of each scene's first episode (``orbit eval --suite --seed``)."""
    max_steps: int | None = None
    """Override of every suite scene's episode length (tests); None keeps the files'."""

    def __post_init__(self) -> None:
        integer("every", self.every, 0)
        if self.max_steps is not None:
            integer("max_steps", self.max_steps, 1)

    def suite_config(self) -> SuiteConfig:
        """How :func:`run_suite` flies it (no progress bar: it runs inside a training)."""
        return SuiteConfig(seed=self.seed, max_steps=self.max_steps, progress=False)


def suite_key(cfg: SuiteCurveConfig) -> str:
    """Hash of what the MPC's suite episodes depend on: the scene files (and their
    calibrations), the seed and the episode length."""
    h = hashlib.sha256(json.dumps([cfg.seed, cfg.max_steps]).encode())
    for f in sorted(Path(cfg.suite).glob("*.toml")) + sorted(Path(cfg.suite).glob("*.json")):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def mpc_reference(cfg: SuiteCurveConfig, cache: Path) -> Reference:
    """The MPC's episodes of the suite: read from ``cache`` if it holds this suite's (same
    :func:`suite_key`), else flown once and written there (atomically)."""
    key = suite_key(cfg)
    if cache.exists():
        saved = json.loads(cache.read_text())
        if saved.get("key") == key:
            return saved["episodes"]
    report = run_suite(Path(cfg.suite), MPCTeacher.for_scene, cfg.suite_config(), label="mpc")
    data = {"key": key, "suite": cfg.suite, "seed": cfg.seed, "max_steps": cfg.max_steps,
            "ratio_to_mpc": report["ratio_to_mpc"], "mean_reward": report["mean_reward"],
            "wall_s": report["wall_s"], "episodes": reference_episodes(report)}
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(cache)
    return data["episodes"]


class SuiteCurve:
    """``Trainer.train(on_episode=...)``: every ``cfg.every`` episodes (and after the last)
    the run's current deterministic actor flies the suite against the cached MPC episodes,
    and one row goes to ``suite_eval.csv`` (rows a killed run wrote past its last checkpoint
    are dropped when the resumed run writes again)."""

    def __init__(self, cfg: SuiteCurveConfig) -> None:
        self.cfg = cfg
        self._reference: Reference | None = None

    def __call__(self, trainer: Trainer) -> None:
        final = trainer.episode >= trainer.cfg.episodes
        if trainer.episode % self.cfg.every and not final:
            return
        if self._reference is None:
            cache = Path(self.cfg.cache) if self.cfg.cache else trainer.out / "suite_mpc.json"
            self._reference = mpc_reference(self.cfg, cache)
        actor = ActorController(trainer.agent)
        r = run_suite(Path(self.cfg.suite), lambda scene: actor, self.cfg.suite_config(),
                      label="actor", reference=self._reference)
        log = CsvLog(trainer.out / "suite_eval.csv", SUITE_FIELDS, trainer.episode - 1)
        log.write({**{k: r[k] for k in SUITE_FIELDS[2:]}, "episode": trainer.episode,
                   "env_step": trainer.env_steps})
        log.close()


MAIN = "general"
"""The variant of the issue: the inputs of :class:`GeneralConfig`."""
IMAGE_ONLY = "image_only"
"""The paper's image-only configuration on the same distribution and settings."""


@dataclass(frozen=True)
class GeneralRun(RunSpec):
    """A run of the experiment: the main variant's seeds directly under ``--runs`` (where the
    lead's ``runs/general/seed0`` already is), the image-only variant's in its own folder."""

    def directory(self, runs: Path) -> Path:
        """Where the run lives."""
        return runs / f"seed{self.seed}" if self.name == MAIN else super().directory(runs)


@dataclass(frozen=True)
class GeneralConfig:
    """What ``orbit experiment general`` runs. The DDPG settings are those that worked for the
    paper scene's shot-lag runs (``orbit experiment paper``, results/paper): a starting point,
    not yet tuned on the dev suite."""

    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds."""
    episodes: int = 400
    """Episode budget per run (each episode a new generated scene)."""
    image_only_episodes: int = 0
    """Episode budget of the image-only runs (inputs ``image``, same settings), one per seed;
    0 skips them."""
    scene: str = "paper"
    """Evaluation scene of the runs (their eval.csv) and of the report's paper-start check."""
    inputs: tuple[str, ...] = ("image", "shot", "shot_lag", "altitude")
    """Policy inputs of the main variant (PolicyConfig.inputs)."""
    distill_lambda: float = 5.0
    """λ of eq. 7 (the shot-lag runs' value)."""
    updates_per_step: int = 4
    """Minibatch updates per environment step."""
    ou_sigma: float = 0.05
    """Ornstein-Uhlenbeck noise scale (normalised action units)."""
    normalise_q: bool = True
    """TD3+BC normalisation of the -Q term."""
    learning_starts: int = 250
    """Environment steps before the first update."""
    eval_every: int = 25
    """Period of the runs' evaluations from the paper starts (eval.csv), in episodes."""
    checkpoint_every: int = 5
    """Checkpoint period of the runs (episodes): a sampled-scene episode is dear to replay."""
    suite: str = "orbit_sim/scenes/suite"
    """The dev suite: the learning curve's and the report's scenes."""
    suite_every: int = 50
    """Dev-suite evaluation period of every run (episodes; and after the last)."""
    suite_seed: int = 0
    """Reset seed of each suite scene's first episode."""
    suite_max_steps: int | None = None
    """Override of the suite scenes' episode length (tests); None keeps the files'."""
    train_config: str | None = None
    """An ``orbit train --config`` file every run also takes, under the experiment's own
    settings (which win): e.g. ``results/general/blocking.yaml`` for another scene
    distribution (``train.generator``). None: the defaults."""
    runs: str = "runs/general"
    """Where the run directories and the MPC's suite cache go."""
    out: str = "results/general"
    """Where the report goes (committed)."""
    jobs: int = 2
    """Training processes at a time (one torch thread each)."""
    install: bool = False
    """(``--install-default``) Copy the best seed to
    ``orbit_policy/checkpoints/general.safetensors`` if it meets every target of the issue
    (never to default.safetensors)."""

    def __post_init__(self) -> None:
        integer("episodes", self.episodes, 1)
        integer("image_only_episodes", self.image_only_episodes, 0)
        integer("suite_every", self.suite_every, 1)
        integer("jobs", self.jobs, 1)

    def curve(self) -> SuiteCurveConfig:
        """The runs' dev-suite curve, against the experiment's cached MPC episodes."""
        return SuiteCurveConfig(suite=self.suite, every=self.suite_every,
                                cache=str(Path(self.runs) / "suite_mpc.json"),
                                seed=self.suite_seed, max_steps=self.suite_max_steps)

    def args(self, inputs: tuple[str, ...]) -> tuple[str, ...]:
        """The ``orbit train`` arguments of a run with ``inputs`` (beyond scene, episodes,
        seed and out, which :func:`run_trainings` adds)."""
        c = self.curve()
        return ("--scenes", "random", *self.train_args(inputs),
                *(("--config", self.train_config) if self.train_config else ()),
                "--suite", c.suite, "--suite-every", str(c.every), "--suite-cache", c.cache,
                "--suite-seed", str(c.seed),
                *(("--suite-max-steps", str(c.max_steps)) if c.max_steps else ()))

    def train_args(self, inputs: tuple[str, ...]) -> tuple[str, ...]:
        """The inputs, DDPG settings and evaluation and checkpoint periods as ``orbit train``
        arguments (what ``orbit experiment shots`` shares)."""
        return ("--inputs", ",".join(inputs),
                "--distill-lambda", f"{self.distill_lambda:g}",
                "--updates-per-step", str(self.updates_per_step),
                "--ou-sigma", f"{self.ou_sigma:g}",
                *(("--normalise-q",) if self.normalise_q else ()),
                "--learning-starts", str(self.learning_starts),
                "--eval-every", str(self.eval_every),
                "--checkpoint-every", str(self.checkpoint_every))

    def specs(self) -> list[RunSpec]:
        """Every run, seed by seed: the main variant, then the image-only one."""
        out: list[RunSpec] = []
        for s in self.seeds:
            out.append(GeneralRun(MAIN, s, self.episodes, self.args(self.inputs)))
            if self.image_only_episodes:
                out.append(GeneralRun(IMAGE_ONLY, s, self.image_only_episodes,
                                      self.args(("image",))))
        return out


def pending(cfg: GeneralConfig) -> list[RunSpec]:
    """The runs still to train: a run directory whose last checkpoint holds its whole budget
    is reused as it is, any other is started or resumed."""
    runs = Path(cfg.runs)
    return [s for s in cfg.specs() if checkpointed(s.directory(runs))[0] < s.episodes]


TARGETS = (("ratio_to_mpc", "dev suite ratio to MPC ≥ 0.9"),
           ("min_scene_ratio", "min scene ratio ≥ 0.75"),
           ("collisions", "0 collisions"),
           ("early_ends", "0 early ends"),
           ("worst_radius_rmse_m", "radius RMSE ≤ 0.5 m, every shot"),
           ("worst_altitude_rmse_m", "altitude RMSE ≤ 0.3 m, every shot"),
           ("paper_0,0", "paper [0, 0] ≥ MPC"),
           ("paper_0,20", "paper [0, 20] ≥ MPC"))
"""The issue's targets (key of a run's row, label), all measured without a safety filter."""


def target_met(key: str, row: dict[str, Any], mpc_paper: dict[str, float]) -> bool:
    """Whether a run's evaluated row meets the target ``key`` (a missing value does not)."""
    v = row[key]
    if v is None:
        return False
    if key.startswith("paper_"):
        return v >= mpc_paper[key.removeprefix("paper_")]
    limits = {"ratio_to_mpc": (0.9, 1), "min_scene_ratio": (0.75, 1), "collisions": (0, -1),
              "early_ends": (0, -1), "worst_radius_rmse_m": (0.5, -1),
              "worst_altitude_rmse_m": (0.3, -1)}
    level, sign = limits[key]
    return v >= level if sign > 0 else v <= level


def _worst(rows: list[dict[str, Any]], key: str) -> float | None:
    """The largest per-scene RMSE; None (not met) if a scene's orbit was never reached."""
    if any(r[key] is None or r["orbit_not_reached"] for r in rows):
        return None
    return float(max(r[key] for r in rows))


def evaluate_run(cfg: GeneralConfig, spec: RunSpec, reference: Reference, env: OrbitEnv,
                 out: Path) -> tuple[dict[str, Any], PolicyController]:
    """A run's last checkpoint on the dev suite (against the cached MPC) and from the paper
    starts; its row of the report."""
    d = spec.directory(Path(cfg.runs))
    ctrl = PolicyController.from_checkpoint(d / "last.safetensors")
    suite = run_suite(Path(cfg.suite), lambda scene: ctrl, cfg.curve().suite_config(),
                      label=f"{spec.name}/seed{spec.seed}", reference=reference)
    name = spec.directory(Path(".")).as_posix()
    write_suite(suite, out / "suite" / name)
    paper = eval_controller(env, ctrl)
    done, logged = checkpointed(d)
    curve = read_csv(d / "suite_eval.csv")
    copy_logs(d, out / "logs" / name)
    if (d / "suite_eval.csv").exists():
        shutil.copyfile(d / "suite_eval.csv", out / "logs" / name / "suite_eval.csv")
    scenes = list(suite["scenes"].values())
    row = {"run": name, "variant": spec.name, "seed": spec.seed,
           "episodes": done, "budget": spec.episodes, "complete": done >= spec.episodes,
           **{k: suite[k] for k in ("ratio_to_mpc", "min_scene_ratio", "collisions",
                                    "early_ends", "mean_reward", "radius_rmse_m",
                                    "altitude_rmse_m", "orbit_not_reached", "visible_share")},
           "worst_radius_rmse_m": _worst(scenes, "radius_rmse_m"),
           "worst_altitude_rmse_m": _worst(scenes, "altitude_rmse_m"),
           "per_scene": {n: {k: r[k] for k in ("ratio_to_mpc", "radius_rmse_m",
                                               "altitude_rmse_m", "collisions", "early_ends",
                                               "orbit_not_reached")}
                         for n, r in suite["scenes"].items()},
           **{f"paper_{st}": r.metrics["mean_reward"] for st, r in paper.items()},
           "train_wall_s": logged["wall_s"] if logged else None,
           "env_steps": logged["env_steps"] if logged else None,
           "suite_eval_wall_s": float(sum(r["wall_s"] for r in curve)),
           "curve": [{k: r[k] for k in SUITE_FIELDS} for r in curve],
           "config": run_settings(d / "config.json")}
    return row, ctrl


TRAJECTORY_SCENES = ("open14", "clockwise", "radius10")
"""Suite scenes whose first episode the report draws for the best seed (else the first 3)."""


def plot_best(cfg: GeneralConfig, ctrl: PolicyController, label: str, out: Path) -> list[str]:
    """Top-down paths of ``ctrl`` on three suite scenes (their first start and seed), over
    the scene and its commanded orbit; the file names."""
    scenes = suite_scenes(Path(cfg.suite), cfg.suite_max_steps)
    chosen = [s for s in scenes if s.name in TRAJECTORY_SCENES] or scenes[:3]
    files = []
    for scene in chosen[:3]:
        env = OrbitEnv(scene)
        try:
            r = run_episode(env, ctrl, tuple(scene.starts[0]), seed=cfg.suite_seed)
        finally:
            env.close()
        f = f"trajectory_{scene.name}.png"
        o = scene.orbit
        plot_trajectories(scene, [(label, r.positions)], out / f,
                          title=f"{label} on {scene.name} from "
                                f"[{scene.starts[0][0]:.1f}, {scene.starts[0][1]:.1f}]: shot "
                                f"r {o.radius:+g} m, z {o.altitude:g} m, v {o.speed:g} m/s")
        files.append(f)
    return files


def plot_curve(rows: list[dict[str, Any]], out: Path) -> None:
    """suite_curve.png: the dev-suite ratio and min scene ratio against episode, per run."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
    for key, ax, level in (("ratio_to_mpc", axes[0], 0.9), ("min_scene_ratio", axes[1], 0.75)):
        for r in rows:
            pts = [(c["episode"], c[key]) for c in r["curve"] if isinstance(c[key], float)]
            line = ax.plot(*zip(*pts, strict=True), marker="o", ms=3,
                           ls="-" if r["variant"] == MAIN else "--",
                           label=r["run"])[0] if pts else None
            if r[key] is not None:
                ax.plot(r["episodes"], r[key], marker="*", ms=11, ls="none",
                        color=line.get_color() if line else None,
                        label=f"{r['run']}: report's checkpoint")
        ax.axhline(level, color="tab:green", ls=":", label=f"target {level}")
        ax.axhline(1.0, color="grey", lw=0.8, label="MPC")
        ax.set_xlabel("training episode")
        ax.set_ylabel(key)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_title("dev suite: mean reward / the MPC's (deterministic actor)")
    axes[1].set_title("dev suite: the worst scene's ratio")
    fig.tight_layout()
    fig.savefig(out / "suite_curve.png", dpi=110)
    plt.close(fig)


def _mean_std(rows: list[dict[str, Any]], key: str) -> tuple[float, float] | None:
    v = [r[key] for r in rows if r[key] is not None]
    return (float(np.mean(v)), float(np.std(v))) if len(v) == len(rows) and v else None


SUMMARY_KEYS = ("ratio_to_mpc", "min_scene_ratio", "collisions", "early_ends",
                "radius_rmse_m", "altitude_rmse_m", "worst_radius_rmse_m",
                "worst_altitude_rmse_m", "paper_0,0", "paper_0,20", "train_wall_s",
                "suite_eval_wall_s")
"""The per-seed figures that get a mean ± std over a variant's complete runs."""


def report(cfg: GeneralConfig, walls: dict[str, float] | None = None) -> dict[str, Any]:
    """Evaluate every run that has a checkpoint (complete or not, marked) and write
    results.json, README.md, suite_curve.png, the trajectories and, if the best complete seed
    meets every target, install it."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(cfg.curve().cache)
    reference = mpc_reference(cfg.curve(), cache)
    mpc_suite = json.loads(cache.read_text())
    scene = load_scene(cfg.scene)
    env = OrbitEnv(scene)
    try:
        mpc_paper = {st: r.metrics["mean_reward"]
                     for st, r in eval_controller(env, MPCTeacher.for_scene(scene)).items()}
        rows, ctrls = [], {}
        for spec in cfg.specs():
            if (spec.directory(Path(cfg.runs)) / "last.safetensors").exists():
                row, ctrls[row["run"]] = evaluate_run(cfg, spec, reference, env, out)
                row["targets"] = {k: target_met(k, row, mpc_paper) for k, _ in TARGETS}
                row["all_targets"] = all(row["targets"].values())
                rows.append(row)
    finally:
        env.close()
    summary = {}
    for variant in (MAIN, IMAGE_ONLY):
        done = [r for r in rows if r["variant"] == variant and r["complete"]]
        if done:
            summary[variant] = {"seeds": len(done),
                                **{k: _mean_std(done, k) for k in SUMMARY_KEYS}}
    plot_curve(rows, out)
    main = [r for r in rows if r["variant"] == MAIN]
    complete = [r for r in main if r["complete"]]
    # The best seed: most targets met, then the best dev-suite ratio (partial runs only when
    # no run is complete, for the figures; they are never installed).
    pool = complete or main
    best = max(pool, key=lambda r: (sum(r["targets"].values()), r["ratio_to_mpc"] or -np.inf),
               default=None)
    trajectories = plot_best(cfg, ctrls[best["run"]], best["run"], out) if best else []
    installed = None
    if cfg.install and best is not None and best["complete"] and best["all_targets"]:
        GENERAL_CHECKPOINT.parent.mkdir(parents=True, exist_ok=True)
        src = Path(cfg.runs) / best["run"] / "last.safetensors"
        shutil.copyfile(src, GENERAL_CHECKPOINT)
        installed = {"run": best["run"], "source": str(src), "installed": str(GENERAL_CHECKPOINT)}
    result = {"suite": cfg.suite, "scene": cfg.scene, "config": dataclasses.asdict(cfg),
              "mpc_suite": {k: mpc_suite[k] for k in ("ratio_to_mpc", "mean_reward", "wall_s")},
              "mpc_paper": mpc_paper, "runs": rows, "summary": summary,
              "best": best["run"] if best else None, "installed": installed,
              "trajectories": trajectories, "walls_this_call_s": walls or {},
              "shots": {s.name: dataclasses.asdict(s.orbit)
                        for s in suite_scenes(Path(cfg.suite), cfg.suite_max_steps)},
              "machine": {"platform": platform.platform(), "processor": platform.processor(),
                          "python": platform.python_version(), "cpus": os.cpu_count(),
                          "load_1_5_15": list(os.getloadavg())}}
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    with (out / "runs.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["run", "episodes", "budget", *SUMMARY_KEYS,
                                          "all_targets"], extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    (out / "README.md").write_text(render_readme(cfg, result))
    return result


def _f(v: Any, digits: int = 3) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, tuple):
        m, s = v
        return f"{m:.{digits}f} ± {s:.{digits}f}"
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def _minutes(v: float | None) -> str:
    return "n/a" if v is None else f"{v / 60:.1f} min"


def render_readme(cfg: GeneralConfig, res: dict[str, Any]) -> str:
    """The report's Markdown."""
    rows, mpc = res["runs"], res["mpc_paper"]
    lines = ["# The general policy: randomised training, judged on the dev suite", "",
             "Generated by `orbit experiment general` (orbit_trainer/general.py); rerun it "
             "(with `--report-only` to train nothing) to regenerate this folder from the run "
             "directories.", "",
             f"Each run trains on generated scenes (`orbit train --scenes random`) with the "
             f"inputs {', '.join(cfg.inputs)} and the settings of the paper scene's shot-lag "
             f"runs (λ {cfg.distill_lambda:g}, {cfg.updates_per_step} updates per step, OU σ "
             f"{cfg.ou_sigma:g}, normalise_q {cfg.normalise_q}, learning starts "
             f"{cfg.learning_starts}): a starting point, not tuned on the dev suite yet. "
             "Policies fly deterministically "
             f"from their last checkpoint, without a safety filter, on every episode of "
             f"`{cfg.suite}` (`orbit eval --suite`) against the MPC's episodes (flown once, "
             f"cached: MPC mean reward {res['mpc_suite']['mean_reward']:.3f}), and from the "
             f"paper starts of `{cfg.scene}` (MPC: "
             + ", ".join(f"[{st}] {v:.3f}" for st, v in mpc.items()) + ").", ""]
    if (Path(cfg.out) / "baseline_suite.md").exists():
        lines += ["The committed policies (the paper-scene image-only default and the shot-lag "
                  "policy) on the same suite: [baseline_suite.md](baseline_suite.md) "
                  "(`python -m orbit_cli.suite_baseline`).", ""]
    if not any(r["variant"] == IMAGE_ONLY for r in rows):
        lines += ["No image-only run of this experiment exists yet "
                  "(`--image-only-episodes N`).", ""]
    partial = [r["run"] for r in rows if not r["complete"]]
    if not rows:
        lines += ["No run has a checkpoint yet.", ""]
    if partial:
        lines += [f"**Incomplete runs** ({', '.join(partial)}; rerun the command to resume "
                  "them): their rows are their latest "
                  "checkpoint, an interim figure, not a result; they enter neither the "
                  "mean ± std nor the installation.", ""]
    lines += ["## Per seed", "",
              "| run | episodes | ratio to MPC | min scene ratio | collisions | early ends | "
              "radius RMSE (m) | worst scene radius RMSE | altitude RMSE (m) | worst scene "
              "altitude RMSE | paper [0, 0] | paper [0, 20] | training wall | suite evals wall |",
              "|" + "---|" * 14]
    for r in rows:
        lines.append(f"| {r['run']} | {r['episodes']} / {r['budget']} | "
                     f"{_f(r['ratio_to_mpc'])} | {_f(r['min_scene_ratio'])} | "
                     f"{r['collisions']} | {r['early_ends']} | {_f(r['radius_rmse_m'], 2)} | "
                     f"{_f(r['worst_radius_rmse_m'], 2)} | {_f(r['altitude_rmse_m'], 2)} | "
                     f"{_f(r['worst_altitude_rmse_m'], 2)} | {_f(r['paper_0,0'])} | "
                     f"{_f(r['paper_0,20'])} | {_minutes(r['train_wall_s'])} | "
                     f"{_minutes(r['suite_eval_wall_s'])} |")
    for variant, s in res["summary"].items():
        lines.append(f"| **{variant}, mean ± std of {s['seeds']} complete** | | "
                     f"{_f(s['ratio_to_mpc'])} | {_f(s['min_scene_ratio'])} | "
                     f"{_f(s['collisions'], 1)} | {_f(s['early_ends'], 1)} | "
                     f"{_f(s['radius_rmse_m'], 2)} | {_f(s['worst_radius_rmse_m'], 2)} | "
                     f"{_f(s['altitude_rmse_m'], 2)} | {_f(s['worst_altitude_rmse_m'], 2)} | "
                     f"{_f(s['paper_0,0'])} | {_f(s['paper_0,20'])} | | |")
    lines += ["", "A worst-scene RMSE is n/a when some episode of a scene never reached the "
              "orbit (its RMSE is undefined, and the target is then not met). Training wall is "
              "the loop's own time over its training episodes (collection + updates; the "
              "periodic paper-start evaluations not counted), suite evals wall the time of its "
              "dev-suite evaluations.", "", "## Targets of issue 12", ""]
    if rows:
        lines += ["| target | " + " | ".join(
                      r["run"] + ("" if r["complete"] else " (partial)") for r in rows) + " |",
                  "|---|" + "---|" * len(rows)]
        for key, label in TARGETS:
            cells = []
            for r in rows:
                v = r[key]
                digits = 0 if key in ("collisions", "early_ends") else 3
                miss = (f", orbit not reached in {r['orbit_not_reached']} episodes"
                        if key.startswith("worst_") and r["orbit_not_reached"] else "")
                cells.append(f"{'met' if r['targets'][key] else '**not met**'} "
                             f"({_f(v, digits)}{miss})")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        walls = []
        for r in rows:
            wall = (r["train_wall_s"] or 0.0) + r["suite_eval_wall_s"]
            verdict = ("n/a" if not r["complete"] else "met" if wall <= 7200 else "**not met**")
            walls.append(f"{verdict} ({_minutes(wall)}{'' if r['complete'] else ' so far'})")
        lines.append("| wall time per seed ≤ 2 h (aim) | " + " | ".join(walls) + " |")
    lines += ["", "## Radius and altitude RMSE per commanded shot", "",
              "Over the orbit phase, RMS over a scene's episodes that reached it (m); "
              "targets ≤ 0.5 / ≤ 0.3.", "",
              "| scene | shot (r, z, v) | " + " | ".join(r["run"] for r in rows) + " |",
              "|---|---|" + "---|" * len(rows)]
    for name, o in res["shots"].items():
        cells = []
        for r in rows:
            p = r["per_scene"][name]
            miss = f", {p['orbit_not_reached']} not reached" if p["orbit_not_reached"] else ""
            cells.append(f"{_f(p['radius_rmse_m'], 2)} / {_f(p['altitude_rmse_m'], 2)}{miss}")
        lines.append(f"| {name} | {o['radius']:+g} m, {o['altitude']:g} m, {o['speed']:g} m/s"
                     " | " + " | ".join(cells) + " |")
    lines += ["", "## Learning curve of the dev-suite ratio", "",
              "![dev-suite learning curve](suite_curve.png)", "",
              f"Every {cfg.suite_every} episodes (and after the last) each run's current actor "
              "flies the suite (`suite_eval.csv` in the run, copied to [`logs/`](logs)).", ""]
    for r in rows:
        pts = ", ".join(f"{c['episode']:.0f}: {_f(c['ratio_to_mpc'])}" for c in r["curve"])
        lines.append(f"- {r['run']}: {pts or 'no evaluation yet'}")
    lines += ["", "## Trajectories", ""]
    if res["best"]:
        lines += [f"The best seed ({res['best']}: most targets met, then the best ratio) on "
                  "three suite scenes, first start; the dashed circle is the commanded orbit.",
                  ""]
        lines += [f"![{f}]({f})" for f in res["trajectories"]]
    lines += ["", "## Installed policy", ""]
    if res["installed"]:
        lines.append(f"`orbit_policy/checkpoints/general.safetensors` is {res['installed']['run']}"
                     "'s last checkpoint: it meets every target above.")
    else:
        lines.append("None: no complete seed meets every target (or `--no-install`); "
                     "`general.safetensors` is installed only then, and default.safetensors "
                     "is never replaced by this experiment.")
    lines += ["", "## Runs", "", "| run | env steps | config |", "|---|---|---|"]
    lines += [f"| {r['run']} | {_f(r['env_steps'], 0)} | {r['config']} |" for r in rows]
    m = res["machine"]
    lines += ["", f"Machine: {m['platform']}, {m['cpus']} CPUs, Python {m['python']}, no GPU; "
              f"1/5/15-min load at report time {', '.join(f'{x:.1f}' for x in m['load_1_5_15'])}"
              f" (shared with other jobs). Runs: `orbit train --scene {cfg.scene} --episodes N "
              "--seed S --out DIR` with: `" + " ".join(cfg.args(cfg.inputs)) + "`.", ""]
    return "\n".join(lines)


def run(cfg: GeneralConfig, train: bool = True) -> dict[str, Any]:
    """The experiment: the MPC's suite episodes (once), then every run still to train,
    ``cfg.jobs`` at a time (unless ``train`` is False), then the report."""
    walls = {}
    if train:
        mpc_reference(cfg.curve(), Path(cfg.curve().cache))  # before the runs read it
        walls = run_trainings(cfg, pending(cfg))
    return report(cfg, walls)

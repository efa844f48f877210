"""``orbit experiment shots``: shot policies over seeds, judged on every shot suite, resumable.

Each seed is an ``orbit train --shot mix`` run directory under ``--runs`` (``mix/seed<S>``):
one policy, its episodes drawing the shot type (:class:`orbit_sim.shots.base.ShotMix`), with
the shot and the shot type (``shot_type``: which shot, with its parameters) among its
inputs. With ``per_shot`` there is one run per shot and seed instead (``<shot>/seed<S>``,
``orbit train --shot <shot>`` in that shot suite's training scene), the fallback issue 15
allows when the shared policy fails. With ``scenes = "random"`` every run trains on the
generated distribution instead (``orbit train --scenes random``: a generated scene per episode,
still or moving subject, the shot drawn for it; ``train_config`` may shape it, e.g.
``train: {generator: {moving_share: 0.7}}``), and the report says per run what it trained on
(from its config.json). Runs start as their own processes
(:func:`orbit_trainer.experiment.run_trainings`): a complete run is reused, a partial one
resumed. The MPC's side of each suite is flown once and cached in the runs directory
(:func:`orbit_trainer.general.mpc_reference`). The report (``experiment.md``,
``experiment.json`` and each run's ``orbit eval --suite`` tables) is rebuilt from the run
directories every time.
"""

from __future__ import annotations

import json
import platform
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from orbit_cli.suite import run_suite, write_suite
from orbit_policy.controller import PolicyController
from orbit_sim.shot_suite import SHOT_SUITES
from orbit_trainer.config import SCENE_MODES, RunSpec, integer
from orbit_trainer.experiment import checkpointed, generator_changes, run_trainings
from orbit_trainer.general import (
    GeneralConfig,
    SuiteCurveConfig,
    mpc_reference,
    pending,
)

MIX = "mix"
"""The variant of one policy for every shot."""
TARGETS = {"ratio_to_mpc": 0.9, "collisions": 0, "orbit_walking_radius_rmse_m": 0.7}
"""Issue 15's policy targets: per suite mean reward >= 0.9x the MPC's, 0 collisions, and the
radius RMSE of the Orbit around the walking subject."""


@dataclass(frozen=True)
class ShotsConfig:
    """What ``orbit experiment shots`` runs (the DDPG settings of ``orbit experiment
    general``'s runs by default: a starting point, not tuned on the shots)."""

    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds."""
    episodes: int = 400
    """Episode budget per run."""
    per_shot: bool = False
    """One run per shot and seed instead of one shared policy per seed."""
    shots: tuple[str, ...] = ()
    """With ``per_shot``: the shots to train (empty: every shot suite's)."""
    scene: str = "orbit_sim/scenes/shots/orbit/walking.toml"
    """Training scene of the shared policy (its shot drawn from the mix each episode); a
    per-shot run trains in the scene of the same name in its shot's suite. With ``scenes =
    "random"`` the runs evaluate there (``orbit train --scene``) and train on generated
    scenes."""
    scenes: str = "fixed"
    """``fixed``: the runs train in their ``scene``; ``random``: on the generated distribution
    (``orbit train --scenes random``, each episode's shot drawn for its scene). Give it its own
    ``runs`` and ``out`` (a fixed-scene run directory refuses to resume as another run)."""
    train_config: str | None = None
    """An ``orbit train --config`` file every run also takes, under the experiment's own
    settings (which win): e.g. the generator's fields (``train: {generator: {moving_share:
    0.7}}``). None: the defaults."""
    settings: GeneralConfig = field(default_factory=GeneralConfig)
    """The runs' inputs, DDPG settings and evaluation and checkpoint periods: those of
    ``orbit experiment general`` unless given (its other fields are not used)."""
    suites: str = "orbit_sim/scenes/shots"
    """The folder of the shot suites, one folder per shot."""
    suite_seed: int = 0
    """Reset seed of each suite scene's first episode."""
    suite_max_steps: int | None = None
    """Override of the suite scenes' episode length (tests); None keeps the files'."""
    runs: str = "runs/shots"
    """Where the run directories and the MPC's suite caches go."""
    out: str = "results/shots"
    """Where the report goes (committed)."""
    jobs: int = 2
    """Training processes at a time (one torch thread each)."""

    def __post_init__(self) -> None:
        integer("episodes", self.episodes, 1)
        integer("jobs", self.jobs, 1)
        if self.scenes not in SCENE_MODES:
            raise ValueError(f"scenes must be one of {SCENE_MODES}, got {self.scenes!r}")
        object.__setattr__(self, "shots", tuple(self.shots))  # a list from JSON
        unknown = set(self.shots) - set(SHOT_SUITES)
        if unknown or (self.shots and not self.per_shot):
            raise ValueError(f"shots: a subset of {SHOT_SUITES} with per_shot, got "
                             f"{self.shots!r} (per_shot {self.per_shot})")

    def curve(self, shot: str) -> SuiteCurveConfig:
        """How a shot's suite is flown, against the experiment's cached MPC episodes."""
        return SuiteCurveConfig(suite=str(Path(self.suites) / shot),
                                cache=str(Path(self.runs) / f"suite_mpc_{shot}.json"),
                                seed=self.suite_seed, max_steps=self.suite_max_steps)

    def variants(self) -> dict[str, tuple[str, ...]]:
        """Variant -> the shot suites its runs are judged on."""
        if self.per_shot:
            return {s: (s,) for s in SHOT_SUITES if not self.shots or s in self.shots}
        return {MIX: SHOT_SUITES}

    def args(self, variant: str) -> tuple[str, ...]:
        """The ``orbit train`` arguments of a variant's runs (beyond scene, episodes, seed
        and out, which :func:`run_trainings` adds)."""
        return ("--shot", variant, *self.settings.train_args(self.inputs(variant)),
                *(("--scenes", "random") if self.scenes == "random" else ()),
                *(("--config", self.train_config) if self.train_config else ()))

    def inputs(self, variant: str) -> tuple[str, ...]:
        """The policy inputs of a variant's runs: the settings', and for the shared policy the
        shot type too (without it an Orbit, a Chase and a Fly-by look alike)."""
        extra = ("shot_type",) if variant == MIX and "shot_type" not in self.settings.inputs else ()
        return (*self.settings.inputs, *extra)

    def specs(self) -> list[RunSpec]:
        """Every run, seed by seed; a per-shot run's ``--scene`` (its suite's scene of the
        same name) comes after :func:`run_trainings`'s and wins."""
        def scene(v: str) -> tuple[str, ...]:
            return () if v == MIX else ("--scene", str(Path(self.suites) / v
                                                       / Path(self.scene).name))

        return [RunSpec(v, s, self.episodes, (*scene(v), *self.args(v)))
                for s in self.seeds for v in self.variants()]


def evaluate(cfg: ShotsConfig, spec: RunSpec, out: Path) -> dict[str, Any]:
    """A run's last checkpoint on each of its variant's suites; its row of the report."""
    d = spec.directory(Path(cfg.runs))
    ctrl = PolicyController.from_checkpoint(d / "last.safetensors")
    done = checkpointed(d)[0]
    name = spec.directory(Path(".")).as_posix()
    suites = {}
    for shot in cfg.variants()[spec.name]:
        curve = cfg.curve(shot)
        reference = mpc_reference(curve, Path(curve.cache))
        r = run_suite(Path(curve.suite), lambda scene: ctrl, curve.suite_config(),
                      label=f"{name} on {shot}", reference=reference)
        write_suite(r, out / "experiment" / name / shot)
        suites[shot] = {k: r.get(k) for k in ("ratio_to_mpc", "min_scene_ratio", "collisions",
                                              "mean_reward", "tracking_rmse_m",
                                              "visible_share")}
        if shot == "orbit" and "walking" in r["scenes"]:
            suites[shot]["walking_radius_rmse_m"] = r["scenes"]["walking"]["radius_rmse_m"]
    return {"run": name, "variant": spec.name, "seed": spec.seed,
            "trained_on": trained_on(d), "episodes": done, "budget": spec.episodes,
            "complete": done >= spec.episodes, "suites": suites}


def trained_on(run: Path) -> str:
    """What a run trained on, from its config.json: its fixed scene (with the look fields it
    changed), or the generated distribution with the generator fields it changed."""
    train = json.loads((run / "config.json").read_text())["train"]
    changed = generator_changes(train)
    if train["scenes"] != "random":
        return f"scene {train['scene']}" + (f" ({'; '.join(changed)})" if changed else "")
    return "generated scenes (" + ("; ".join(changed) or "default generator") + ")"


def met(row: dict[str, Any]) -> dict[str, bool]:
    """The targets of one run (a missing figure does not meet its target)."""
    out = {}
    for shot, s in row["suites"].items():
        ratio = s["ratio_to_mpc"]
        out[f"{shot}: ratio to MPC"] = ratio is not None and ratio >= TARGETS["ratio_to_mpc"]
        out[f"{shot}: collisions"] = s["collisions"] <= TARGETS["collisions"]
        if "walking_radius_rmse_m" in s:
            v = s["walking_radius_rmse_m"]
            out["orbit walking: radius RMSE"] = (
                v is not None and v <= TARGETS["orbit_walking_radius_rmse_m"])
    return out


def _f(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def render(cfg: ShotsConfig, rows: list[dict[str, Any]]) -> str:
    """The report's Markdown."""
    lines = ["# Shot policies on the shot suites (issue 15)", "",
             "Generated by `orbit experiment shots` (orbit_trainer/shots.py); rerun it (with "
             "`--report-only` to train nothing) to regenerate this page from the run "
             "directories. Policies fly deterministically from their last checkpoint, without "
             f"a safety filter, on every episode of `{cfg.suites}/<shot>` against the MPC's "
             "episodes (flown once, cached).", "",
             "## Trained on", "", "| run | training distribution |", "|---|---|",
             *[f"| {r['run']} | {r['trained_on']} |" for r in rows], "",
             "## On the suites", "",
             "| run | episodes | suite | ratio to MPC | min scene ratio | collisions | "
             "tracking RMSE (m) | visible |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for shot, s in r["suites"].items():
            done = "" if r["complete"] else " (partial)"
            lines.append(f"| {r['run']} | {r['episodes']} / {r['budget']}{done} | {shot} | "
                         f"{_f(s['ratio_to_mpc'])} | {_f(s['min_scene_ratio'])} | "
                         f"{s['collisions']} | {_f(s['tracking_rmse_m'])} | "
                         f"{_f(s['visible_share'])} |")
    lines += ["", "## Targets", "", "| run | target | met |", "|---|---|---|"]
    for r in rows:
        lines += [f"| {r['run']} | {k} | {'met' if v else '**not met**'} |"
                  for k, v in r["targets"].items()]
    if not rows:
        lines.append("No run has a checkpoint yet.")
    return "\n".join(lines) + "\n"


def report(cfg: ShotsConfig) -> dict[str, Any]:
    """Evaluate every run that has a checkpoint and write experiment.json and
    experiment.md."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for spec in cfg.specs():
        if (spec.directory(Path(cfg.runs)) / "last.safetensors").exists():
            row = evaluate(cfg, spec, out)
            row["targets"] = met(row)
            rows.append(row)
    result = {"config": asdict(cfg), "targets": TARGETS, "runs": rows,
              "machine": platform.platform()}
    (out / "experiment.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "experiment.md").write_text(render(cfg, rows))
    return result


def run(cfg: ShotsConfig, train: bool = True) -> dict[str, Any]:
    """The experiment: every run still to train, ``cfg.jobs`` at a time (unless ``train``
    is False), then the report."""
    if train:
        run_trainings(cfg, pending(cfg))
    return report(cfg)

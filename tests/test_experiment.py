"""``orbit experiment paper``: the runs it starts, and its report from real (tiny) runs."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

from orbit_policy.controller import DEFAULT_CHECKPOINT
from orbit_trainer import experiment
from orbit_trainer.config import ExperimentConfig
from orbit_trainer.experiment import report, run_trainings


def test_every_run_gets_the_shared_options_and_the_longest_starts_first():
    specs = ExperimentConfig(seeds=(3, 4), learning_starts=123).specs()
    assert [(s.name, s.seed) for s in specs] == [
        ("smooth", 3), ("lag", 3), ("distilled", 3), ("baseline", 3),
        ("smooth", 4), ("lag", 4), ("distilled", 4), ("baseline", 4)]
    for s in specs:
        assert s.args[s.args.index("--learning-starts") + 1] == "123"
        assert ("--baseline" in s.args) == (s.name == "baseline")
        assert ("--normalise-q" in s.args) == (s.name != "baseline")
        assert ("--recurrent" in s.args) == (s.name == "smooth")
        sigma = s.args[s.args.index("--ou-sigma") + 1] if "--ou-sigma" in s.args else None
        expected = {"baseline": None, "lag": "0.05"}.get(s.name, "0.1")  # baseline keeps 0.2
        assert sigma == expected
    assert "--normalise-q" not in " ".join(
        a for s in ExperimentConfig(normalise_q=False).specs() for a in s.args)
    assert [s.name for s in ExperimentConfig(smooth_episodes=0, lag_episodes=0,
                                             seeds=(0,)).specs()] == ["distilled", "baseline"]
    lag = [s for s in ExperimentConfig(seeds=(0,)).specs() if s.name == "lag"]
    distilled = [s for s in ExperimentConfig(seeds=(0,)).specs() if s.name == "distilled"]
    args = list(distilled[0].args)  # the distilled settings with the shot-lag runs' λ, σ
    args[args.index("--distill-lambda") + 1] = "5"
    args[args.index("--ou-sigma") + 1] = "0.05"
    assert lag[0].args == (*args, "--shot-lag", "--updates-per-step", "4")


def test_a_tiny_experiment_writes_its_report_and_resumes_as_a_no_op(short_scene, tmp_path,
                                                                    monkeypatch):
    cfg = ExperimentConfig(scene=str(short_scene), seeds=(0,), distilled_episodes=2,
                           baseline_episodes=2, smooth_episodes=1, lag_episodes=1,
                           runs=str(tmp_path / "runs"),
                           out=str(tmp_path / "out"), eval_every=1, learning_starts=8,
                           install_default=False)
    default_before = DEFAULT_CHECKPOINT.read_bytes()
    walls = run_trainings(cfg)
    assert sorted(walls) == ["baseline/seed0", "distilled/seed0", "lag/seed0", "smooth/seed0"]
    result = report(cfg, walls)
    out = tmp_path / "out"
    for name in ("README.md", "results.json", "eval.csv", "learning_curves.png",
                 "trajectory_distilled_0_0.png", "trajectory_smooth_0_20.png",
                 "trajectory_lag_0_20.png"):
        assert (out / name).stat().st_size > 0, name
    assert DEFAULT_CHECKPOINT.read_bytes() == default_before
    assert json.loads((out / "results.json").read_text())["runs"] == result["runs"]
    assert all(r["complete"] for r in result["runs"].values())
    for run in ("distilled/seed0", "baseline/seed0", "smooth/seed0", "lag/seed0"):
        for name in ("config.json", "episodes.csv", "eval.csv"):
            assert (out / "logs" / run / name).read_bytes() == (
                tmp_path / "runs" / run / name).read_bytes()
    with (out / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sorted({(r["controller"], r["start"]) for r in rows}) == [
        (c, st) for c in ("baseline", "distilled", "lag", "mpc", "smooth")
        for st in ("0,0", "0,20")]
    text = (out / "README.md").read_text()
    assert "| MPC-distilled DDPG |" in text and "--learning-starts 8" in text
    assert "λ 1, starts 8, normalise_q True" in text  # as the run's config.json has it
    assert "| distilled + shot lag input |" in text and "shot lag input |" in text
    target = result["target"]
    assert sorted(target) == ["baseline", "distilled", "lag", "smooth"]
    assert target["lag"]["seeds"] == 1 and set(target["lag"]["starts"]) == {"0,0", "0,20"}
    assert "## Our target: at or above the MPC from every start within 100 episodes" in text
    # A variant's best seed is installed only once all its runs are complete.
    installed = tmp_path / "default.safetensors"
    monkeypatch.setattr(experiment, "DEFAULT_CHECKPOINT", installed)
    assert list(report(replace(cfg, distilled_episodes=3, install_default=True))[
        "installed_policies"]) == ["lag"] and not installed.exists()
    assert report(replace(cfg, install_default=True))["installed_policies"]["distilled"][
        "seed"] == 0
    for name, run in (("default", "distilled"), ("shot_lag", "lag")):
        assert (tmp_path / f"{name}.safetensors").read_bytes() == (
            tmp_path / f"runs/{run}/seed0/last.safetensors").read_bytes()
    # Run again: every run is complete, so nothing trains and the logs keep their rows.
    episodes = (tmp_path / "runs/distilled/seed0/episodes.csv").read_text()
    run_trainings(cfg)
    assert (tmp_path / "runs/distilled/seed0/episodes.csv").read_text() == episodes

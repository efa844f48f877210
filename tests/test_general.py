"""``orbit experiment general``: the runs' settings, the dev-suite curve, the MPC cache, the
report and resuming, on a tiny budget (real runs, a 2-scene suite of 5-step episodes)."""

from __future__ import annotations

import csv
import json
from collections import Counter
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from orbit_cli.main import build_parser, train_flags
from orbit_cli.suite import SuiteConfig, reference_episodes, run_suite
from orbit_mpc.teacher import MPCTeacher
from orbit_policy.config import PolicyConfig
from orbit_sim.scene import SceneError
from orbit_trainer import general
from orbit_trainer.config import DDPGConfig, TrainConfig, build_configs, load_config_file
from orbit_trainer.general import GeneralConfig, SuiteCurve, SuiteCurveConfig, pending, run
from orbit_trainer.loop import Trainer, config_changes, run_config

DATA = Path(__file__).resolve().parent / "data"


def run_configs(cfg: GeneralConfig, index: int) -> dict:
    """config.json of run ``index`` of the experiment, as ``orbit train`` would write it."""
    spec = cfg.specs()[index]
    args = build_parser().parse_args(["train", "--scene", cfg.scene, "--episodes",
                                      str(spec.episodes), "--seed", str(spec.seed), "--out",
                                      "x", *spec.args])
    c = build_configs(load_config_file(args.config) if args.config else {}, train_flags(args))
    return run_config(c["train"], c["ddpg"], c["policy"])


def test_seed0_has_the_settings_of_the_leads_run_and_the_image_only_variant_differs_in_inputs():
    lead = json.loads((DATA / "general_seed0_config.json").read_text())  # runs/general/seed0
    lead = run_config(TrainConfig.from_dict(lead["train"]), DDPGConfig.from_dict(lead["ddpg"]),
                      PolicyConfig.from_dict(lead["policy"]))
    cfg = GeneralConfig(seeds=(0,), image_only_episodes=400)
    assert [(s.name, s.directory(Path("r")).as_posix()) for s in cfg.specs()] == [
        ("general", "r/seed0"), ("image_only", "r/image_only/seed0")]
    assert config_changes(lead, run_configs(cfg, 0)) == []
    assert config_changes(lead, run_configs(cfg, 1)) == [
        'policy.inputs ["image", "shot", "shot_lag", "altitude"] -> ["image"]']
    blocking = GeneralConfig(seeds=(0,), train_config="results/general/blocking.yaml")
    assert config_changes(lead, run_configs(blocking, 0)) == [
        "train.generator.near_orbit_share 0.35 -> 0.2",
        "train.generator.orbit_block_share 0.0 -> 0.25"]


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_run_suite_against_a_cached_reference_flies_only_the_controller(tiny_suite):
    cfg = SuiteConfig(max_steps=3, progress=False)
    mpc = run_suite(tiny_suite, MPCTeacher.for_scene, cfg, label="mpc")
    flown = run_suite(tiny_suite, MPCTeacher.for_scene, cfg, label="copy")

    def no_mpc(scene):
        raise AssertionError("the reference was flown again")

    cached = run_suite(tiny_suite, MPCTeacher.for_scene, cfg, label="copy",
                       make_teacher=no_mpc, reference=reference_episodes(mpc))
    for key in ("ratio_to_mpc", "min_scene_ratio", "mpc", "mean_reward"):
        assert cached[key] == flown[key], key
    assert cached["scenes"]["open14"]["episode_detail"] == flown["scenes"]["open14"][
        "episode_detail"]
    with pytest.raises(SceneError, match="cached reference"):  # a scene it does not hold
        run_suite(tiny_suite, MPCTeacher.for_scene, cfg, reference={
            "open14": reference_episodes(mpc)["open14"]})
    with pytest.raises(SceneError, match="the seed changed"):  # other episodes' seeds
        run_suite(tiny_suite, MPCTeacher.for_scene, replace(cfg, seed=1),
                  reference=reference_episodes(mpc))


def test_the_suite_curve_leaves_the_training_as_it_was_and_resumes_its_csv(short_scene,
                                                                            tiny_suite,
                                                                            tmp_path):
    curve = SuiteCurve(SuiteCurveConfig(suite=str(tiny_suite), every=2, max_steps=3))

    def train(out: Path, episodes: int, hook: SuiteCurve | None) -> Trainer:
        torch.set_num_threads(1)
        t = Trainer(TrainConfig(scene=str(short_scene), episodes=episodes, out=str(out),
                                eval_every=2, checkpoint_every=1),
                    DDPGConfig(learning_starts=16, batch_size=8, buffer_size=500),
                    PolicyConfig(inputs=GeneralConfig.inputs))
        t.train(progress=False, on_episode=hook)
        return t

    plain = train(tmp_path / "plain", 3, None)
    with_curve = train(tmp_path / "curve", 3, curve)
    assert not (tmp_path / "plain" / "suite_eval.csv").exists()
    assert plain.agent.num_updates == with_curve.agent.num_updates > 0
    for a, b in zip(plain.agent.nets.state_dict().values(),
                    with_curve.agent.nets.state_dict().values(), strict=True):
        assert torch.equal(a, b)

    def logged(run: str) -> list[dict[str, str]]:
        timing = {"wall_s", "steps_per_s", "updates_per_s"}
        return [{k: v for k, v in r.items() if k not in timing}
                for r in rows(tmp_path / run / "episodes.csv")]

    assert logged("plain") == logged("curve")
    log = tmp_path / "curve" / "suite_eval.csv"
    assert [r["episode"] for r in rows(log)] == ["2", "3"]  # every 2, and the last
    assert (tmp_path / "curve" / "suite_mpc.json").exists()  # cache "" = in the run dir
    # A kill after episode 4's row but before its checkpoint: the resumed run writes it again.
    with log.open("a") as f:
        f.write("4,999" + "," * (len(general.SUITE_FIELDS) - 2) + "\n")
    train(tmp_path / "curve", 4, curve)
    assert [(r["episode"], r["env_step"] != "999") for r in rows(log)] == [
        ("2", True), ("3", True), ("4", True)]


def test_a_tiny_experiment_writes_its_report_reuses_the_mpc_cache_and_resumes_as_a_no_op(
        short_scene, tiny_suite, tmp_path, monkeypatch):
    suite = tiny_suite
    calls: Counter[str] = Counter()
    factory = MPCTeacher.for_scene

    def counting(scene, **kw):
        calls[scene.name] += 1
        return factory(scene, **kw)

    monkeypatch.setattr(MPCTeacher, "for_scene", counting)
    monkeypatch.setattr(general, "GENERAL_CHECKPOINT", tmp_path / "general.safetensors")
    runs, out = tmp_path / "runs", tmp_path / "out"
    cfg = GeneralConfig(seeds=(0, 1), episodes=2, scene=str(short_scene), suite=str(suite),
                        suite_every=1, suite_max_steps=5, runs=str(runs), out=str(out),
                        install=True)
    result = run(cfg)
    assert calls["open14"] == 1 and calls["radius4"] == 1  # the report flew only the policies
    for name in ("README.md", "results.json", "runs.csv", "suite_curve.png",
                 "trajectory_open14.png", "suite/seed0/suite.json", "logs/seed1/suite_eval.csv"):
        assert (out / name).stat().st_size > 0, name
    for seed in (0, 1):
        curve = rows(runs / f"seed{seed}" / "suite_eval.csv")
        assert [r["episode"] for r in curve] == ["1", "2"]
        assert list(curve[0]) == general.SUITE_FIELDS
        assert int(curve[1]["env_step"]) > int(curve[0]["env_step"]) > 0
    r0 = result["runs"][0]
    assert [r["run"] for r in result["runs"]] == ["seed0", "seed1"] and r0["complete"]
    assert [c["episode"] for c in r0["curve"]] == [1.0, 2.0] and r0["episodes"] == 2
    assert set(r0["per_scene"]) == {"open14", "radius4"}
    text = (out / "README.md").read_text()
    assert "## Targets of issue 12" in text and "| dev suite ratio to MPC ≥ 0.9 |" in text
    assert "mean ± std of 2 complete" in text
    assert result["installed"] is None and not (tmp_path / "general.safetensors").exists()
    # Again: the cache holds the MPC's episodes, every run is complete, nothing retrains.
    cache = (runs / "suite_mpc.json").read_bytes()
    episodes = (runs / "seed0" / "episodes.csv").read_text()
    curve = (runs / "seed0" / "suite_eval.csv").read_text()
    assert pending(cfg) == []
    monkeypatch.setattr(general, "target_met", lambda key, row, mpc: True)
    again = run(cfg)
    assert calls["open14"] == 1 and calls["radius4"] == 1
    assert (runs / "suite_mpc.json").read_bytes() == cache
    assert (runs / "seed0" / "episodes.csv").read_text() == episodes
    assert (runs / "seed0" / "suite_eval.csv").read_text() == curve
    assert again["runs"][0]["ratio_to_mpc"] == r0["ratio_to_mpc"]  # deterministic
    # Every target "met": the best seed is installed; a larger budget makes the runs
    # partial, and a partial run is never installed.
    assert (tmp_path / "general.safetensors").read_bytes() == (
        runs / again["installed"]["run"] / "last.safetensors").read_bytes()
    (tmp_path / "general.safetensors").unlink()
    longer = replace(cfg, episodes=3)
    assert [s.seed for s in pending(longer)] == [0, 1]
    partial = general.report(longer)
    assert partial["installed"] is None and not partial["runs"][0]["complete"]
    assert "**Incomplete runs** (seed0, seed1;" in (out / "README.md").read_text()
    # A kill after an episode's log row but before its checkpoint: the run is judged by the
    # checkpoint (2 episodes), so it is resumed, not counted complete.
    log = runs / "seed0" / "episodes.csv"
    last = log.read_text().splitlines()[-1].split(",")
    log.write_text(log.read_text() + ",".join(["3", *last[1:]]) + "\n")
    assert [s.seed for s in pending(longer)] == [0, 1]
    assert general.report(longer)["runs"][0]["episodes"] == 2

"""``orbit experiment shots`` end to end on a tiny budget: one shared policy trained with the
shot drawn from the mix, judged on every shot suite against the cached MPC."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from orbit_sim.scene import load_scene, scene_to_toml
from orbit_sim.shot_suite import SHOT_SUITES
from orbit_trainer.general import GeneralConfig
from orbit_trainer.shots import MIX, ShotsConfig, run

SUITES = Path(__file__).resolve().parents[1] / "orbit_sim" / "scenes" / "shots"


def _tiny(src: Path, dest: Path, steps: int) -> Path:
    dest.parent.mkdir(parents=True, exist_ok=True)
    scene = dataclasses.replace(load_scene(src), max_steps=steps, calibration=None)
    dest.write_text(scene_to_toml(scene))
    return dest


def test_a_tiny_shots_experiment_trains_the_mix_and_judges_it_on_every_suite(tmp_path):
    suites = tmp_path / "suites"
    for shot in SHOT_SUITES:
        _tiny(SUITES / shot / "walking.toml", suites / shot / "walking.toml", 3)
    train = _tiny(SUITES / "orbit" / "walking.toml", tmp_path / "train.toml", 4)
    settings = GeneralConfig(learning_starts=2, eval_every=1, checkpoint_every=1)
    cfg = ShotsConfig(seeds=(0,), episodes=2, scene=str(train), settings=settings,
                      suites=str(suites),
                      runs=str(tmp_path / "runs"), out=str(tmp_path / "out"), jobs=1)
    result = run(cfg)
    (row,) = result["runs"]
    assert row["run"] == f"{MIX}/seed0" and row["complete"]
    assert set(row["suites"]) == set(SHOT_SUITES)
    assert "orbit walking: radius RMSE" in row["targets"]
    config = json.loads((tmp_path / "runs" / MIX / "seed0" / "config.json").read_text())
    assert config["train"]["shot"] == MIX and "shot" in config["policy"]["inputs"]
    assert "shot_type" in config["policy"]["inputs"]
    assert list(config["policy"]["shots"]) == sorted(SHOT_SUITES)
    for shot in SHOT_SUITES:
        assert (tmp_path / "runs" / f"suite_mpc_{shot}.json").exists()
        assert (tmp_path / "out" / "experiment" / MIX / "seed0" / shot / "suite.md").exists()
    text = (tmp_path / "out" / "experiment.md").read_text()
    assert "| mix/seed0 | 2 / 2 | chase |" in text
    assert f"| mix/seed0 | scene {train} |" in text  # what it trained on
    assert run(cfg, train=False)["runs"] == result["runs"]  # rebuilt from the runs, same

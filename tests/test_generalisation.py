"""The shot as a command, the calibration key and cache, the scene generator, the dev suite and
``orbit eval --suite`` (docs/generalisation.md)."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib

import numpy as np
import pytest

from orbit_cli.main import build_parser, main, shot_overrides
from orbit_cli.suite import SuiteConfig, run_suite, suite_scenes
from orbit_sim.calibrate import calibrated
from orbit_sim.dev_suite import dev_suite, write_dev_suite
from orbit_sim.env import OrbitEnv
from orbit_sim.generator import GeneratorConfig, SceneSampler, _gap_to_circle, generate_scene
from orbit_sim.scene import (
    SCENES_DIR,
    SHIPPED_CALIBRATIONS,
    Box,
    SceneError,
    calibration_path,
    find_calibration,
    load_calibration,
    load_scene,
    scene_from_dict,
    scene_to_toml,
)
from orbit_trainer.config import TrainConfig
from orbit_trainer.loop import run_scene

SUITE = SCENES_DIR / "suite"


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty user calibration cache."""
    monkeypatch.setenv("ORBIT_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache" / "calibrations"


@pytest.fixture(scope="module")
def paper():
    return load_scene("paper")


# --- the shot as a command ----------------------------------------------------------------

def test_with_shot_overrides_only_the_given_fields(paper):
    s = paper.with_shot(radius=5.0, altitude=3.0)
    assert (s.orbit.radius, s.orbit.altitude, s.orbit.speed) == (5.0, 3.0, paper.orbit.speed)
    assert paper.orbit.radius == -6.0  # frozen: the scene itself is unchanged
    assert paper.with_shot() == paper
    assert paper.with_shot(direction="cw").orbit.radius == 6.0
    assert paper.with_shot(radius=8.0, direction="ccw").orbit.radius == -8.0
    assert paper.with_shot(radius=-8.0, direction="cw").orbit.radius == 8.0


@pytest.mark.parametrize(("shot", "field"), [
    ({"radius": 4.0, "speed": 3.0}, "orbit.speed"),  # 9 / 4 > accel_max = 2
    ({"altitude": 4.5}, "orbit.altitude"),
    ({"radius": 0.0}, "orbit.radius"),
    ({"speed": -1.0}, "orbit.speed"),
    ({"direction": "up"}, "orbit.direction"),
])
def test_with_shot_rejects_an_impossible_shot(paper, shot, field):
    with pytest.raises(SceneError, match=field):
        paper.with_shot(**shot)


def test_shot_arguments_of_eval_and_train():
    args = build_parser().parse_args(["eval", "--radius", "5", "--direction", "cw",
                                      "--altitude", "3"])
    assert shot_overrides(args) == {"radius": 5.0, "altitude": 3.0, "speed": None,
                                    "direction": "cw"}
    args = build_parser().parse_args(["train", "--scenes", "random", "--speed", "1.5"])
    assert (args.scenes, args.speed) == ("random", 1.5)
    scene = run_scene(TrainConfig(radius=4.0, speed=1.5, direction="cw"))
    assert (scene.orbit.radius, scene.orbit.speed) == (4.0, 1.5)
    with pytest.raises(ValueError, match="scenes"):
        TrainConfig(scenes="everywhere")
    with pytest.raises(ValueError, match="draws each episode's shot"):
        TrainConfig(scenes="random", radius=5.0)
    with pytest.raises(ValueError, match="need scenes='random'"):
        TrainConfig(generator=GeneratorConfig(max_boxes=3))
    looks = TrainConfig(generator=GeneratorConfig(appearance=True, appearance_share=0.5))
    assert looks.scenes == "fixed" and looks.generator.appearance_share == 0.5


def test_the_scene_distribution_is_part_of_the_run_config():
    """--config sets generator fields, --random-appearance merges into them, config.json
    round-trips them, and a resume with another distribution names the field."""
    from orbit_cli.main import train_flags
    from orbit_trainer.config import build_configs
    from orbit_trainer.loop import config_changes, run_config

    args = build_parser().parse_args(["train", "--scenes", "random", "--random-appearance"])
    file_values = {"train": {"generator": {"start_clearance": 0.5, "radius": [5.0, 8.0]}}}
    c = build_configs(file_values, train_flags(args))
    gen = c["train"].generator
    assert (gen.start_clearance, gen.radius, gen.appearance) == (0.5, (5.0, 8.0), True)
    saved = json.loads(json.dumps(run_config(c["train"], c["ddpg"], c["policy"])))
    assert TrainConfig.from_dict(saved["train"]) == c["train"]
    mine = run_config(c["train"], c["ddpg"], c["policy"])
    plain = run_config(TrainConfig(scenes="random"), c["ddpg"], c["policy"])
    assert config_changes(plain, mine) == [
        "train.generator.radius [4.0, 10.0] -> [5.0, 8.0]",
        "train.generator.start_clearance 1.5 -> 0.5", "train.generator.appearance false -> true"]
    with pytest.raises(ValueError, match="unknown GeneratorConfig fields"):
        build_configs({"train": {"scenes": "random", "generator": {"box_count": 3}}}, {})


def test_an_impossible_shot_on_the_command_line_is_a_clear_error(capsys):
    assert main(["eval", "--speed", "5"]) == 2
    assert "orbit: error: orbit.speed: v^2/r" in capsys.readouterr().err


def test_eval_suite_refuses_shot_overrides(capsys):
    assert main(["eval", "--suite", str(SUITE), "--radius", "5"]) == 2
    assert "--suite flies each scene file's own shot" in capsys.readouterr().err


# --- the calibration key and cache --------------------------------------------------------

def test_paper_key_finds_the_shipped_calibration(paper, cache):
    shipped = SHIPPED_CALIBRATIONS / f"{paper.calibration_key()}.json"
    assert shipped.exists()
    assert find_calibration(paper) == load_calibration(calibration_path(SCENES_DIR / "paper.toml"))


def test_the_key_depends_on_camera_subject_size_and_band_only(paper):
    key = paper.calibration_key()
    moved = dataclasses.replace(
        paper, target=dataclasses.replace(paper.target, position=(3.0, -2.0)),
        boxes=(Box((0.0, 5.0), (1.0, 1.0, 1.0)),), starts=((20.0, 20.0),))
    assert moved.calibration_key() == key
    assert paper.with_shot(radius=9.0, altitude=3.5, speed=1.0).calibration_key() == key
    assert dataclasses.replace(paper, camera=dataclasses.replace(
        paper.camera, fov_deg=90)).calibration_key() == key  # an int in the TOML file
    for changed in (dataclasses.replace(paper, camera=dataclasses.replace(paper.camera,
                                                                          fov_deg=80.0)),
                    dataclasses.replace(paper, camera=dataclasses.replace(paper.camera,
                                                                          pitch_deg=-20.0)),
                    dataclasses.replace(paper, target=dataclasses.replace(paper.target,
                                                                          height=1.2)),
                    dataclasses.replace(paper, reward=dataclasses.replace(paper.reward,
                                                                          z_max=5.0))):
        assert changed.calibration_key() != key


def test_a_new_key_is_measured_once_and_cached(paper, cache):
    fov80 = dataclasses.replace(paper, camera=dataclasses.replace(paper.camera, fov_deg=80.0),
                                calibration=None)
    assert find_calibration(fov80) is None
    cal = calibrated(fov80).calibration
    stored = json.loads((cache / f"{fov80.calibration_key()}.json").read_text())
    assert stored["key"] == fov80.calibration_key()
    assert find_calibration(fov80) == cal
    # a narrower field of view shows the subject larger
    assert cal.area(8.0) > paper.calibration.area(8.0)


def test_suite_files_need_no_calibration_run(cache, monkeypatch):
    def refuse(*_args, **_kwargs):
        raise AssertionError("measured a calibration that is shipped")

    monkeypatch.setattr("orbit_sim.calibrate.measure", refuse)
    for scene in suite_scenes(SUITE):
        assert scene.calibration == load_scene("paper").calibration


# --- the generator ------------------------------------------------------------------------

def test_generator_draws_valid_seeded_scenes_across_the_distribution():
    cfg = GeneratorConfig()
    scenes = [generate_scene(seed, cfg) for seed in range(200)]  # each validated inside
    band = scenes[0].reward
    for s in scenes:
        o = s.orbit
        assert cfg.radius[0] <= abs(o.radius) <= cfg.radius[1]
        assert band.z_min < o.altitude < band.z_max
        assert o.speed**2 / abs(o.radius) <= o.accel_max
        assert cfg.start_distance[0] - 1e-6 <= s.start_radius <= cfg.start_distance[1] + 1e-6
        assert len(s.boxes) <= cfg.max_boxes and s.calibration is not None
        x0, x1, y0, y1, _ = s.arena
        cx, cy = s.orbit_center
        assert x0 < cx - abs(o.radius) and cx + abs(o.radius) < x1
        assert y0 < cy - abs(o.radius) and cy + abs(o.radius) < y1
        for b in s.boxes:  # the UAV's path stays clear, even with the boxes jittered
            assert _gap_to_circle(b, s.orbit_center, abs(o.radius)) >= (
                s.uav_radius + cfg.orbit_clearance + s.jitter * math.sqrt(2) - 1e-9)
    assert any(not s.boxes for s in scenes)
    assert any(len(s.boxes) == cfg.max_boxes for s in scenes)
    assert any(s.start_radius - abs(s.orbit.radius) > 10.0 for s in scenes)  # long approaches
    assert {np.sign(s.orbit.radius) for s in scenes} == {-1.0, 1.0}
    assert any(s.jitter > 0 for s in scenes) and any(s.jitter == 0 for s in scenes)
    assert generate_scene(17, cfg) == generate_scene(17, cfg)
    assert generate_scene(17, cfg) != generate_scene(18, cfg)


@pytest.mark.parametrize("bad", [{"radius": (10.0, 4.0)}, {"radius": (0.0, 4.0)},
                                 {"near_orbit_share": 0.7, "approach_share": 0.7},
                                 {"starts": (0, 2)}, {"jitter_share": 1.5}])
def test_generator_config_rejects_impossible_ranges(bad):
    with pytest.raises(ValueError):
        GeneratorConfig(**bad)


def test_scene_file_round_trip():
    scene = generate_scene(5)
    back = scene_from_dict(tomllib.loads(scene_to_toml(scene, "a\nheader")))
    assert dataclasses.replace(back, calibration=scene.calibration) == scene


def test_env_draws_a_new_scene_per_reset():
    env = OrbitEnv(load_scene("paper"), scene_sampler=SceneSampler())
    try:
        seen = []
        for seed in (0, 1):
            _, info = env.reset(seed=seed)
            assert tuple(info["ground_truth"].q[:2]) in {tuple(s) for s in env.scene.starts}
            assert len(env.world.box_ids) == len(env.scene.boxes)
            assert info["ground_truth"].spheres.shape == (len(env.scene.boxes) + 1, 4)
            env.step(np.zeros(3))
            seen.append(env.scene)
        assert seen[0] != seen[1]
        env.reset(seed=0)
        assert env.scene == seen[0]  # seeded by the env
    finally:
        env.close()


def test_orbit_blocking_boxes_cross_the_circle_and_the_teacher_flies_round_them():
    from orbit_mpc.teacher import MPCTeacher

    blocking = GeneratorConfig(near_orbit_share=0.0, approach_share=0.0, orbit_block_share=1.0)
    scenes = [generate_scene(seed, blocking) for seed in range(40)]  # each validated inside
    crossing = [s for s in scenes for b in s.boxes
                if _gap_to_circle(b, s.orbit_center, abs(s.orbit.radius)) < s.uav_radius]
    assert len(crossing) >= 20
    assert [generate_scene(seed) for seed in range(20)] == [
        generate_scene(seed, GeneratorConfig(orbit_block_share=0.0)) for seed in range(20)]
    scene = crossing[0]
    env = OrbitEnv(scene)
    teacher = MPCTeacher.for_scene(scene)
    try:
        _, info = env.reset(seed=0)
        for _ in range(60):
            _, _, terminated, _, info = env.step(teacher.act(info["ground_truth"]))
            assert not terminated and not info["collision"]
    finally:
        env.close()


def test_random_appearance_flies_each_look_with_the_appearance_tracker():
    from orbit_policy.appearance_tracker import AppearanceTracker

    sampler = SceneSampler(GeneratorConfig(appearance=True))
    env = OrbitEnv(load_scene("paper"), scene_sampler=sampler)
    try:
        looks = set()
        for seed in (0, 1):
            env.reset(seed=seed)
            assert isinstance(env.tracker, AppearanceTracker)
            looks.add(env.scene.appearance)
        assert len(looks) == 2 and None not in looks
    finally:
        env.close()


def test_a_fixed_scene_in_random_looks_keeps_its_geometry():
    """``orbit train --scene paper --random-appearance`` (share 0.5): each reset flies the
    paper scene's boxes and subject from a start drawn on its start circle, as without looks,
    in a random look with the appearance tracker or in its own look with the colour tracker,
    the same for the same seed."""
    from orbit_policy.appearance_tracker import AppearanceTracker
    from orbit_trainer.loop import collection_env

    paper = load_scene("paper")
    cfg = TrainConfig(generator=GeneratorConfig(appearance=True, appearance_share=0.5))
    env, _ = collection_env(cfg, paper)
    try:
        looks, starts = [], set()
        for seed in range(6):
            env.reset(seed=seed)
            s = env.scene
            assert (s.boxes, s.target, s.orbit) == (paper.boxes, paper.target, paper.orbit)
            assert isinstance(env.tracker, AppearanceTracker) == (s.appearance is not None)
            distance = np.linalg.norm(env.q[:2] - np.array(paper.orbit_center))
            assert distance == pytest.approx(paper.start_radius)
            looks.append(s.appearance)
            starts.add(tuple(np.round(env.q[:2], 6)))
        assert None in looks and len(set(looks) - {None}) >= 2
        assert len(starts) == 6 and not starts & {tuple(x) for x in paper.starts}
        env.reset(seed=3)
        assert env.scene.appearance == looks[3]
    finally:
        env.close()


def test_the_shot_mix_in_random_looks_flies_the_example_commands():
    """``--shot mix --random-appearance`` in a fixed scene: each type with its example
    command, as without looks, from a start on the start circle."""
    from orbit_sim.shots.base import SHOTS
    from orbit_trainer.loop import collection_env

    paper = load_scene("paper")
    cfg = TrainConfig(shot="mix", generator=GeneratorConfig(appearance=True))
    env, _ = collection_env(cfg, paper)
    try:
        types = set()
        for seed in range(8):
            env.reset(seed=seed)
            shot = SHOTS[env.scene.orbit.shot]
            cmd = shot.example(paper)
            assert env.scene.orbit == paper.with_shot(cmd.radius, cmd.altitude, cmd.speed,
                                                      shot=cmd.shot, params=cmd.params).orbit
            assert env.scene.appearance is not None
            types.add(shot.name)
            assert tuple(env.q[:2]) not in {tuple(x) for x in paper.starts}
        assert len(types) >= 2
    finally:
        env.close()


def test_one_teacher_serves_every_generated_scene():
    """The random-scenes trainer's teacher: n_spheres = max_boxes + 1, fewer spheres padded."""
    from orbit_mpc.teacher import MPCTeacher

    env = OrbitEnv(load_scene("paper"), scene_sampler=SceneSampler())
    teacher = MPCTeacher.for_scene(env.scene, n_spheres=GeneratorConfig().max_boxes + 1)
    try:
        boxes = set()
        for seed in range(4):
            _, info = env.reset(seed=seed)
            teacher.reset()
            boxes.add(len(env.scene.boxes))
            for _ in range(3):
                a = teacher.act(info["ground_truth"])
                assert np.all(np.isfinite(a)) and teacher.last.success
                _, _, terminated, _, info = env.step(a)
                assert not terminated
        assert len(boxes) > 1
    finally:
        env.close()


# --- the dev suite and orbit eval --suite -------------------------------------------------

def test_dev_suite_files_are_what_the_command_writes(tmp_path):
    write_dev_suite(tmp_path)
    committed = sorted(p.name for p in SUITE.glob("*.toml"))
    assert committed == sorted(p.name for p in tmp_path.glob("*.toml"))
    for name in committed:
        assert (SUITE / name).read_text() == (tmp_path / name).read_text(), name
    scenes = dev_suite()
    assert len(scenes) >= 8 and sum(len(s.starts) for s, _ in scenes.values()) >= 30
    assert any(s.orbit.radius > 0 for s, _ in scenes.values())
    assert {4.0, 10.0} <= {abs(s.orbit.radius) for s, _ in scenes.values()}
    assert any(not s.boxes and s.start_radius == pytest.approx(14.0)
               for s, _ in scenes.values())


class Hover:
    """A controller that stays put (and looks at nothing but the image)."""

    inputs = ("image",)

    def reset(self) -> None:
        pass

    def act(self, obs):
        return np.zeros(3)


def test_suite_pairs_each_episode_with_the_mpc(tiny_suite):
    report = run_suite(tiny_suite, lambda scene: Hover(), SuiteConfig(max_steps=12,
                                                                      progress=False),
                       label="hover")
    assert report["episodes"] == report["mpc"]["episodes"] == 4 + 3
    assert set(report["scenes"]) == {"open14", "radius4"}
    for row in report["scenes"].values():
        assert row["ratio_to_mpc"] == pytest.approx(row["mean_reward"]
                                                    / row["mpc"]["mean_reward"])
        assert [e["seed"] for e in row["episode_detail"]] == list(range(row["episodes"]))
        assert all(e["steps"] == 12 for e in row["episode_detail"])
    assert report["min_scene_ratio"] == min(r["ratio_to_mpc"] for r in report["scenes"].values())
    assert report["ratio_to_mpc"] < 1.0  # hovering is worse than flying the shot
    assert report["collisions"] == report["early_ends"] == 0


def test_eval_suite_cli_last_line_is_json(tiny_suite, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["eval", "--suite", str(tiny_suite), "--controller", "mpc", "--max-steps", "2",
                 "--out", str(out)]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("episodes", "ratio_to_mpc", "min_scene_ratio", "collisions", "early_ends",
                "scenes"):
        assert key in last
    assert last["episodes"] == 7 and last["ratio_to_mpc"] == pytest.approx(1.0)
    assert json.loads((out / "suite.json").read_text())["episodes"] == 7
    assert "| **all** | 7 |" in (out / "suite.md").read_text()


def test_eval_suite_with_the_shield_reports_what_it_removed(tiny_suite, tmp_path, capsys):
    assert main(["eval", "--suite", str(tiny_suite), "--checkpoint",
                 "orbit_policy/checkpoints/default.safetensors", "--shield", "--max-steps", "3",
                 "--out", str(tmp_path / "out")]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert 0.0 <= last["shield_active_share"] <= 1.0 and last["shield_speed_removed"] >= 0.0
    assert "shield_active_share" not in last["mpc"]  # the reference flies unshielded
    for row in last["scenes"].values():
        assert all("shield_active_share" in e for e in row["episode_detail"])

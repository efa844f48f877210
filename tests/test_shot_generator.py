"""The generated distribution of moving subjects and shots: seeded moving-subject draws that
stay valid, inside the arena and clear of the boxes; today's still draws unchanged; the shot
drawn per episode with parameters each scene can fly; and the shots experiment's option."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from orbit_mpc.teacher import MPCTeacher
from orbit_sim.env import OrbitEnv, shot_of
from orbit_sim.generator import (
    GeneratorConfig,
    SceneSampler,
    corner_turns,
    footprint_gap,
    generate_scene,
    subject_line,
)
from orbit_sim.scene import load_scene, scene_from_dict, scene_to_toml, with_box_offsets
from orbit_sim.shots import SHOTS, get_shot
from orbit_sim.shots.base import ShotMix, stays_inside, subject_speed
from orbit_sim.subject import SubjectMotion
from orbit_trainer.config import TrainConfig, build_configs, load_config_file
from orbit_trainer.loop import collection_env, run_scene
from orbit_trainer.shots import MIX, ShotsConfig, trained_on

MOVING = GeneratorConfig(moving_share=0.6)
TODAY = "6db1da4fe9783a7d922a954f27db07ebb56336d9f912a33c49d48c8fbd1f1cfd"
"""sha256 of the scene files of generate_scene(seed) for seeds 0-59 before moving subjects
existed (the committed general results trained on them)."""


def _digest(cfg: GeneratorConfig) -> str:
    h = hashlib.sha256()
    for seed in range(60):
        h.update(scene_to_toml(generate_scene(seed, cfg)).encode())
    return h.hexdigest()


def test_default_draws_are_todays_whatever_the_moving_fields_say():
    assert _digest(GeneratorConfig()) == TODAY
    assert _digest(GeneratorConfig(subject_speed=(1.0, 2.0), walk_share=1.0, path_edge=9.0,
                                   turn_rate=(0.1, 0.2))) == TODAY


def test_moving_subjects_are_seeded_and_only_their_share_changes():
    scenes = [generate_scene(seed, MOVING) for seed in range(60)]
    assert scenes == [generate_scene(seed, MOVING) for seed in range(60)]
    moving = [s for s in scenes if s.subject.path is not None]
    assert 0.4 * 60 < len(moving) < 0.8 * 60
    assert {s.subject.path.kind for s in moving} == {"walk", "waypoints"}
    assert {s.subject.path.loop for s in moving if s.subject.path.kind == "waypoints"} == {
        True, False}
    for seed, s in enumerate(scenes):  # a still draw is today's
        if s.subject.path is None:
            assert s == generate_scene(seed)
    for s in moving[:6]:  # orbit scenes generate --config writes it to a file that loads back
        back = scene_from_dict(tomllib.loads(scene_to_toml(s)))
        assert dataclasses.replace(back, calibration=s.calibration) == s


def _walls_gap(scene, xy: np.ndarray) -> float:
    x0, x1, y0, y1, _ = scene.arena
    return float(np.min([xy[:, 0] - x0, x1 - xy[:, 0], xy[:, 1] - y0, y1 - xy[:, 1]]))


def test_moving_draws_stay_inside_and_clear_of_the_boxes_along_their_whole_path():
    cfg = MOVING
    scenes = [s for s in (generate_scene(seed, cfg) for seed in range(80))
              if s.subject.path is not None]
    speeds = []
    for s in scenes:  # each validated inside generate_scene
        path = s.subject.path
        v = min(s.velocity_limit[:2])
        assert cfg.subject_speed[0] <= path.speed <= min(cfg.subject_speed[1], v - cfg.shot_room)
        assert cfg.turn_rate[0] <= path.turn_rate_max <= cfg.turn_rate[1]
        assert abs(s.orbit.radius) <= cfg.path_edge - cfg.edge_margin
        assert path.speed + s.orbit.speed <= v + 1e-9  # the Orbit keeps up
        speeds.append(path.speed)
        if path.kind == "waypoints":
            corners = corner_turns(np.array([s.target.position, *path.waypoints]), path.loop)
            assert corners.max() <= cfg.max_corner_deg
            assert len(path.waypoints) >= cfg.waypoints[0]
        line, _ = subject_line(s)  # the walk as it walks among the drawn boxes
        assert _walls_gap(s, line) >= cfg.path_edge - 1e-6
        slack = s.jitter * math.sqrt(2)
        for b in s.boxes:
            assert footprint_gap(b, line).min() - s.target.radius >= path.margin + slack
        for k in range(3):  # a jittered reset keeps the drawn path
            offsets = np.random.default_rng(k).uniform(-s.jitter, s.jitter, (len(s.boxes), 2))
            assert SubjectMotion(s).clears(with_box_offsets(s, offsets))
    assert min(speeds) < 1.0 and max(speeds) == 2.0  # capped at 3 - shot_room
    assert any(s.boxes for s in scenes if s.subject.path.kind == "waypoints")


def test_corner_turns_of_a_square_and_a_u_turn():
    square = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    assert corner_turns(square, True).tolist() == pytest.approx([90.0] * 4)
    assert corner_turns(square[:3], False).tolist() == pytest.approx([90.0])
    assert corner_turns(np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 0.0]]), False)[0] == (
        pytest.approx(180.0))


def test_a_faster_velocity_limit_lets_the_subjects_run():
    cfg = GeneratorConfig(moving_share=1.0, velocity_limit=(6.0, 6.0, 1.5))
    scenes = [generate_scene(seed, cfg) for seed in range(30)]
    assert {s.velocity_limit for s in scenes} == {(6.0, 6.0, 1.5)}
    assert max(s.subject.path.speed for s in scenes) > 2.5
    with pytest.raises(ValueError):
        GeneratorConfig(velocity_limit=(3.0, 0.0, 1.5))
    with pytest.raises(ValueError):
        GeneratorConfig(moving_share=1.5)


def test_the_generated_mix_draws_every_type_with_a_command_its_scene_can_fly():
    mix = ShotMix(load_scene("paper"), SceneSampler(MOVING))
    draws = [mix(np.random.default_rng(seed)) for seed in range(45)]
    assert draws == [mix(np.random.default_rng(seed)) for seed in range(45)]
    assert {s.orbit.shot for s in draws} == set(SHOTS)
    for s in draws:  # each validated by with_shot
        assert get_shot(s.orbit.shot).problem(shot_of(s), s) is None
        assert stays_inside(shot_of(s), s, mix.edge_margin)
    chase = [dict(s.orbit.params).get("angle_deg", 0.0) for s in draws if s.orbit.shot == "chase"]
    flyby = [s for s in draws if s.orbit.shot == "flyby"]
    assert len(set(chase)) > 3
    assert {math.copysign(1.0, s.orbit.radius) for s in flyby} == {-1.0, 1.0}
    assert all(s.orbit.speed + subject_speed(s) <= min(s.velocity_limit[:2]) for s in flyby)
    assert any(s.subject.path is not None for s in flyby)


def test_the_fixed_mix_still_flies_the_example_commands():
    scene = load_scene("paper")
    names = sorted(SHOTS)
    for seed in range(6):
        drawn = ShotMix(scene)(np.random.default_rng(seed))
        shot = SHOTS[names[int(np.random.default_rng(seed).integers(len(names)))]]
        cmd = shot.example(scene)
        assert drawn == scene.with_shot(cmd.radius, cmd.altitude, cmd.speed, shot=cmd.shot,
                                        params=cmd.params)


def test_train_shot_mix_on_random_scenes_resets_into_drawn_shots_the_teacher_flies():
    cfg = TrainConfig(scenes="random", shot="mix", generator=MOVING)
    env, teacher = collection_env(cfg, load_scene("paper"))
    try:
        shots, moving = set(), 0
        for seed in range(6):
            _, info = env.reset(seed=seed)
            teacher.reset()
            shots.add(env.scene.orbit.shot)
            moving += env.scene.subject.path is not None
            for _ in range(3):
                _, _, terminated, _, info = env.step(teacher.act(info["ground_truth"]))
                assert not terminated
        assert len(shots) > 1 and moving > 0
    finally:
        env.close()
    with pytest.raises(ValueError, match="radius"):
        TrainConfig(scenes="random", shot="mix", radius=5.0)


def test_one_drawn_moving_chase_is_flown_by_the_teacher_without_collision():
    mix = ShotMix(load_scene("paper"), SceneSampler(GeneratorConfig(moving_share=1.0)),
                  ("chase",))
    scene = dataclasses.replace(mix(np.random.default_rng(3)), max_steps=25)
    env = OrbitEnv(scene)
    teacher = MPCTeacher.for_scene(scene)
    try:
        _, info = env.reset(seed=0, options={"start_index": 0})
        for _ in range(25):
            _, _, terminated, truncated, info = env.step(teacher.act(info["ground_truth"]))
            assert not terminated
        assert truncated and info["tracking_error"] < 3.0
    finally:
        env.close()


def test_the_shots_experiment_option_builds_the_random_train_command():
    fixed = ShotsConfig(seeds=(0,))
    random = ShotsConfig(seeds=(0,), scenes="random", train_config="moving.yaml")
    (spec_f,), (spec_r,) = fixed.specs(), random.specs()
    assert "--scenes" not in spec_f.args and "--config" not in spec_f.args
    args = spec_r.args
    assert args[:2] == ("--shot", MIX)
    assert args[args.index("--scenes") + 1] == "random"
    assert args[args.index("--config") + 1] == "moving.yaml"
    assert set(args) >= set(spec_f.args)
    per_shot = ShotsConfig(seeds=(0,), per_shot=True, scenes="random")
    assert all(s.args[s.args.index("--shot") + 1] == s.name and "--scenes" in s.args
               for s in per_shot.specs())
    with pytest.raises(ValueError, match="scenes"):
        ShotsConfig(scenes="generated")
    flyby = ShotsConfig(seeds=(0, 1), per_shot=True, shots=["flyby"], scenes="random")
    assert [(s.name, s.seed) for s in flyby.specs()] == [("flyby", 0), ("flyby", 1)]
    assert flyby.variants() == {"flyby": ("flyby",)}
    for bad in ({"shots": ("flyby",)}, {"shots": ("dolly",), "per_shot": True}):
        with pytest.raises(ValueError, match="shots"):
            ShotsConfig(**bad)


def test_the_committed_moving_config_trains_the_mix_on_moving_subjects():
    root = Path(__file__).resolve().parents[1]
    configs = build_configs(load_config_file(root / "results" / "shots" / "moving.yaml"),
                            {"train": {"shot": MIX}})
    train = configs["train"]
    assert train.scenes == "random" and train.generator == GeneratorConfig(moving_share=0.7)


def test_the_report_says_what_each_run_trained_on(tmp_path):
    def run(train: TrainConfig) -> Path:
        d = tmp_path / str(len(list(tmp_path.iterdir())))
        d.mkdir()
        (d / "config.json").write_text(json.dumps({"train": dataclasses.asdict(train)}))
        return d

    assert trained_on(run(TrainConfig(scene="walk.toml", shot="mix"))) == "scene walk.toml"
    assert trained_on(run(TrainConfig(scenes="random", shot="mix"))) == (
        "generated scenes (default generator)")
    assert trained_on(run(TrainConfig(scenes="random", shot="mix", generator=MOVING))) == (
        "generated scenes (moving_share 0.0 -> 0.6)")
    looks = TrainConfig(scene="walk.toml", shot="mix", generator=GeneratorConfig(appearance=True))
    assert trained_on(run(looks)) == "scene walk.toml (appearance false -> true)"


def test_the_report_names_every_setting_a_run_changed(tmp_path):
    """run_settings (the general and paper reports' settings column) names augmentation,
    the teacher's margin and the generated distribution, which tell runs apart too."""
    from orbit_policy.config import PolicyConfig
    from orbit_trainer.config import DDPGConfig
    from orbit_trainer.experiment import run_settings
    from orbit_trainer.loop import run_config

    path = tmp_path / "config.json"
    train = TrainConfig(scenes="random", teacher_margin=0.5, generator=MOVING)
    path.write_text(json.dumps(run_config(train, DDPGConfig(augment=("shift", "blur")),
                                          PolicyConfig())))
    text = run_settings(path)
    assert text.endswith(", augment shift,blur, teacher margin 0.5 m, generated scenes, "
                         "moving_share 0.0 -> 0.6"), text
    path.write_text(json.dumps(run_config(TrainConfig(), DDPGConfig(), PolicyConfig())))
    assert text.startswith(run_settings(path))


def test_a_single_shot_type_on_generated_scenes_evaluates_its_example_command() -> None:
    """``orbit train --shot chase --scenes random`` from an Orbit scene: the evaluation scene
    flies the Chase's example command (the Orbit's radius is no chase distance)."""
    scene = run_scene(TrainConfig(scene="paper", shot="chase", scenes="random"))
    want = get_shot("chase").example(load_scene("paper"))
    assert (scene.orbit.shot, scene.orbit.radius, scene.orbit.speed) == (
        "chase", want.radius, want.speed)
    assert run_scene(TrainConfig(scene="paper", shot="chase", radius=5.0)).orbit.radius == 5.0


def test_drawn_chase_approaches_leave_room_for_the_subjects_speed() -> None:
    rng = np.random.default_rng(0)
    walking = load_scene("orbit_sim/scenes/shots/chase/walking.toml")
    limit = min(walking.velocity_limit[:2]) - subject_speed(walking)
    speeds = [get_shot("chase").draw(rng, walking).speed for _ in range(200)]
    assert max(speeds) <= limit - 0.25 + 1e-9 and min(speeds) > 0
    still = load_scene("orbit_sim/scenes/shots/chase/still.toml")
    assert max(get_shot("chase").draw(rng, still).speed for _ in range(200)) > 2.5


def test_a_shot_mix_that_fits_no_drawn_scene_flies_the_scenes_own_shot(caplog) -> None:
    """No command of the type fits (edge margin larger than the arena): the last drawn scene
    flies its own (generated) Orbit, with a warning, instead of ending a long run."""
    scene = load_scene("paper")
    mix = ShotMix(scene, sampler=lambda rng: scene, shots=("flyby",), edge_margin=1e3)
    with caplog.at_level("WARNING"):
        flown = mix(np.random.default_rng(0))
    assert flown == scene and "no drawn flyby command fits" in caplog.text

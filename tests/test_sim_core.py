"""The sim's episode and lockstep state machine (orbit_sim/episode_runner.py), plain pytest."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from orbit_policy.shot import ShotCommand
from orbit_sim.env import OrbitEnv
from orbit_sim.episode_runner import EpisodeConfig, EpisodeRunner, episode_line
from orbit_sim.scene import SceneError, load_scene

FORWARD = np.array([0.5, 0.0, 0.0])
UP = np.array([0.0, 0.0, 2.0])


def runner_for(episode_steps: int = 100, dt: float = 0.4, **config) -> EpisodeRunner:
    """A runner on the paper scene with ``episode_steps``-step episodes and step ``dt``."""
    scene = dataclasses.replace(load_scene("paper"), max_steps=episode_steps, dt=dt)
    return EpisodeRunner(OrbitEnv(scene), EpisodeConfig(**config))


def test_lockstep_takes_one_action_per_published_step_and_flies_like_the_env() -> None:
    runner = runner_for(lockstep=True, start=(0.0, 0.0))
    assert runner.command(FORWARD) is None  # nothing published yet
    first = runner.start().step
    assert (first.ns, first.ground_truth.step, runner.waiting) == (0, 0, True)
    assert first.reward_terms is None and first.obstacles is not None
    assert "action_x" not in first.step_info
    actions = [FORWARD, np.array([0.0, 0.3, -0.2]), np.array([9.0, 0.0, 0.0])]
    steps = [runner.command(a).step for a in actions]
    assert [s.ground_truth.step for s in steps] == [1, 2, 3]
    assert runner.waiting and runner.total_steps == 3
    # the step info of step k + 1 records the (clamped) action that answered step k
    high = runner.env.action_space.high
    for step, action in zip(steps, actions, strict=True):
        recorded = [step.step_info[k] for k in ("action_x", "action_y", "action_z")]
        np.testing.assert_array_equal(recorded, np.clip(action, -high, high))
        assert step.reward_terms is not None and step.obstacles is None

    env = OrbitEnv(runner.env.scene)
    env.reset(seed=0, options={"start": (0.0, 0.0)})
    for step, action in zip(steps, actions, strict=True):
        env.step(action)
        np.testing.assert_array_equal(step.ground_truth.q, env.q)


def test_an_unanswered_step_is_handed_back_after_the_resend_period() -> None:
    runner = runner_for(lockstep=True)
    step0 = runner.start().step
    assert runner.resend(waited_s=1.9, resend_s=2.0) is None
    assert runner.resend(waited_s=2.1, resend_s=2.0) is step0
    assert runner.resend(waited_s=99.0, resend_s=0.0) is None  # 0: never
    step1 = runner.command(FORWARD).step
    assert runner.resend(waited_s=2.1, resend_s=2.0) is step1  # the awaited step, not step 0
    assert runner.command(UP).step.ground_truth.step == 2  # one answer, one step

    realtime = runner_for()
    realtime.start()
    assert realtime.resend(waited_s=10.0, resend_s=2.0) is None
    assert realtime.command(FORWARD) is None  # realtime steps on its own clock


def test_stamps_advance_by_the_scenes_dt_and_never_repeat_across_episodes() -> None:
    runner = runner_for(episode_steps=3, dt=0.25)
    stamps = [runner.start().step.ns]
    stamps += [runner.advance(FORWARD).step.ns for _ in range(7)]
    step = 250_000_000
    assert runner.step_ns == step
    assert stamps == [k * step for k in range(8)]  # episode 1 starts one step after 0 ended
    assert [e["first_stamp_ns"] for e in runner.episodes] == [0, 4 * step]
    assert runner.episode == 1 and runner.offset_ns == 4 * step


def test_a_truncated_episode_ends_and_the_next_starts_from_the_seeded_stream() -> None:
    runner = runner_for(episode_steps=3, seed=7)
    runner.start()
    ended = [runner.advance(FORWARD).ended for _ in range(3)]
    assert ended[:2] == [None, None]
    record = ended[2]
    assert (record["episode"], record["truncated"], record["terminated"], record["complete"],
            record["steps"]) == (0, True, False, True, 3)
    assert runner.advance(FORWARD).step.ground_truth.step == 0  # no step after the last one
    assert "episode 0 truncated after 3 steps" in episode_line(record)

    env = OrbitEnv(runner.env.scene)  # the same random starts: seeded once, then continued
    _, info0 = env.reset(seed=7)
    _, info1 = env.reset()
    assert record["start"] == info0["ground_truth"].q[:2].tolist()
    assert runner.episode_start == info1["ground_truth"].q[:2].tolist()
    assert runner.episode_start != record["start"]


def test_a_fixed_start_holds_for_every_episode_and_termination_ends_one() -> None:
    runner = runner_for(start=(0.0, 0.0))
    runner.start()
    advance = runner.advance(UP)
    while advance.ended is None:
        advance = runner.advance(UP)
    assert advance.step.step_info["terminated"] and advance.step.step_info["out_of_arena"]
    assert advance.ended["terminated"] and not advance.ended["truncated"]
    again = runner.advance(UP).step
    assert again.ground_truth.step == 0 and again.step_info["episode"] == 1
    np.testing.assert_array_equal(again.ground_truth.q[:2], (0.0, 0.0))


def test_a_reset_request_cuts_the_episode_short() -> None:
    runner = runner_for()
    runner.start()
    runner.advance(FORWARD)
    runner.request_reset()
    advance = runner.advance(FORWARD)  # consumed by the reset: no env step
    assert advance.step.ground_truth.step == 0 and runner.total_steps == 1
    assert advance.ended["complete"] is False and "was cut short" in episode_line(advance.ended)
    assert runner.cut_short() is None  # the new episode has no step yet
    runner.advance(FORWARD)
    assert runner.cut_short()["episode"] == 1
    assert [e["complete"] for e in runner.episodes] == [False, False]


def test_the_run_is_done_after_max_steps_or_episodes() -> None:
    runner = runner_for(max_steps=2, lockstep=True)
    runner.start()
    runner.command(FORWARD)
    assert not runner.done and runner.waiting
    runner.command(FORWARD)
    assert runner.done and not runner.waiting  # the last step awaits nothing
    assert runner.command(FORWARD) is None

    runner = runner_for(episode_steps=2, episodes=2)
    runner.start()
    done = [runner.advance(FORWARD) and runner.done for _ in range(5)]
    assert done == [False, False, False, False, True]  # 2 steps, step 0, 2 steps


def test_a_changed_shot_starts_a_new_shot_and_holds_for_the_next_episodes() -> None:
    runner = runner_for(episode_steps=2)
    runner.start()
    scene_shot = runner.env.shot
    assert runner.set_shot(scene_shot) is False  # the shot already flown
    new = ShotCommand(-scene_shot.radius, scene_shot.altitude, scene_shot.speed)  # reversed
    assert runner.set_shot(new) is True
    info = runner.advance(FORWARD).step.step_info
    assert (info["shot_radius"], info["shot_count"]) == (new.radius, 2)
    with pytest.raises(SceneError):
        runner.set_shot(ShotCommand(1.0, scene_shot.altitude, 50.0))  # v^2/r > accel_max
    assert runner.shot == new
    runner.advance(FORWARD)  # truncated
    info = runner.advance(FORWARD).step.step_info  # the next episode
    assert (info["step"], info["shot_radius"], info["shot_count"]) == (0, new.radius, 1)


def test_an_initial_shot_the_scene_cannot_fly_is_refused() -> None:
    env = OrbitEnv(load_scene("paper"))
    with pytest.raises(SceneError):
        EpisodeRunner(env, EpisodeConfig(shot=ShotCommand(1.0, 5.0, 50.0)))


def recorded_action(step) -> list[float]:
    return [step.step_info[k] for k in ("action_x", "action_y", "action_z")]


def test_a_late_answer_and_its_resent_copy_advance_one_step_not_two() -> None:
    """Step 1 goes unanswered past the resend period and is published again; its late first
    answer and the responder's copy both arrive. The copy is held, not taken for step 2: the
    recorded action of every step is the answer to the step before it."""
    runner = runner_for(lockstep=True, start=(0.0, 0.0))
    runner.start()
    answers = [np.array([0.1, 0.0, 0.0]), np.array([0.2, 0.1, 0.0]), np.array([0.3, 0.0, 0.1])]
    steps = [runner.command(answers[0]).step]
    assert runner.resend(waited_s=2.1, resend_s=2.0) is steps[0]  # step 1 goes out again
    steps.append(runner.command(answers[1]).step)  # the late first answer
    assert runner.command(answers[1]) is None  # its copy: not the action of step 2
    assert runner.held is not None and runner.resend(waited_s=2.1, resend_s=2.0) is None
    steps.append(runner.command(answers[2]).step)
    assert runner.held is None and runner.duplicates == 1
    assert [s.ground_truth.step for s in steps] == [1, 2, 3]
    for step, answer in zip(steps, answers, strict=True):
        np.testing.assert_allclose(recorded_action(step), answer)
    assert runner.command(answers[2]).step.ground_truth.step == 4  # step 3 went out once


def test_a_held_command_that_no_other_follows_is_the_next_steps_answer() -> None:
    """The answer to step 2 may equal the one to step 1 (a hover, a saturated command); held
    as a possible copy, it is taken once step 2 has waited the resend period."""
    runner = runner_for(lockstep=True, start=(0.0, 0.0))
    runner.start()
    hover = np.zeros(3)
    runner.command(FORWARD)
    runner.resend(waited_s=2.1, resend_s=2.0)
    runner.command(hover)
    assert runner.command(hover) is None
    assert runner.release_held(waited_s=1.0, resend_s=2.0) is None
    step = runner.release_held(waited_s=2.1, resend_s=2.0).step
    assert step.ground_truth.step == 3 and runner.duplicates == 0
    np.testing.assert_allclose(recorded_action(step), hover)
    assert runner.release_held(waited_s=9.0, resend_s=2.0) is None
    assert runner.command(hover).step.ground_truth.step == 4  # nothing more is held


def test_without_a_re_publication_equal_answers_are_taken_at_once() -> None:
    runner = runner_for(lockstep=True, start=(0.0, 0.0))
    runner.start()
    assert [runner.command(FORWARD).step.ground_truth.step for _ in range(3)] == [1, 2, 3]
    assert runner.duplicates == 0


def test_a_step_that_raises_leaves_the_step_awaiting_its_action(
        monkeypatch: pytest.MonkeyPatch) -> None:
    runner = runner_for(lockstep=True, start=(0.0, 0.0))
    runner.start()

    def fail(action: np.ndarray) -> None:
        raise SceneError("start [0.0, 0.0] is inside an obstacle")

    monkeypatch.setattr(runner.env, "step", fail)
    with pytest.raises(SceneError):
        runner.command(FORWARD)
    assert runner.waiting and runner.resend(waited_s=2.1, resend_s=2.0) is not None
    monkeypatch.undo()
    assert runner.command(FORWARD).step.ground_truth.step == 1

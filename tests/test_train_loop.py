"""The in-process training loop: logs, checkpoints, and resume after a kill."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from orbit_policy.checkpoint import load_policy
from orbit_policy.config import PolicyConfig
from orbit_trainer.buffer import ReplayBuffer
from orbit_trainer.config import DDPGConfig, TrainConfig
from orbit_trainer.loop import Trainer


def make(scene: Path, out: Path, episodes: int) -> Trainer:
    torch.set_num_threads(1)
    return Trainer(TrainConfig(scene=str(scene), episodes=episodes, out=str(out), eval_every=2,
                               checkpoint_every=1),
                   DDPGConfig(learning_starts=16, batch_size=8, buffer_size=500),
                   PolicyConfig())


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_train_logs_checkpoints_and_resumes_after_a_kill(short_scene, tmp_path):
    out = tmp_path / "run"
    first = make(short_scene, out, episodes=3)
    first.train(progress=False)
    assert [r["episode"] for r in rows(out / "episodes.csv")] == ["1", "2", "3"]
    updates_before = first.agent.num_updates
    assert updates_before > 0
    buffered = len(first.buffer)
    for name in ("state.pt", "buffer.npz", "last.safetensors", "best.safetensors", "eval.csv"):
        assert (out / name).exists(), name
    losses = rows(out / "episodes.csv")[-1]
    for key in ("critic_loss", "actor_q_loss", "distill_loss", "q_mean"):
        assert losses[key] not in ("", "nan"), key
    # A kill after episode 4 was logged but before its checkpoint: the resumed run replays it.
    with (out / "episodes.csv").open("a") as f:
        f.write("4" + "," * (len(rows(out / "episodes.csv")[0]) - 1) + "\n")
    # A new process with the same command and a larger budget continues where it stopped.
    second = make(short_scene, out, episodes=5)
    assert second.prepare()
    assert second.episode == 3
    assert second.agent.num_updates == updates_before
    assert len(second.buffer) == buffered
    second.train(progress=False)
    assert [r["episode"] for r in rows(out / "episodes.csv")] == ["1", "2", "3", "4", "5"]
    _, _, meta = load_policy(out / "last.safetensors")
    assert meta["training"]["episode"] == 5
    assert meta["scene"]["name"] == "paper"


def test_a_resume_keeps_the_best_actors_score_and_the_health_counters(short_scene, tmp_path):
    """An evaluation after the last checkpoint wrote best.safetensors: the resumed run takes
    its score, not the older state's, so a worse actor cannot replace it; the rejected
    transitions and refused checkpoints carry over instead of restarting at 0."""
    from orbit_policy.checkpoint import load_training_state, save_training_state

    out = tmp_path / "run"
    first = make(short_scene, out, episodes=2)
    first.guard.rejected["reward"] = 2
    first.train(progress=False)
    _, _, meta = load_policy(out / "best.safetensors")
    state = load_training_state(out / "state.pt")
    save_training_state(out / "state.pt", {**state, "best_score": -np.inf})
    second = make(short_scene, out, episodes=3)
    assert second.prepare()
    assert second.best_score == meta["training"]["eval_score"] > -np.inf
    assert second.guard.rejected_total == 2
    assert meta["training"]["distill_lambda"] == second.agent.distill_lambda


def test_a_run_directory_of_another_configuration_is_refused(short_scene, tmp_path):
    out = tmp_path / "run"
    make(short_scene, out, episodes=1).train(progress=False)
    other = Trainer(TrainConfig(scene=str(short_scene), episodes=1, out=str(out)),
                    DDPGConfig(distill_lambda=0.0), PolicyConfig())
    with pytest.raises(ValueError, match=r"different config: .*ddpg\.distill_lambda 1\.0 -> 0\.0"):
        other.prepare()


def test_a_moved_run_directory_resumes_with_a_larger_budget(short_scene, tmp_path):
    first = make(short_scene, tmp_path / "run", episodes=2)
    first.train(progress=False)
    (tmp_path / "run").rename(tmp_path / "moved")
    moved = make(short_scene, tmp_path / "moved", episodes=3)
    assert moved.prepare()
    assert (moved.episode, moved.agent.num_updates) == (2, first.agent.num_updates)
    moved.train(progress=False)
    assert [r["episode"] for r in rows(tmp_path / "moved" / "episodes.csv")] == ["1", "2", "3"]


def test_a_run_with_nothing_to_train_keeps_its_prefilled_buffer(short_scene, tmp_path):
    trainer = make(short_scene, tmp_path / "run", episodes=0)
    frame = {"image": np.zeros((84, 84, 3), np.uint8)}
    trainer.buffer.start_episode(frame)
    for t in range(3):
        trainer.buffer.add(np.zeros(3), np.ones(3), 0.5, frame, False, t == 2)
    trainer.train(progress=False)  # what `orbit train --from-bag B --episodes 0` runs
    assert len(ReplayBuffer.load(tmp_path / "run" / "buffer.npz")) == 3
    resumed = make(short_scene, tmp_path / "run", episodes=1)
    assert resumed.prepare() and len(resumed.buffer) == 3


def test_teacher_fallbacks_are_counted_per_episode(short_scene, tmp_path):
    trainer = make(short_scene, tmp_path / "run", episodes=3)
    solve = trainer.teacher.act

    def falling_back(*args, **kwargs):  # every solve counted as a fallback
        stats = trainer.teacher.mpc.stats
        stats["fallbacks"] = stats.get("fallbacks", 0) + 1
        return solve(*args, **kwargs)

    trainer.teacher.act = falling_back
    trainer.train(progress=False)
    log = rows(tmp_path / "run" / "episodes.csv")
    counted = [int(r["teacher_fallbacks"]) for r in log]
    assert all(c >= int(r["steps"]) for c, r in zip(counted, log, strict=True))
    assert sum(counted) == trainer.teacher.mpc.stats["fallbacks"]  # each episode's own, not a sum


def test_a_buffer_from_another_checkpoint_or_none_is_said_on_resume(short_scene, tmp_path,
                                                                     caplog):
    out = tmp_path / "run"
    make(short_scene, out, episodes=2).train(progress=False)  # checkpoints after 1 and 2
    newer = make(short_scene, tmp_path / "newer", episodes=3)
    newer.train(progress=False)
    (tmp_path / "newer" / "buffer.npz").replace(out / "buffer.npz")  # a kill between writes
    with caplog.at_level("WARNING", logger="orbit_trainer.loop"):
        resumed = make(short_scene, out, episodes=4)
        assert resumed.prepare() and resumed.episode == 2
    assert "holds 3 episodes, state.pt was saved with 2" in caplog.text
    caplog.clear()
    (out / "buffer.npz").unlink()
    with caplog.at_level("WARNING", logger="orbit_trainer.loop"):
        assert make(short_scene, out, episodes=4).prepare()
    assert "no buffer.npz beside state.pt" in caplog.text


def test_jitter_moves_the_training_boxes_never_the_evaluation_layout(short_scene, tmp_path):
    trainer = Trainer(TrainConfig(scene=str(short_scene), episodes=1, out=str(tmp_path / "r"),
                                  jitter=1.0), DDPGConfig(), PolicyConfig())
    assert trainer.env.scene.jitter == 1.0 and trainer.eval_env.scene.jitter == 0.0

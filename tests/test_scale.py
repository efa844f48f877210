"""``orbit train --actors N`` (orbit_trainer.actors) and ``--device``: rollout actors on a local
Ray instance, their faults, their weights; ``--actors 0`` without Ray."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from orbit_policy.config import PolicyConfig
from orbit_trainer.config import ConfigError, DDPGConfig, ScaleConfig, TrainConfig
from orbit_trainer.ddpg import DDPGAgent
from orbit_trainer.loop import make_trainer, update_agent

ROOT = Path(__file__).resolve().parents[1]
NO_RAY = "the scale extra is not installed (pip install -e '.[scale]'): Ray is absent"


def configs(scene: Path, out: Path, episodes: int, **ddpg: object,
            ) -> tuple[TrainConfig, DDPGConfig, PolicyConfig]:
    return (TrainConfig(scene=str(scene), episodes=episodes, out=str(out), eval_every=100,
                        checkpoint_every=1),
            DDPGConfig(learning_starts=16, batch_size=8, buffer_size=500, **ddpg),
            PolicyConfig())


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_actors_0_trains_without_importing_ray(short_scene, tmp_path):
    code = ("import sys; sys.modules['ray'] = None  # any `import ray` raises ImportError\n"
            "from orbit_cli.main import main\n"
            f"code = main(['train', '--scene', {str(short_scene)!r}, '--episodes', '1', "
            f"'--out', {str(tmp_path / 'run')!r}, '--learning-starts', '4', '--batch-size', "
            "'4', '--buffer-size', '100', '--no-progress', '--actors', '0'])\n"
            "assert 'ray' not in {m.split('.')[0] for m, v in sys.modules.items() if v}\n"
            "sys.exit(code)\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert [r["episode"] for r in rows(tmp_path / "run" / "episodes.csv")] == ["1"]


def test_the_learner_updates_on_its_device_path(short_scene, tmp_path):
    trainer = make_trainer(*configs(short_scene, tmp_path / "run", 1),
                           ScaleConfig(device="cpu"))
    assert trainer.agent.device == torch.device("cpu")
    trainer.run_episode()  # 12 steps: updates from the 16th are not reached yet
    trainer.run_episode()
    before = [p.clone() for p in trainer.agent.critic.parameters()]
    updates = update_agent(trainer.agent, trainer.buffer, trainer.ddpg, 1, trainer.agent.device)
    assert updates and all(np.isfinite(u["critic_loss"]) for u in updates)
    after = list(trainer.agent.critic.parameters())
    assert all(p.device == trainer.agent.device for p in after)
    assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))
    trainer.close()


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
def test_device_cuda_without_a_gpu_is_a_config_error(short_scene, tmp_path):
    with pytest.raises(ConfigError, match="no CUDA device"):
        make_trainer(*configs(short_scene, tmp_path / "run", 1), ScaleConfig(device="cuda"))


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance of 2 CPUs for this module's actor tests."""
    ray = pytest.importorskip("ray", reason=NO_RAY)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
    yield ray
    ray.shutdown()


def run_actors(scene: Path, out: Path, episodes: int, actors: int, on_episode=None):
    from orbit_trainer.actors import ActorTrainer

    trainer = ActorTrainer(*configs(scene, out, episodes),
                           ScaleConfig(actors=actors, broadcast_every=5, chunk_steps=5))
    trainer.train(progress=False, on_episode=on_episode)
    return trainer


def test_two_actors_feed_one_learner_and_the_run_resumes(local_ray, short_scene, tmp_path):
    out = tmp_path / "run"
    first = run_actors(short_scene, out, 4, actors=2)
    log = rows(out / "episodes.csv")
    assert [r["episode"] for r in log] == ["1", "2", "3", "4"]
    assert int(log[-1]["env_steps"]) == sum(int(r["steps"]) for r in log)
    assert len(first.buffer) == first.env_steps  # whole episodes, every step stored
    assert all(n >= 1 for n in first.started)  # both actors finished episodes
    assert first.agent.num_updates > 0
    assert first._version > 1  # weights were broadcast after the first ones
    assert log[-1]["dropped_episodes"] == "0"
    # Same seed and N: the same episodes in the same order (no deaths).
    again = run_actors(short_scene, tmp_path / "again", 4, actors=2)
    assert [r["return"] for r in rows(tmp_path / "again" / "episodes.csv")] == \
        [r["return"] for r in log]
    assert again.agent.num_updates == first.agent.num_updates
    ours, theirs = (load_file(d / "last.safetensors") for d in (out, tmp_path / "again"))
    assert all(torch.equal(ours[k], theirs[k]) for k in ours)
    # A new trainer resumes the run from its checkpoint.
    second = run_actors(short_scene, out, 6, actors=2)
    assert second.agent.num_updates > first.agent.num_updates
    assert [r["episode"] for r in rows(out / "episodes.csv")] == [str(k) for k in range(1, 7)]


def test_a_resumed_learner_keeps_counting_dropped_episodes_and_restarts(short_scene, tmp_path):
    """The actors' drop and restart counters go into state.pt and come back on a resume (the
    restarts as a total: each new session's actors count their own deaths from 0)."""
    pytest.importorskip("ray", reason=NO_RAY)
    from orbit_trainer.actors import ActorTrainer

    cfg, ddpg, policy = configs(short_scene, tmp_path / "run", 1)
    first = ActorTrainer(cfg, ddpg, policy, ScaleConfig(actors=2))
    first.prepare()
    first.dropped_episodes, first.dropped_steps, first.deaths = 2, 17, [1, 2]
    first.checkpoint()
    second = ActorTrainer(cfg, ddpg, policy, ScaleConfig(actors=2))
    assert second.prepare()
    assert (second.dropped_episodes, second.dropped_steps) == (2, 17)
    assert second.deaths == [0, 0] and second.counters()["actor_restarts"] == 3


def test_a_killed_actor_is_restarted_and_its_episode_dropped(local_ray, short_scene, tmp_path):
    killed = []

    def kill_once(trainer) -> None:
        if not killed:
            local_ray.kill(trainer.actors[0], no_restart=False)
            killed.append(trainer.episode)

    trainer = run_actors(short_scene, tmp_path / "run", 5, actors=1, on_episode=kill_once)
    log = rows(tmp_path / "run" / "episodes.csv")
    assert killed == [1]
    assert [r["episode"] for r in log] == ["1", "2", "3", "4", "5"]  # training went on
    assert (trainer.dropped_episodes, sum(trainer.deaths)) == (1, 1)
    assert (log[-1]["dropped_episodes"], log[-1]["actor_restarts"]) == ("1", "1")
    assert trainer.collected_steps == trainer.env_steps + trainer.dropped_steps
    assert len(trainer.buffer) == trainer.env_steps  # nothing of the dropped episode stored


def test_an_actor_dead_for_good_stops_the_run(local_ray, short_scene, tmp_path):
    from orbit_trainer.actors import ActorTrainer

    trainer = ActorTrainer(*configs(short_scene, tmp_path / "run", 4),
                           ScaleConfig(actors=1, max_restarts=0))
    with pytest.raises(RuntimeError, match="rollout actor 0 is lost after 0 restarts"):
        trainer.train(progress=False, on_episode=lambda t: local_ray.kill(t.actors[0]))
    assert rows(tmp_path / "run" / "episodes.csv")[0]["episode"] == "1"  # checkpointed


def test_actors_without_ray_is_a_config_error(short_scene, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    monkeypatch.delitem(sys.modules, "orbit_trainer.actors", raising=False)
    with pytest.raises(ConfigError, match=r"--actors 2 needs Ray: pip install -e '\.\[scale\]'"):
        make_trainer(*configs(short_scene, tmp_path / "run", 1), ScaleConfig(actors=2))


def test_broadcast_weights_change_an_actors_actions(local_ray, short_scene, tmp_path):
    from orbit_trainer.actors import RolloutActor

    cfg, ddpg, policy = configs(short_scene, tmp_path / "run", 1, ou_sigma=0.0)
    actor = local_ray.remote(num_cpus=1)(RolloutActor).remote(cfg, ddpg, policy)
    agent = DDPGAgent(policy, ddpg, seed=0)
    old = local_ray.put(agent.actor.state_dict())
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    new = local_ray.put(agent.actor.state_dict())

    def first_action(weights, version: int) -> np.ndarray:
        chunk = local_ray.get(actor.collect.remote(weights, version, 7, 100))  # a whole episode
        assert chunk.stats is not None and chunk.seed == 7
        return chunk.steps[0].action

    before = first_action(old, 1)
    np.testing.assert_array_equal(first_action(old, 1), before)  # same seed, same weights
    assert not np.array_equal(first_action(new, 2), before)
    local_ray.kill(actor)


def test_an_actor_builds_its_env_over_the_policys_declared_shot_types(short_scene, tmp_path):
    """An actor's observation carries the shot type over the types the policy declares (the
    Orbit and the Chase: 3 wide), as the learner's env does, not over every registered type."""
    pytest.importorskip("ray", reason=NO_RAY)
    from orbit_trainer.actors import RolloutActor

    cfg, ddpg, _ = configs(short_scene, tmp_path / "run", 1)
    policy = PolicyConfig(inputs=("image", "shot", "shot_type"),
                          shots={"orbit": {}, "chase": {"angle_deg": 0.0}})
    actor = RolloutActor(cfg, ddpg, policy)
    agent = DDPGAgent(policy, ddpg, seed=0)
    chunk = actor.collect(agent.actor.state_dict(), 1, 3, 2)
    assert [s.obs["shot_type"].shape for s in chunk.steps] == [(3,), (3,)]
    assert actor.env.observation_space["shot_type"].shape == (3,)


# --- K graphs into one trainer node -------------------------------------------------------------


def test_launch_graphs_copies_all_but_the_trainer_into_namespaces():
    from orbit_cli.launch import load_profile, node_namespace, replicate_graphs

    profile = load_profile("train")
    replicate_graphs(profile, 2)
    assert [(s.name, node_namespace("/fleet", s)) for s in profile.nodes] == [
        ("sim1", "/fleet/drone1"), ("sim2", "/fleet/drone2"), ("teacher1", "/fleet/drone1"),
        ("teacher2", "/fleet/drone2"), ("trainer", "/fleet")]
    assert profile.node("trainer").params["graphs"] == 2
    assert (profile.until, profile.also_until) == ("sim1", ("sim2",))
    assert profile.node("sim2").params == profile.node("sim1").params


def test_the_trainer_node_keeps_two_graphs_apart(tmp_path, procs, ros):
    from geometry_msgs.msg import Twist

    from orbit_msgs_py import codecs
    from orbit_msgs_py.contract import REWARD_TERMS, STEP_NS, TOPICS
    from orbit_trainer.buffer import ReplayBuffer

    out = tmp_path / "run"
    node = procs.node("orbit_trainer.node", "-p", f"out:={out}", "-p", "buffer_size:=50",
                      "-p", "graphs:=2")
    roles = ("image", "step_info", "reward", "teacher_cmd_vel")
    pubs = {g: {r: ros.node.create_publisher(TOPICS[r].msg_type, f"/drone{g}/{TOPICS[r].name}",
                                             TOPICS[r].qos) for r in roles} for g in (1, 2)}
    cmds: dict[int, list[Twist]] = {1: [], 2: []}
    for g in (1, 2):
        ros.node.create_subscription(Twist, f"/drone{g}/cmd_vel",
                                     lambda m, g=g: cmds[g].append(m), TOPICS["cmd_vel"].qos)
    assert ros.spin_until(lambda: all(p.get_subscription_count() for g in pubs
                                      for p in pubs[g].values())
                          and all(ros.node.count_publishers(f"/drone{g}/cmd_vel") for g in (1, 2)),
                          90.0), procs.output(node)
    ros.spin_for(0.5)
    # Both sims' clocks start at 0: the same stamps, different frames, rewards and a_MPC.
    frames = {g: {k: np.full((84, 84, 3), 100 * g + k, np.uint8) for k in (0, 1)} for g in (1, 2)}
    reward = {1: 0.25, 2: 0.75}
    mpc = {1: np.array([1.0, 0.0, 0.0]), 2: np.array([0.0, 1.0, 0.0])}
    for g in (1, 2):
        pubs[g]["step_info"].publish(codecs.encode_step_info({"step": 0, "episode": 0}, 0))
        pubs[g]["image"].publish(codecs.encode_image(frames[g][0], 0))
    pubs[1]["teacher_cmd_vel"].publish(codecs.encode_twist_stamped(mpc[1], 0))
    assert ros.spin_until(lambda: len(cmds[1]) == 1, 10.0), procs.output(node)
    ros.spin_for(0.5)
    assert not cmds[2]  # graph 2 still waits for its own teacher's a_MPC
    pubs[2]["teacher_cmd_vel"].publish(codecs.encode_twist_stamped(mpc[2], 0))
    assert ros.spin_until(lambda: len(cmds[2]) == 1, 10.0), procs.output(node)
    for g in (1, 2):
        pubs[g]["reward"].publish(codecs.encode_reward(dict.fromkeys(REWARD_TERMS, reward[g]),
                                                       STEP_NS))
        pubs[g]["step_info"].publish(codecs.encode_step_info(
            {"step": 1, "episode": 0, "terminated": False, "truncated": True}, STEP_NS))
        pubs[g]["image"].publish(codecs.encode_image(frames[g][1], STEP_NS))
    assert ros.spin_until(lambda: len(cmds[1]) == len(cmds[2]) == 2, 10.0), procs.output(node)
    code, log = procs.stop(node, signal.SIGTERM, ros, 20.0)
    assert code == 0 and "Traceback" not in log, log
    buf = ReplayBuffer.load(out / "buffer.npz")
    assert len(buf) == 2
    for slot in np.flatnonzero(buf.valid):
        g = int(buf.obs["image"][slot, 0, 0, 0]) // 100  # the graph of o_0
        np.testing.assert_array_equal(buf.obs["image"][slot + 1], frames[g][1])  # its o_1
        assert buf.rewards[slot] == reward[g] and buf.truncated[slot]
        np.testing.assert_array_equal(buf.mpc_actions[slot], mpc[g])

"""The shot type as a policy input (issue 15): ``obs["shot_type"]`` over the types a policy
declares (``PolicyConfig.shots``), from the env, the nets, the buffer and the CLI to the
onboard policy node, which decodes the types its checkpoint declares and no others."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from sensor_msgs.msg import Image

from orbit_cli.launch import blocked_run_code, split_env
from orbit_cli.main import main
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import STEP_NS, TOPICS
from orbit_msgs_py.validate import MessageError
from orbit_policy import shot as shot_module
from orbit_policy.checkpoint import load_policy, save_policy
from orbit_policy.config import PolicyConfig
from orbit_policy.controller import PolicyController
from orbit_policy.nets import Actor
from orbit_policy.shot import (
    ShotCommand,
    declare_shot_types,
    declared_problem,
    shot_declaration,
    shot_type_size,
    shot_type_vector,
)
from orbit_sim.env import OrbitEnv
from orbit_sim.scene import SceneError, load_scene
from orbit_sim.shots.base import registered_shots
from orbit_trainer.buffer import ReplayBuffer
from tests.conftest import short_scene_file

SHOTS = shot_declaration({"chase": {"angle_deg": 0.0}, "flyby": {"start": -10.0, "end": 10.0},
                          "orbit": {}})
"""The built-in three, as ``orbit train`` declares them."""
INPUTS = ("image", "shot", "shot_type")
START_TIMEOUT = 90.0


def test_the_vector_is_the_one_hot_then_the_parameters_in_the_declared_order() -> None:
    assert set(SHOTS) <= set(registered_shots())  # the built-in modules' declarations
    flyby = ShotCommand(-4.0, 3.0, 2.0, "flyby", (("start", -6.0),))
    assert shot_type_vector(flyby, SHOTS) == (0.0, 1.0, 0.0, -6.0, 10.0)  # end at its default
    chase = ShotCommand(5.0, 3.0, 2.0, "chase", (("angle_deg", 30.0),))
    assert shot_type_vector(chase, SHOTS) == (1.0, 0.0, 0.0, 30.0, 0.0)  # zero-padded
    assert shot_type_vector(ShotCommand(-6.0, 3.0, 1.5), SHOTS) == (0.0, 0.0, 1.0, 0.0, 0.0)
    orbit_only = shot_declaration({"orbit": {}})
    assert shot_type_vector(ShotCommand(-6.0, 3.0, 1.5), orbit_only) == (1.0,)
    assert declared_problem(chase, orbit_only) == "shot: the policy knows ['orbit'], not 'chase'"
    no_angle = shot_declaration({"chase": {}})
    assert declared_problem(chase, no_angle) == "params: the policy's chase takes no ['angle_deg']"
    with pytest.raises(ValueError, match="knows"):
        shot_type_vector(chase, orbit_only)


def test_the_config_declares_the_types_with_the_input_and_round_trips() -> None:
    cfg = PolicyConfig(inputs=INPUTS, shots={"orbit": {}, "chase": {"angle_deg": 0.0}})
    assert cfg.shots == (("orbit", ()), ("chase", (("angle_deg", 0.0),)))
    assert cfg.shot_type_size == 3 and cfg.input_shape("shot_type") == (3,)
    assert PolicyConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="declares the types"):
        PolicyConfig(inputs=INPUTS)
    with pytest.raises(ValueError, match="declares the types"):
        PolicyConfig(shots=SHOTS)
    old = PolicyConfig().to_dict()
    del old["shots"]  # a file written before the key existed
    assert PolicyConfig.from_dict(old) == PolicyConfig() and PolicyConfig().shot_type_size == 0


def test_the_env_fills_it_and_the_policy_tells_the_shots_apart() -> None:
    paper = load_scene("paper")
    env = OrbitEnv(paper)
    try:
        assert env.declared_shots == registered_shots()
        assert env.observation_space["shot_type"].shape == (shot_type_size(env.declared_shots),)
        cfg = PolicyConfig(inputs=INPUTS, shots=env.declared_shots)
        torch.manual_seed(0)
        policy = PolicyController(Actor(cfg), cfg)
        actions = {}
        for cmd in (ShotCommand(-6.0, 3.0, 1.5), ShotCommand(5.0, 3.0, 1.5, "chase")):
            obs, _ = env.reset(seed=0, options={"start": (6.0, 6.0), "shot": cmd})
            assert obs["shot_type"].tolist() == list(shot_type_vector(cmd, env.declared_shots))
            assert env.observation_space.contains(obs)
            policy.reset()
            actions[cmd.shot] = policy.act(obs)
        assert not np.allclose(actions["orbit"], actions["chase"], atol=1e-7)
    finally:
        env.close()
    narrow = OrbitEnv(paper, shots={"orbit": {}})
    try:
        with pytest.raises(SceneError, match="cannot say it: shot: the policy knows"):
            narrow.reset(seed=0, options={"shot": ShotCommand(5.0, 3.0, 1.5, "chase")})
        obs, _ = narrow.reset(seed=0)
        assert obs["shot_type"].tolist() == [1.0]
    finally:
        narrow.close()


def test_the_buffer_stores_it_per_key_and_reloads_its_size(tmp_path: Path) -> None:
    buf = ReplayBuffer(8, (84, 84, 3), seed=0, keys=INPUTS, shot_type_size=5)
    obs = {"image": np.zeros((84, 84, 3), np.uint8), "shot": np.ones(3, np.float32),
           "shot_type": np.array([0, 1, 0, -6, 10], np.float32)}
    buf.start_episode(obs)
    buf.add(np.zeros(3), np.zeros(3), 0.0, obs, False, False)
    with pytest.raises(ValueError, match="shot_type"):
        buf.add(np.zeros(3), np.zeros(3), 0.0, {**obs, "shot_type": np.ones(1, np.float32)},
                False, False)
    buf.save(tmp_path / "b.npz")
    back = ReplayBuffer.load(tmp_path / "b.npz")
    assert back.shot_type_size == 5
    assert back.obs["shot_type"][:2].tolist() == [[0, 1, 0, -6, 10]] * 2


def test_a_node_decodes_the_types_its_checkpoint_declares_not_the_registry(monkeypatch) -> None:
    chase = codecs.encode_shot_command(ShotCommand(5.0, 3.0, 1.5, "chase", (("angle_deg", 30.0),)))
    monkeypatch.setattr(shot_module, "SHOT_PARAMS", {"orbit": {}})  # an onboard process
    with pytest.raises(MessageError, match="shot: must be one of"):
        codecs.decode_shot_command(chase)
    declare_shot_types(shot_declaration({"chase": {"angle_deg": 0.0}}))
    assert codecs.decode_shot_command(chase).param("angle_deg") == 30.0
    with pytest.raises(ValueError, match="the policy declares"):
        declare_shot_types(shot_declaration({"chase": {"angle_deg": 5.0}}))


def test_orbit_train_on_the_mix_with_the_shot_type(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["train", "--scene", str(short_scene_file(tmp_path, 4)), "--out", str(out),
                 "--shot", "mix", "--inputs", "image,shot,shot_type", "--episodes", "2",
                 "--learning-starts", "2", "--batch-size", "2", "--buffer-size", "50",
                 "--eval-every", "2", "--no-progress"]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["policy"]["shots"] == {name: dict(p) for name, p in registered_shots()}
    _, cfg, _ = load_policy(out / "last.safetensors")
    assert cfg.shots == registered_shots() and "shot_type" in cfg.inputs
    assert ReplayBuffer.load(out / "buffer.npz").shot_type_size == cfg.shot_type_size


def _shot_policy(path: Path) -> Path:
    """A policy file taking the shot type of the Orbit and the Chase (random weights)."""
    torch.manual_seed(0)
    cfg = PolicyConfig(inputs=INPUTS, shots={"orbit": {}, "chase": {"angle_deg": 0.0}})
    scene = {"name": "test", "reward": {"z_min": 1.5, "z_max": 4.5},
             "orbit": {"radius": -6.0, "altitude": 3.0, "speed": 1.5, "accel_max": 2.0,
                       "shot": "orbit", "params": []}}
    save_policy(path, Actor(cfg), cfg, scene=scene)
    return path


def test_the_onboard_node_flies_a_declared_chase_and_drops_an_undeclared_flyby(
        tmp_path: Path, procs, ros) -> None:
    procs.env = split_env(procs.env)
    node = procs.start("-c", blocked_run_code("orbit_policy.node"), "--ros-args",
                       "-p", f"checkpoint:={_shot_policy(tmp_path / 'p.safetensors')}",
                       "-p", "cmd_vel_topic:=/cmd_vel")
    shots = ros.node.create_publisher(DiagnosticArray, TOPICS["shot_command"].name,
                                      TOPICS["shot_command"].qos)
    images = ros.node.create_publisher(Image, "/camera/image_raw", TOPICS["image"].qos)
    cmds: list[Twist] = []
    ros.node.create_subscription(Twist, "/cmd_vel", cmds.append, TOPICS["cmd_vel"].qos)
    assert ros.spin_until(lambda: shots.get_subscription_count() > 0
                          and images.get_subscription_count() > 0, START_TIMEOUT), \
        procs.output(node)
    shots.publish(codecs.encode_shot_command(ShotCommand(5.0, 3.0, 1.5, "chase",
                                                         (("angle_deg", 30.0),))))
    assert ros.spin_until(lambda: "new shot" in procs.output(node), 20.0), procs.output(node)
    flyby = codecs.encode_shot_command(ShotCommand(-4.0, 3.0, 2.0, "flyby"))
    shots.publish(flyby)
    assert ros.spin_until(lambda: "dropped a malformed shot_command" in procs.output(node),
                          20.0), procs.output(node)
    rng = np.random.default_rng(0)
    for k in range(1, 6):  # sensor QoS is best effort: resend (new stamp) until answered
        images.publish(codecs.encode_image(rng.integers(0, 256, (84, 84, 3), np.uint8),
                                           k * STEP_NS))
        if ros.spin_until(lambda: bool(cmds), 3.0):
            break
    code, out = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0 and cmds, out
    assert "shot='chase'" in out and "shot: must be one of ('orbit', 'chase')" in out, out
    assert "blocked" not in out


def test_orbit_eval_builds_the_env_over_the_checkpoints_declared_types(tmp_path: Path,
                                                                       tiny_suite: Path) -> None:
    """A policy declaring the Orbit and the Chase (a 3-wide shot_type, where every registered
    type makes it 5) flies `orbit eval` and `orbit eval --suite`: the env takes its declaration."""
    from orbit_cli.main import main

    policy = str(_shot_policy(tmp_path / "p.safetensors"))
    scene = str(short_scene_file(tmp_path, 3))
    assert main(["eval", "--checkpoint", policy, "--scene", scene, "--out",
                 str(tmp_path / "one")]) == 0
    assert json.loads((tmp_path / "one" / "metrics.json").read_text())["steps"] == 3
    assert main(["eval", "--suite", str(tiny_suite), "--checkpoint", policy, "--max-steps", "2",
                 "--out", str(tmp_path / "suite")]) == 0
    assert json.loads((tmp_path / "suite" / "suite.json").read_text())["episodes"] == 7

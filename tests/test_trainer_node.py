"""The trainer node: the ROS-free transition assembly, then the `train` profile's graph
(lockstep sim + teacher + trainer) against the in-process loop of `orbit train`."""

from __future__ import annotations

import dataclasses
import math
import random
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy

from orbit_msgs_py import codecs
from orbit_msgs_py.contract import REWARD_TERMS, STEP_NS, TOPICS
from orbit_msgs_py.runtime import STATS_QOS, stats_values
from orbit_policy.checkpoint import load_policy, load_training_state
from orbit_policy.config import PolicyConfig
from orbit_policy.observation import ODOMETRY_KEYS, odometry_keys
from orbit_trainer.assembly import StepInfo, Transition, TransitionAssembler, store
from orbit_trainer.buffer import ReplayBuffer
from orbit_trainer.config import DDPGConfig, TrainConfig
from orbit_trainer.guard import TransitionGuard
from orbit_trainer.loop import Trainer
from tests.conftest import short_scene_file

T = STEP_NS
SHAPE = (4, 4, 3)
Piece = tuple[int, dict]


# --- assembly (no ROS) -----------------------------------------------------------------------


def frame(ns: int) -> np.ndarray:
    """A tiny frame that encodes its stamp."""
    return np.full(SHAPE, (ns // T) % 256, dtype=np.uint8)


def run_pieces(episodes: list[tuple[int, str]], offset: int = 0) -> list[Piece]:
    """Every piece of a sim run whose episodes have n steps and end as given ('terminated',
    'truncated' or 'cut': the sim's ~/reset answered at step n - 1, no terminal step), in
    the sim's publish order (reward, info, image), then a_MPC and a_k; stamps continue
    across episodes as the sim's do."""
    pieces: list[Piece] = []
    ns = offset
    for e, (n, end) in enumerate(episodes):
        for k in range(n + 1):
            final = k == n and end != "cut"
            info = StepInfo(e, k, final and end == "terminated", final and end == "truncated")
            if k > 0:
                pieces.append((ns, {"reward": float(ns // T) + 0.5}))
            pieces += [(ns, {"info": info}), (ns, {"obs": frame(ns)})]
            pieces.append((ns, {"mpc_action": np.array([0.0, 1.0, ns // T])}))
            if not final:
                pieces.append((ns, {"action": np.array([1.0, 0.0, ns // T], np.float32)}))
            ns += T
            if k == n - 1 and end == "cut":
                break
    return pieces


def assemble(pieces: list[Piece], max_lag: int = 8, require_odom: bool = False,
             ) -> tuple[list[Transition], TransitionAssembler]:
    asm = TransitionAssembler(T, max_lag=max_lag, require_odom=require_odom)
    out: list[Transition] = []
    for ns, piece in pieces:
        asm.add(ns, **piece)
        out += asm.drain()
        assert len(asm) <= asm.max_pending
    return out + asm.drain(final=True), asm


def key(t: Transition) -> tuple:
    return (t.ns, t.episode, t.step, int(t.obs["image"][0, 0, 0]), tuple(t.action),
            tuple(t.mpc_action), t.reward, int(t.next_obs["image"][0, 0, 0]), t.terminated,
            t.truncated, t.first)


def buffer_of(transitions: list[Transition]) -> ReplayBuffer:
    buf = ReplayBuffer(64, SHAPE)
    guard = TransitionGuard((1e3, 1e3, 1e3))  # these actions encode their stamp in z
    for t in transitions:
        assert store(buf, t, guard)
    return buf


def test_any_arrival_order_gives_the_transitions_of_the_ordered_one() -> None:
    pieces = run_pieces([(6, "truncated"), (4, "terminated"), (3, "truncated")])
    ordered, asm = assemble(pieces)
    assert not asm.dropped and len(ordered) == 13
    assert [t.ns for t in ordered] == sorted(t.ns for t in ordered)
    t0 = ordered[0]
    assert (t0.ns, int(t0.obs["image"][0, 0, 0]), int(t0.next_obs["image"][0, 0, 0]),
            t0.reward) == (0, 0, 1, 1.5)
    np.testing.assert_array_equal(t0.mpc_action, [0.0, 1.0, 0.0])
    rng = random.Random(0)
    for trial in range(5):
        shuffled = pieces.copy()
        rng.shuffle(shuffled)  # anywhere in the run: a window as long as the run
        again, asm = assemble(shuffled, max_lag=len(pieces))
        assert [key(t) for t in again] == [key(t) for t in ordered] and not asm.dropped, trial
        # Displaced by up to 3 steps: the default window.
        local = sorted(pieces, key=lambda p: p[0] + rng.uniform(0, 3 * T))
        again, asm = assemble(local)
        assert [key(t) for t in again] == [key(t) for t in ordered] and not asm.dropped, trial


def test_episode_boundaries_keep_terminated_and_truncated_apart() -> None:
    pieces = run_pieces([(3, "truncated"), (2, "cut"), (2, "terminated")])
    transitions, asm = assemble(pieces)
    assert asm.dropped == {"episode cut": 1}  # the step whose command the reset consumed
    assert [(t.episode, t.step, t.first) for t in transitions] == [
        (0, 0, True), (0, 1, False), (0, 2, False), (1, 0, True), (2, 0, True), (2, 1, False)]
    assert [(t.terminated, t.truncated) for t in transitions] == [
        (False, False), (False, False), (False, True), (False, False), (False, False),
        (True, False)]
    buf = buffer_of(transitions)
    # ep0: 3 steps + final frame; ep1: its one stored step, cut (truncated) + frame; ep2 ...
    assert buf.valid[:10].tolist() == [1, 1, 1, 0, 1, 0, 1, 1, 0, 0]
    assert buf.truncated[:9].tolist() == [0, 0, 1, 0, 1, 0, 0, 0, 0]
    assert buf.terminated[:9].tolist() == [0, 0, 0, 0, 0, 0, 0, 1, 0]
    assert buf.episode[:9].tolist() == [0, 0, 0, 0, 1, 1, 2, 2, 2]
    assert buf.rewards[:8].tolist() == [1.5, 2.5, 3.5, 0.0, 5.5, 0.0, 7.5, 8.5]
    assert buf.obs["image"][:9, 0, 0, 0].tolist() == list(range(9))


def test_the_sims_record_of_the_executed_command_decides_the_action() -> None:
    pieces = run_pieces([(5, "truncated"), (3, "terminated")])
    ordered, _ = assemble(pieces)
    recorded: list[Piece] = []
    for ns, piece in pieces:
        info = piece.get("info")
        if "action" in piece:  # a wrong command (even steps) or none (odd), by arrival order
            if (ns // T) % 2 == 0:
                recorded.append((ns, {"action": np.zeros(3, np.float32)}))
        elif info is not None and info.step > 0:
            executed = (1.0, 0.0, float(ns // T - 1))  # what run_pieces sent in step k - 1
            recorded.append((ns, {"info": dataclasses.replace(info, action=executed)}))
        else:
            recorded.append((ns, piece))
    again, asm = assemble(recorded)
    assert [key(t) for t in again] == [key(t) for t in ordered] and not asm.dropped


def test_a_step_info_action_and_shot_lag_must_be_finite_floats() -> None:
    info = {"episode": 0, "step": 3, "action_x": 1.0, "action_y": -0.5, "action_z": 0.0}
    assert StepInfo.from_dict(info).action == (1.0, -0.5, 0.0)
    for bad in ({"action_z": None}, {"action_y": 1}, {"action_x": math.nan}):
        with pytest.raises(ValueError, match="action"):
            StepInfo.from_dict({**info, **bad})
    assert StepInfo.from_dict({"episode": 0, "step": 0}).action is None
    assert StepInfo.from_dict({**info, "shot_lag": -0.25}).shot_lag == -0.25
    assert StepInfo.from_dict(info).shot_lag is None
    for bad in ("0.1", math.inf, 1):
        with pytest.raises(ValueError, match="shot_lag"):
            StepInfo.from_dict({**info, "shot_lag": bad})


def test_the_step_info_gives_the_onboard_keys_it_records() -> None:
    info = {"episode": 0, "step": 3}
    assert StepInfo.from_dict(info).observation() == {}
    shot = {"shot_radius": 5.0, "shot_altitude": 3.0, "shot_speed": 1.5}
    obs = StepInfo.from_dict({**info, **shot, "shot_lag": -0.25}).observation()
    assert set(obs) == {"shot", "shot_lag"} and obs["shot_lag"].dtype == np.float32
    np.testing.assert_array_equal(obs["shot"], [5.0, 3.0, 1.5])
    with pytest.raises(ValueError, match="shot"):
        StepInfo.from_dict({**info, "shot_radius": 5.0})  # one of three


def odometry_of(ns: int) -> dict[str, np.ndarray]:
    """The odometry keys of a drone at altitude ``ns // T`` (m) heading east at 1 m/s."""
    return odometry_keys(float(ns // T), np.array([1.0, 0.0, 0.0]), 0.0)


def test_the_odometry_keys_join_their_step_and_are_waited_for() -> None:
    pieces = run_pieces([(5, "truncated"), (3, "terminated")])
    with_odom = [q for p in pieces for q in (
        [p, (p[0], {"odom": odometry_of(p[0])})] if "obs" in p[1] else [p])]
    shuffled = random.Random(1).sample(with_odom, len(with_odom))
    transitions, asm = assemble(shuffled, max_lag=len(with_odom), require_odom=True)
    assert not asm.dropped and [key(t) for t in transitions] == [
        key(t) for t in assemble(pieces)[0]]
    for t in transitions:
        assert set(t.obs) == {"image", *ODOMETRY_KEYS} == set(t.next_obs)
        assert (t.obs["altitude"][0], t.next_obs["altitude"][0]) == (t.ns // T, t.ns // T + 1)
        np.testing.assert_array_equal(t.obs["heading"], np.float32([1.0, 0.0]))
    without = [p for p in with_odom if p[1].get("odom") is None or p[0] != 2 * T]
    transitions, asm = assemble(without, max_lag=4, require_odom=True)
    # step 2's own transition lacks its odometry, step 1's its next observation's
    assert asm.dropped == {"no next odometry": 1, "no odometry": 1}
    assert [t.step for t in transitions] == [0, 3, 4, 0, 1, 2]
    assert set(assemble(with_odom)[0][0].obs) == {"image", *ODOMETRY_KEYS}  # if they are in


def test_stale_and_late_pieces_are_dropped_and_counted() -> None:
    pieces = run_pieces([(12, "truncated")])
    no_action = [p for p in pieces if not (p[0] == 4 * T and "action" in p[1])]
    transitions, asm = assemble(no_action)
    assert asm.dropped == {"no action": 1}
    assert [t.step for t in transitions] == [0, 1, 2, 3, *range(5, 12)]
    assert [t.first for t in transitions if t.step in (3, 5)] == [False, True]
    buf = buffer_of(transitions)  # the gap starts a new buffer episode
    assert len(buf) == 11 and buf.episode[:13].tolist() == [0] * 5 + [1] * 8

    assert asm.add(2 * T, reward=9.0) is None and asm.late >= 1  # resolved long ago
    assert asm.drain() == []

    start = next(i for i, (ns, _) in enumerate(pieces) if ns == 6 * T)
    joined, asm = assemble(pieces[start:])  # joining mid-episode
    assert asm.dropped == {"no previous step": 1} and joined[0].first
    assert [t.step for t in joined] == list(range(6, 12))

    asm = TransitionAssembler(T, max_lag=4)  # a source without images: memory stays bounded
    for k in range(200):
        asm.add(k * T, info=StepInfo(0, k), reward=1.0, mpc_action=np.zeros(3),
                action=np.zeros(3))
        assert asm.drain() == [] and len(asm) <= 5
    assert asm.dropped["no image"] == 200 - 4


def test_a_restarted_source_starts_the_assembly_over() -> None:
    pieces = run_pieces([(5, "truncated")])
    asm = TransitionAssembler(T)
    first, again = [], []
    for ns, piece in pieces:
        asm.add(ns, **piece)
        first += asm.drain()
    for ns, piece in pieces:  # the sim restarted: stamps begin at 0 again
        asm.add(ns, **piece)
        again += asm.drain()
    assert len(first) == 5 and [key(t) for t in again] == [key(t) for t in first]
    with pytest.raises(ValueError, match="terminated"):
        StepInfo.from_dict({"episode": 0, "step": 1, "terminated": 1})


# --- the graph -------------------------------------------------------------------------------

EPISODE_STEPS = 25
LEARNING = {"learning_starts": 32, "batch_size": 16, "buffer_size": 200}
GRAPH_TIMEOUT = 150.0
DEEP_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def by_stamp(ros, msg_type: type, role: str, qos=DEEP_QOS) -> dict[int, object]:
    """Subscribe the test node to a contract topic; the dict fills with {stamp: message}."""
    out: dict[int, object] = {}
    ros.node.create_subscription(msg_type, TOPICS[role].name if role in TOPICS else role,
                                 lambda m: out.setdefault(codecs.stamp_ns(m), m), qos)
    return out


GRAPH_INPUTS = ("image", "shot_lag", "altitude", "velocity", "heading")
"""The inputs of the graph-trained policy: the step info's shot lag and every odometry key."""


def in_process_buffer(scene: Path, out: Path) -> tuple[ReplayBuffer, int]:
    """The buffer and update count of ``orbit train`` after two episodes of the same run."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    trainer = Trainer(TrainConfig(scene=str(scene), out=str(out)), DDPGConfig(**LEARNING),
                      PolicyConfig(inputs=GRAPH_INPUTS))
    try:
        for _ in range(2):
            trainer.run_episode()
    finally:
        trainer.env.close()
        trainer.eval_env.close()
        torch.set_num_threads(previous)
    return trainer.buffer, trainer.agent.num_updates


def test_train_profile_learns_what_the_in_process_loop_learns(tmp_path: Path, procs, ros,
                                                              ros_domain: int) -> None:
    scene, out = short_scene_file(tmp_path, EPISODE_STEPS), tmp_path / "run"
    rewards = by_stamp(ros, DiagnosticArray, "reward")
    infos = by_stamp(ros, DiagnosticArray, "step_info")
    teacher = by_stamp(ros, TwistStamped, "teacher_cmd_vel")
    stats = by_stamp(ros, DiagnosticArray, "/trainer/stats", STATS_QOS)
    sets = {"sim.scene": scene, "sim.lockstep_settle": 1.0, "teacher.scene": scene,
            "trainer.scene": scene, "trainer.out": out, "trainer.log_period": 1.0,
            "trainer.shot_lag": True,  # the policy also takes the step info's shot lag
            "trainer.inputs": f"[{','.join(k for k in GRAPH_INPUTS if k != 'shot_lag')}]",
            **{f"trainer.{k}": v for k, v in LEARNING.items()}}
    proc = procs.start("-m", "orbit_cli.launch", "train", "--no-status", "--domain-id",
                       str(ros_domain), "--steps", "200",
                       *[a for k, v in sets.items() for a in ("--set", f"{k}={v}")])

    def episodes() -> int:
        return max((int(stats_values(m)["episodes"]) for m in list(stats.values())), default=0)

    assert ros.spin_until(lambda: episodes() >= 2 or proc.poll() is not None, GRAPH_TIMEOUT), \
        procs.output(proc)
    t_stop = time.monotonic()
    proc.send_signal(signal.SIGINT)  # the launcher stops the trainer first: it checkpoints
    assert ros.spin_until(lambda: proc.poll() is not None, 30.0), procs.output(proc)
    code, log = procs.wait(proc, 5)
    assert code == 0 and episodes() >= 2, log
    assert time.monotonic() - t_stop < 15.0
    assert "Traceback" not in log and "critic_loss=" in log and "checkpoint in" in log, log

    end = next(stats_values(m) for _, m in sorted(stats.items())
               if stats_values(m)["episodes"] == "2")
    assert int(end["updates"]) > 0 and end["dropped_steps"] == "0", end
    assert int(end["buffer"]) == int(end["transitions"]) >= LEARNING["learning_starts"]
    state = load_training_state(out / "state.pt")
    assert state["episode"] >= 2 and state["agent"]["num_updates"] >= int(end["updates"])
    load_policy(out / "last.safetensors")
    buf = ReplayBuffer.load(out / "buffer.npz")

    # The buffer's frame slots are the steps of the run in stamp order: slot j is t = j * T.
    info = {ns: codecs.decode_step_info(m) for ns, m in infos.items()}
    stamps = sorted(ns for ns, i in info.items() if i["episode"] < 2)
    n = len(stamps)
    assert stamps == [j * T for j in range(n)] and buf.size >= n
    final = [info[ns]["terminated"] or info[ns]["truncated"] for ns in stamps]
    assert buf.valid[:n].tolist() == [not f for f in final]
    valid = np.flatnonzero(buf.valid[:n])
    # This test's own subscription to the teacher may match it after its first messages (the
    # sim's start-up barrier waits for the graph's subscribers, not for this observer's).
    missed = [int(j) for j in valid if j * T not in teacher]
    assert missed == [int(j) for j in valid[:len(missed)]] and len(missed) <= 3, missed
    for j in valid:
        nxt = info[(j + 1) * T]
        assert buf.rewards[j] == np.float32(codecs.decode_reward(rewards[(j + 1) * T])["total"])
        if j * T in teacher:
            np.testing.assert_array_equal(buf.mpc_actions[j],
                                          codecs.decode_twist_stamped(teacher[j * T]).astype(
                                              np.float32))
        assert (buf.terminated[j], buf.truncated[j]) == (nxt["terminated"], nxt["truncated"])

    ref, ref_updates = in_process_buffer(scene, tmp_path / "in_process")
    assert ref.size == n and ref_updates == int(end["updates"])
    for name in ("valid", "terminated", "truncated", "episode"):
        np.testing.assert_array_equal(getattr(buf, name)[:n], getattr(ref, name)[:n], name)
    # Equal in practice; the margins only absorb the odometry's float round trip.
    np.testing.assert_allclose(buf.rewards[:n], ref.rewards[:n], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(buf.actions[:n], ref.actions[:n], rtol=0, atol=1e-5)
    np.testing.assert_allclose(buf.mpc_actions[:n], ref.mpc_actions[:n], rtol=0, atol=1e-5)
    lags, ref_lags = buf.obs["shot_lag"][:n, 0], ref.obs["shot_lag"][:n, 0]
    np.testing.assert_array_equal(lags, np.float32([info[ns]["shot_lag"] for ns in stamps]))
    np.testing.assert_allclose(lags, ref_lags, rtol=0, atol=1e-5)
    assert np.abs(lags).max() > 0.01  # the lag is not all zeros
    for k in ODOMETRY_KEYS:  # from /odom, as the policy node computes them
        np.testing.assert_allclose(buf.obs[k][:n], ref.obs[k][:n], rtol=0, atol=1e-5, err_msg=k)
    assert np.ptp(buf.obs["altitude"][:n]) > 0.1 and np.ptp(buf.obs["velocity"][:n]) > 0.1
    assert np.mean(buf.obs["image"][:n] != ref.obs["image"][:n]) < 1e-3



def bad_pieces(ns: int) -> list[tuple[str, object]]:
    """Malformed messages of every input of the trainer, stamped ``ns``."""
    bgr = codecs.encode_image(np.zeros((84, 84, 3), np.uint8), ns)
    bgr.encoding = "bgr8"
    small = codecs.encode_image(np.zeros((8, 8, 3), np.uint8), ns)
    reward = codecs.encode_reward(dict.fromkeys(REWARD_TERMS, 0.0), ns)
    reward.status[0].values[0].value = "nan"
    info = codecs.encode_step_info({"step": 0, "episode": 0, "terminated": "maybe"}, ns)
    teacher = codecs.encode_twist_stamped(np.zeros(3), ns)
    teacher.twist.linear.y = math.inf
    world = codecs.encode_twist_stamped(np.zeros(3), ns, frame_id="odom")
    return [("image", bgr), ("image", small), ("reward", reward), ("step_info", info),
            ("teacher_cmd_vel", teacher), ("teacher_cmd_vel", world)]


def test_trainer_node_drops_malformed_input_and_checkpoints_on_sigterm(tmp_path: Path, procs,
                                                                       ros) -> None:
    out = tmp_path / "run"
    node = procs.node("orbit_trainer.node", "-p", f"out:={out}", "-p", "buffer_size:=50")
    pubs = {role: ros.node.create_publisher(TOPICS[role].msg_type, TOPICS[role].name,
                                            TOPICS[role].qos)
            for role in ("image", "step_info", "reward", "teacher_cmd_vel")}
    stats = by_stamp(ros, DiagnosticArray, "/trainer/stats", STATS_QOS)
    cmds: list[tuple[float, Twist]] = []
    ros.node.create_subscription(Twist, TOPICS["cmd_vel"].absolute,
                                 lambda m: cmds.append((time.monotonic(), m)),
                                 TOPICS["cmd_vel"].qos)
    assert ros.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values())
                          and ros.node.count_publishers("/cmd_vel") > 0, 90.0), \
        procs.output(node)
    ros.spin_for(0.5)
    for role, msg in bad_pieces(0):
        pubs[role].publish(msg)
    rgb = np.random.default_rng(0).integers(0, 256, (84, 84, 3), dtype=np.uint8)
    pubs["step_info"].publish(codecs.encode_step_info({"step": 0, "episode": 0}, 0))
    pubs["image"].publish(codecs.encode_image(rgb, 0))
    ros.spin_for(1.0)
    assert not cmds  # a_MPC of step 0 is still missing
    pubs["teacher_cmd_vel"].publish(codecs.encode_twist_stamped(np.array([1.0, 0, 0]), 0))
    assert ros.spin_until(lambda: len(cmds) == 1, 10.0), procs.output(node)
    assert any(v != 0.0 for v in (cmds[0][1].linear.x, cmds[0][1].linear.y))
    pubs["reward"].publish(codecs.encode_reward(dict.fromkeys(REWARD_TERMS, 0.25), T))
    pubs["step_info"].publish(codecs.encode_step_info(
        {"step": 1, "episode": 0, "terminated": False, "truncated": True}, T))
    pubs["image"].publish(codecs.encode_image(rgb, T))
    assert ros.spin_until(lambda: len(cmds) == 2, 10.0), procs.output(node)  # terminal: zero
    t_stop = time.monotonic()
    code, log = procs.stop(node, signal.SIGTERM, ros, 20.0)
    assert code == 0, log
    assert all(is_zero(m) for t, m in cmds[1:]) and any(t > t_stop for t, _ in cmds), log
    assert "dropped a malformed image message" in log and "Traceback" not in log  # throttled
    values = stats_values(stats[0])  # of the transition of step 0
    assert (values["transitions"], values["bad_msgs"], values["dropped_steps"]) == ("1", "6", "0")
    buf = ReplayBuffer.load(out / "buffer.npz")
    assert len(buf) == 1 and buf.truncated[0] and buf.rewards[0] == 0.25
    np.testing.assert_array_equal(buf.mpc_actions[0], [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(buf.obs["image"][0], rgb)
    assert load_training_state(out / "state.pt")["episode"] == 1


def is_zero(msg: Twist) -> bool:
    return all(v == 0.0 for v in (msg.linear.x, msg.linear.y, msg.linear.z,
                                  msg.angular.x, msg.angular.y, msg.angular.z))

"""Hardening against bad input (issue 13, part 3): the shared message checks, the MPC's input
box and solve-time bound, the sim's record of the executed command, lost commands answered
again, and nodes that end with their launcher. See docs/hardening.md."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from sensor_msgs.msg import Image

from orbit_mpc.config import MPCConfig
from orbit_mpc.solver import OrbitMPC
from orbit_mpc.teacher import MPCTeacher, teacher_config
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import REWARD_TERMS, STEP_NS, TOPICS
from orbit_msgs_py.runtime import stats_values
from orbit_msgs_py.validate import LOG_TEXT_LIMIT, MAX_PATH_POSES, MessageError, clip_text
from orbit_sim.env import OrbitEnv
from orbit_sim.ground_truth import GroundTruth
from orbit_sim.scene import load_scene
from tests.test_graph import (
    START_TIMEOUT,
    image,
    is_zero,
    launch,
    make_checkpoint,
    record,
    republish_twice,
)

# --- the shared checks of the codec layer ----------------------------------------------------


def test_attacker_text_is_clipped_in_errors() -> None:
    assert clip_text("short") == "short"
    clipped = clip_text("x" * 100_000)
    assert len(clipped) < LOG_TEXT_LIMIT + 40 and clipped.endswith("(100000 characters)")
    msg = codecs.encode_odom(np.zeros(3), 0.0, np.zeros(3), STEP_NS)
    msg.child_frame_id = "y" * 1_000_000
    with pytest.raises(MessageError) as err:
        codecs.decode_odom(msg)
    assert len(str(err.value)) < LOG_TEXT_LIMIT + 40


@pytest.mark.parametrize("poses", [0, 5])
def test_a_reference_path_shorter_than_the_horizon_is_malformed(poses: int) -> None:
    msg = codecs.encode_reference_path(np.ones((poses, 3)), STEP_NS)
    assert codecs.decode_reference_path(msg).positions.shape == (poses, 3)
    with pytest.raises(MessageError, match=f"path has {poses} poses, expected 10"):
        codecs.decode_reference_path(msg, min_poses=10)
    full = codecs.encode_reference_path(np.ones((10, 3)), STEP_NS)
    assert codecs.decode_reference_path(full, min_poses=10).positions.shape == (10, 3)


def test_a_path_of_too_many_poses_is_refused_before_its_poses_are_read() -> None:
    msg = codecs.encode_reference_path(np.ones((1, 3)), STEP_NS)
    msg.poses = msg.poses * (MAX_PATH_POSES + 1)
    with pytest.raises(MessageError, match=f"{MAX_PATH_POSES + 1} poses"):
        codecs.decode_reference_path(msg)


def test_more_obstacle_spheres_than_configured_are_malformed() -> None:
    spheres = np.column_stack([np.arange(8.0), np.zeros(8), np.full(8, 2.0), np.ones(8)])
    msg = codecs.encode_obstacles(np.zeros((0, 7)), spheres, STEP_NS)
    assert codecs.decode_obstacles(msg, max_spheres=8)[1].shape == (8, 4)
    with pytest.raises(MessageError, match="8 obstacle spheres, more than the 7"):
        codecs.decode_obstacles(msg, max_spheres=7)


@pytest.mark.parametrize("step", ["9" * 5000, str(2**31), "-1", "1e400"])
def test_a_step_value_that_is_no_step_index_is_malformed(step: str) -> None:
    msg = codecs.encode_step_info({"step": 1, "episode": 0}, STEP_NS)
    msg.status[0].values[0] = KeyValue(key="step", value=step)
    with pytest.raises(MessageError, match="step info step"):
        codecs.decode_step_info(msg)


def test_long_step_info_values_stay_text_and_long_numbers_are_refused() -> None:
    msg = codecs.encode_step_info({"step": 1, "episode": 0, "note": "z" * 5000}, STEP_NS)
    assert codecs.decode_step_info(msg)["note"] == "z" * 5000
    reward = codecs.encode_reward(dict.fromkeys(REWARD_TERMS, 0.0), STEP_NS)
    reward.status[0].values[0].value = "1" * 5000
    with pytest.raises(MessageError, match="5000 characters"):
        codecs.decode_reward(reward)


@contextlib.contextmanager
def _in_process_node(name: str) -> Iterator[tuple[object, object]]:
    """An OrbitNode and its executor in this process (the ros_domain fixture isolates it)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from orbit_msgs_py.runtime import OrbitNode

    rclpy.init()
    node = OrbitNode(name)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def _spin_until(executor, predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def test_a_decoding_error_out_of_a_callback_drops_the_message_and_is_counted(
        ros_domain: int) -> None:
    del ros_domain  # the environment it exports isolates this node
    with _in_process_node("orbit_guard_test") as (node, executor):
        got: list[Twist] = []

        def malformed(msg: Twist) -> None:
            got.append(msg)
            raise MessageError("k" * 10_000)

        node.contract_subscription("cmd_vel", malformed)
        pub = node.create_publisher(Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
        deadline = time.monotonic() + 10.0
        while len(got) < 3 and time.monotonic() < deadline:
            pub.publish(Twist())
            executor.spin_once(timeout_sec=0.05)
        assert len(got) >= 3 and node.bad_msgs == len(got)
        assert not node.done and node.exit_code == 0


def test_an_internal_error_out_of_a_callback_ends_the_node_with_exit_code_1(
        ros_domain: int) -> None:
    """A bug or an I/O error is no malformed message: not counted in bad_msgs and dropped, but
    the end of the node (run() then shuts it down cleanly and returns the exit code)."""
    del ros_domain
    with _in_process_node("orbit_guard_test") as (node, executor):
        def bug(msg: Twist) -> None:
            raise KeyError("k" * 10_000)

        node.contract_subscription("cmd_vel", bug)
        pub = node.create_publisher(Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
        assert _spin_until(executor, lambda: pub.publish(Twist()) or node.done)
        assert (node.exit_code, node.bad_msgs) == (1, 0)


def test_an_answer_is_sent_again_unless_it_crossed_the_re_publication(
        ros_domain: int) -> None:
    """StepAnswer: an answer that went out to no reader, or to fewer readers than there are
    now, is re-sent at the step's first re-publication; one that every reader acknowledged is
    not (it crossed the re-publication: a copy would be taken for the next step), but it is
    at the next re-publication (the sim did not take it)."""
    from orbit_msgs_py.runtime import StepAnswer

    del ros_domain
    with _in_process_node("orbit_answer_test") as (node, executor):
        answer = StepAnswer(node.create_publisher(Twist, "/cmd_vel", TOPICS["cmd_vel"].qos))
        cmd = codecs.encode_twist(np.array([0.5, 0.0, 0.1]))
        answer.publish(7, cmd)  # no reader yet: lost
        got: list[Twist] = []
        node.create_subscription(Twist, "/cmd_vel", got.append, TOPICS["cmd_vel"].qos)
        assert _spin_until(executor, lambda: answer.publisher.get_subscription_count() == 1)
        assert answer.resend(6) is False  # not the stamp answered
        assert answer.resend(7) is True
        assert _spin_until(executor, lambda: len(got) == 1)
        np.testing.assert_array_equal(codecs.decode_twist(got[0]), [0.5, 0.0, 0.1])
        answer.publish(8, Twist())
        assert _spin_until(executor, lambda: len(got) == 2)
        assert answer.resend(8) is False  # acknowledged: the re-publication crossed it
        executor.spin_once(timeout_sec=0.3)
        assert len(got) == 2
        assert answer.resend(8) is True and answer.resend(7) is False
        assert _spin_until(executor, lambda: len(got) == 3) and answer.resent == 2
        late: list[Twist] = []
        node.create_subscription(Twist, "/cmd_vel", late.append, TOPICS["cmd_vel"].qos)
        assert _spin_until(executor, lambda: answer.publisher.get_subscription_count() == 2)
        answer.publish(9, Twist())
        assert _spin_until(executor, lambda: len(late) == 1)
        node.create_subscription(Twist, "/cmd_vel", late.append, TOPICS["cmd_vel"].qos)
        assert _spin_until(executor, lambda: answer.publisher.get_subscription_count() == 3)
        assert answer.resend(9) is True  # a reader matched since: it has not got it


# --- the MPC's inputs and solve time ---------------------------------------------------------

Q_REF = np.tile([5.0, 0.0, 2.0], (10, 1))


def _bad_inputs() -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    q, a, r = np.array([0.0, 0.0, 2.0]), np.zeros(3), Q_REF
    out = []
    for value in (1e300, 1e160, math.nan, math.inf):
        out += [(f"q={value}", np.array([value, 0.0, 2.0]), a, r),
                (f"a_prev={value}", q, np.array([0.0, value, 0.0]), r),
                (f"q_ref={value}", q, a, np.vstack([r[:9], [[0.0, 0.0, value]]]))]
    return out


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_non_finite_or_huge_mpc_inputs_fall_back_without_a_solve(solver: str) -> None:
    mpc = OrbitMPC(MPCConfig(solver=solver))
    cases = _bad_inputs()
    for what, q, a_prev, q_ref in cases:
        result = mpc.solve(q, a_prev, q_ref)
        assert result.fallback == "hover" and not result.success, what
        np.testing.assert_array_equal(result.action, np.zeros(3))
    assert mpc.stats == {"solves": len(cases), "fallbacks": len(cases), "failures": 0,
                         "rejected": len(cases), "timeouts": 0}
    assert mpc.solve(np.array([0.0, 0.0, 2.0]), np.zeros(3), Q_REF).success


def test_a_rejected_input_after_a_solve_flies_the_shifted_plan() -> None:
    mpc = OrbitMPC(MPCConfig())
    first = mpc.solve(np.array([0.0, 0.0, 2.0]), np.zeros(3), Q_REF)
    result = mpc.solve(np.array([1e300, 0.0, 2.0]), np.zeros(3), Q_REF)
    assert first.success and result.fallback == "shifted"
    np.testing.assert_allclose(result.action, first.plan[1])
    assert mpc.stats["rejected"] == 1


def test_the_input_box_is_the_scenes_arena_plus_the_margin() -> None:
    scene = load_scene("paper", calibrated=False)
    cfg = teacher_config(scene)
    assert cfg.arena == tuple(scene.arena) and cfg.arena_margin == 10.0
    mpc = OrbitMPC(cfg)
    x_max = scene.arena[1]
    assert mpc.input_error(np.array([x_max + 5.0, 0.0, 2.0]), np.zeros(3), Q_REF) == ""
    assert "outside the box" in mpc.input_error(np.array([x_max + 11.0, 0.0, 2.0]),
                                                np.zeros(3), Q_REF)
    mpc.set_spheres(np.array([[0.0, 1e160, 2.0, 1.0]]))
    assert "outside the box" in mpc.input_error(np.zeros(3) + 2.0, np.zeros(3), Q_REF)
    mpc.set_spheres(np.array([[0.0, 0.0, 2.0, 1e6]]))
    assert "larger than the arena" in mpc.input_error(np.zeros(3) + 2.0, np.zeros(3), Q_REF)
    with pytest.raises(ValueError, match="arena"):
        MPCConfig(arena=(1.0, 0.0, 0.0, 1.0, 1.0))


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_a_solve_past_its_time_bound_falls_back(solver: str) -> None:
    """fatrop has no time option: its solve is abandoned (a timeout). IPOPT also stops on
    its own ``max_wall_time`` (a failure), whichever comes first."""
    mpc = OrbitMPC(MPCConfig(solver=solver, max_solve_s=1e-6))
    result = mpc.solve(np.array([0.0, 0.0, 2.0]), np.zeros(3), Q_REF)
    assert result.fallback == "hover" and not result.success
    if solver == "fatrop":
        assert (mpc.stats["timeouts"], mpc.stats["failures"]) == (1, 0)
    else:
        assert mpc.stats["timeouts"] + mpc.stats["failures"] == 1


def test_a_solve_is_abandoned_on_request() -> None:
    mpc = OrbitMPC(MPCConfig(max_solve_s=600.0))
    mpc.abandon = lambda: True
    result = mpc.solve(np.array([0.0, 0.0, 2.0]), np.zeros(3), Q_REF)
    assert result.fallback == "hover" and mpc.stats["timeouts"] == 1


def test_the_teacher_answers_a_state_far_outside_the_arena_with_the_fallback() -> None:
    teacher = MPCTeacher.for_scene(load_scene("paper"))
    state = dict(_start_state(), q=np.array([1e300, 0.0, 2.0]))
    action = teacher.act(GroundTruth(**state))
    np.testing.assert_array_equal(action, np.zeros(3))
    assert teacher.last.fallback == "hover" and teacher.mpc.stats["rejected"] == 1


# --- the sim records what it executed ---------------------------------------------------------


def test_the_env_reports_the_clamped_command_it_executed() -> None:
    env = OrbitEnv("paper")
    env.reset(seed=0)
    info = env.step(np.array([1e308, -math.inf, 0.5]))[4]
    env.close()
    np.testing.assert_array_equal(info["action"], [3.0, 0.0, 0.5])
    assert info["action_clamped"]


def test_the_sim_records_the_clamped_command_in_step_info(procs, ros) -> None:
    infos = record(ros, DiagnosticArray, "/orbit/step_info", TOPICS["step_info"].qos)
    cmd = ros.node.create_publisher(Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
    sim = procs.node("orbit_sim.node", "-p", "mode:=lockstep", "-p", "max_steps:=2",
                     "-p", "start:=0,0")
    assert ros.spin_until(lambda: len(infos) >= 1, START_TIMEOUT), procs.output(sim)
    twist = Twist()
    twist.linear.x, twist.linear.y, twist.linear.z = 1e308, -1e308, 0.5
    cmd.publish(twist)
    assert ros.spin_until(lambda: len(infos) >= 2, 30.0), procs.output(sim)
    step1 = codecs.decode_step_info(infos[1][1])
    assert (step1["step"], step1["action_clamped"]) == (1, True)
    assert (step1["action_x"], step1["action_y"], step1["action_z"]) == (3.0, -3.0, 0.5)
    cmd.publish(Twist())
    assert procs.wait(sim, 30)[0] == 0


# --- the teacher node on bad input ------------------------------------------------------------


def _start_state() -> dict:
    """The GroundTruth of step 0 of the paper scene (seed 0), as a dict."""
    env = OrbitEnv("paper")
    state = dataclasses.asdict(env.reset(seed=0)[1]["ground_truth"])
    env.close()
    return state


def _teacher_input_publishers(ros) -> dict:
    """The test node's publishers of the teacher's inputs, by contract role."""
    return {role: ros.node.create_publisher(TOPICS[role].msg_type, TOPICS[role].name,
                                            TOPICS[role].qos)
            for role in ("obstacles", "odom", "reference_path", "step_info")}


def _step(state: dict, ns: int, step: int) -> list[tuple[str, object]]:
    return [("odom", codecs.encode_odom(state["q"], state["yaw"], state["a_prev"], ns)),
            ("reference_path", codecs.encode_reference_path(state["q_ref"], ns)),
            ("step_info", codecs.encode_step_info({"episode": 0, "step": step}, ns))]


def test_a_teacher_fed_bad_steps_keeps_answering_and_stops_on_sigint(procs, ros) -> None:
    """0 or 5 reference poses, 8 spheres for 7, a 5000-digit step: dropped and counted; an
    odometry at 1e300: the fallback without a solve. Good steps are answered before and
    after, and SIGINT ends the node with its final zero."""
    state = _start_state()
    pubs = _teacher_input_publishers(ros)
    answers = record(ros, TwistStamped, "/teacher/cmd_vel", TOPICS["teacher_cmd_vel"].qos)
    cmds = record(ros, Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
    stats = record(ros, DiagnosticArray, "/teacher/stats", TOPICS["step_info"].qos)
    teacher = procs.node("orbit_mpc.node", "-p", "fly:=true")
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                          and ros.node.count_publishers("/teacher/stats") > 0,
                          START_TIMEOUT), procs.output(teacher)
    ros.spin_for(1.0)

    def send(msgs: list[tuple[str, object]]) -> None:
        for role, msg in msgs:
            pubs[role].publish(msg)

    n_spheres = len(state["spheres"])  # the paper scene: 6 boxes + the target = 7
    too_many = np.vstack([state["spheres"], [[20.0, 20.0, 2.0, 1.0]]])
    send([("obstacles", codecs.encode_obstacles(np.zeros((0, 7)), too_many, 0))])
    send([("obstacles", codecs.encode_obstacles(np.zeros((0, 7)), state["spheres"], 0))])
    send(_step(state, 0, 0))
    assert ros.spin_until(lambda: len(answers) >= 1, 15.0), procs.output(teacher)
    ns = STEP_NS
    for poses in (0, 5):
        bad = _step(state, ns, 1)
        bad[1] = ("reference_path", codecs.encode_reference_path(state["q_ref"][:poses], ns))
        send(bad)
    huge = _step(state, 2 * STEP_NS, 2)
    huge[2][1].status[0].values[0].value = "7" * 5000
    send(huge)
    far = dict(state, q=np.array([1e300, 0.0, 2.0]))
    send(_step(far, 3 * STEP_NS, 3))
    assert ros.spin_until(lambda: len(answers) >= 2, 15.0), procs.output(teacher)
    send(_step(state, 4 * STEP_NS, 4))
    assert ros.spin_until(lambda: len(answers) >= 3 and len(stats) >= 3, 15.0), \
        procs.output(teacher)
    assert [codecs.stamp_ns(m) for _, m in answers] == [0, 3 * STEP_NS, 4 * STEP_NS]
    far_stats, last_stats = stats_values(stats[1][1]), stats_values(stats[2][1])
    assert far_stats["fallback"] == "shifted" and far_stats["rejected"] == "1"
    assert last_stats["success"] == "true" and last_stats["failures"] == "0"
    # 0 and 5 poses, the 5000-digit step; the 8 spheres too unless the latched obstacles
    # that followed replaced them first
    assert int(last_stats["bad_msgs"]) >= 3
    assert len(cmds) == 3 and n_spheres == 7

    code, out = procs.stop(teacher, signal.SIGINT, ros, 15.0)
    assert code == 0, out
    assert "dropped a malformed" in out and "Traceback" not in out
    assert len(cmds) == 4 and is_zero(cmds[-1][1])


def test_a_teacher_solves_at_the_sims_step_period_and_says_what_it_waits_for(
        procs, ros) -> None:
    """A sim stepping every 0.25 s, the teacher's scene every 0.4 s: the teacher finds the
    episode's obstacles (stamped 3 steps before step 3) at the sim's period, read off the
    reference path, and warns about the two periods; while they are missing it says so."""
    state = _start_state()
    pubs = _teacher_input_publishers(ros)
    answers = record(ros, TwistStamped, "/teacher/cmd_vel", TOPICS["teacher_cmd_vel"].qos)
    teacher = procs.node("orbit_mpc.node")
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()),
                          START_TIMEOUT), procs.output(teacher)
    ros.spin_for(1.0)
    period = STEP_NS * 5 // 8
    ns = 3 * period
    step = [("odom", codecs.encode_odom(state["q"], state["yaw"], state["a_prev"], ns)),
            ("reference_path", codecs.encode_reference_path(state["q_ref"], ns, step_ns=period)),
            ("step_info", codecs.encode_step_info({"episode": 0, "step": 3}, ns))]
    for _ in range(2):  # the step, then (obstacles still missing) its re-publication
        for role, msg in step:
            pubs[role].publish(msg)
        ros.spin_for(1.5)
    assert not answers
    pubs["obstacles"].publish(codecs.encode_obstacles(np.zeros((0, 7)), state["spheres"], 0))
    assert ros.spin_until(lambda: answers, 15.0), procs.output(teacher)
    assert codecs.stamp_ns(answers[0][1]) == ns
    code, out = procs.stop(teacher, signal.SIGINT, ros, 15.0)
    assert code == 0, out
    assert "the sim steps every 0.25 s, the teacher's scene every 0.4 s" in out
    assert "for the obstacles of its episode, stamped 0.000 s" in out


def test_sigint_ends_a_teacher_in_the_middle_of_a_solve_that_never_ends(procs, ros) -> None:
    """An arena box so large that an odometry at 1e160 passes the input check: fatrop then
    runs for minutes (beyond ``max_solve_s`` = 600 s). SIGINT abandons the solve; the node
    exits 0 with its final zero."""
    state = _start_state()
    pubs = _teacher_input_publishers(ros)
    cmds = record(ros, Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
    huge = "-1.0e+200"
    teacher = procs.node("orbit_mpc.node", "-p", "fly:=true", "-p", "max_solve_s:=600.0",
                         "-p", f"arena:=[{huge},1.0e+200,{huge},1.0e+200,1.0e+200]")
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()),
                          START_TIMEOUT), procs.output(teacher)
    ros.spin_for(1.0)
    far = dict(state, q=np.array([1e160, 0.0, 2.0]))
    msgs = [("obstacles", codecs.encode_obstacles(np.zeros((0, 7)), state["spheres"], 0)),
            *_step(far, 0, 0)]
    for role, msg in msgs:
        pubs[role].publish(msg)
    ros.spin_for(2.0)
    assert cmds == [], "the solve from 1e160 returned: it cannot test a solve that hangs"
    code, out = procs.stop(teacher, signal.SIGINT, ros, 15.0)
    assert code == 0, out
    assert "solve abandoned on request" in out
    assert len(cmds) == 2 and is_zero(cmds[0][1]) and is_zero(cmds[1][1])


# --- a lost command is answered again ---------------------------------------------------------


def test_the_policy_answers_an_image_published_again_unless_it_crossed_the_first(
        procs, ros, tmp_path: Path) -> None:
    checkpoint = make_checkpoint(tmp_path / "random.safetensors")
    pub = ros.node.create_publisher(Image, "/camera/image_raw", TOPICS["image"].qos)
    cmds = record(ros, Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
    stats = record(ros, DiagnosticArray, "/policy/stats", TOPICS["step_info"].qos)
    node = procs.node("orbit_policy.node", "-p", f"checkpoint:={checkpoint}",
                      "-p", "failsafe_periods:=1000.0",  # no zero command between the images
                      "-p", "cmd_vel_topic:=/cmd_vel")
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and
                          ros.node.count_publishers("/policy/stats") > 0, START_TIMEOUT), \
        procs.output(node)
    ros.spin_for(0.5)
    msg = image(STEP_NS, np.random.default_rng(3))
    republish_twice(ros, lambda: pub.publish(msg), cmds, lambda: procs.output(node))
    assert len(cmds) == 2 and len(stats) == 1, "published again: answered without inference"
    np.testing.assert_array_equal(codecs.decode_twist(cmds[0][1]), codecs.decode_twist(cmds[1][1]))
    assert not is_zero(cmds[0][1])
    assert procs.stop(node, signal.SIGINT, ros, 15.0)[0] == 0


def test_the_trainer_answers_an_image_published_again_unless_it_crossed_the_first(
        procs, ros, tmp_path: Path) -> None:
    """The re-sent answer equals the first: the exploration noise of a second act would not."""
    pubs = {role: ros.node.create_publisher(TOPICS[role].msg_type, TOPICS[role].name,
                                            TOPICS[role].qos) for role in ("step_info", "image")}
    cmds = record(ros, Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
    node = procs.node("orbit_trainer.node", "-p", f"out:={tmp_path / 'run'}",
                      "-p", "wait_for_teacher:=false", "-p", "baseline:=true")
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                          and ros.node.count_publishers("/cmd_vel") > 0, START_TIMEOUT), \
        procs.output(node)
    ros.spin_for(0.5)
    pubs["step_info"].publish(codecs.encode_step_info({"episode": 0, "step": 0}, STEP_NS))
    msg = image(STEP_NS, np.random.default_rng(4))
    republish_twice(ros, lambda: pubs["image"].publish(msg), cmds, lambda: procs.output(node))
    assert len(cmds) == 2 and not is_zero(cmds[0][1])
    np.testing.assert_array_equal(codecs.decode_twist(cmds[0][1]), codecs.decode_twist(cmds[1][1]))
    assert procs.stop(node, signal.SIGINT, ros, 15.0)[0] == 0


FLOOD_STEPS = 60


def test_a_nan_flood_on_cmd_vel_does_not_stall_the_lockstep_teacher_graph(
        tmp_path: Path, procs, ros, ros_domain: int) -> None:
    """Issue 13: NaN Twists flooding /cmd_vel while sim + flying teacher run in lockstep.
    The sim drops them (counted); a command lost in the flood is recovered by the sim's
    re-publication, which the teacher answers again on /cmd_vel: every step completes. The
    sim starts once the test's image subscription (so, about then, its flood) has matched."""
    summary = tmp_path / "summary.json"
    flood = ros.node.create_publisher(Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
    record(ros, Image, TOPICS["image"].absolute, TOPICS["image"].qos)
    nan = Twist()
    nan.linear.x = nan.linear.y = nan.linear.z = math.nan
    proc = launch(procs, ros_domain, "teacher", "--set", "sim.mode=lockstep",
                  "--set", "sim.start=0,0", "--set", "sim.lockstep_resend=0.5",
                  "--set", "sim.wait_for_subscribers=1", "--set", "sim.lockstep_settle=1.0",
                  "--steps", str(FLOOD_STEPS), "--summary", str(summary))
    deadline = time.monotonic() + START_TIMEOUT + 60.0
    sent = 0
    while proc.poll() is None and time.monotonic() < deadline:
        for _ in range(20):
            flood.publish(nan)
        sent += 20
        ros.spin_for(0.005)
    code, out = procs.wait(proc, 10.0)
    assert code == 0, out
    run = json.loads(summary.read_text())
    assert run["steps"] == FLOOD_STEPS, out
    assert 0 < run["bad_cmds"] <= sent, out


# --- the player on a chunk that turns out corrupt ---------------------------------------------


def test_the_player_ends_on_a_corrupt_chunk_with_the_error_not_a_traceback(
        tmp_path: Path, procs) -> None:
    from mcap.reader import make_reader

    from tests.test_bag import write_bag

    path = tmp_path / "rec.mcap"
    write_bag(path, steps=20, chunk_size=8 * 1024)
    with path.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    third = chunks[2]
    data = bytearray(path.read_bytes())
    data[third.chunk_start_offset + third.chunk_length - 20] ^= 0xFF  # its compressed payload
    path.write_bytes(bytes(data))
    player = procs.node("orbit_msgs_py.player", "-p", f"path:={path}", "-p", "rate:=0.0",
                        "-p", "wait_timeout:=0.5", "-p", "settle:=0.0")
    code, out = procs.wait(player, START_TIMEOUT)
    assert code == 1, out
    assert "stopped after" in out and "Traceback" not in out


# --- nodes end with their launcher ------------------------------------------------------------


def test_the_nodes_die_with_a_sigkilled_launcher(procs, ros, ros_domain: int) -> None:
    proc = launch(procs, ros_domain, "teacher")
    assert ros.spin_until(lambda: ros.node.count_publishers("/teacher/cmd_vel") > 0 and
                          ros.node.count_publishers("/orbit/step_info") > 0, START_TIMEOUT), \
        procs.output(proc)
    assert len(procs.leftovers()) == 3  # the launcher, the sim, the teacher
    proc.send_signal(signal.SIGKILL)
    proc.wait(5.0)
    deadline = time.monotonic() + 20.0
    while procs.leftovers() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert procs.leftovers() == [], "a node outlived its launcher"

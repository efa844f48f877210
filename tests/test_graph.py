"""The ROS 2 node graph: real node processes over Fast DDS on loopback, started as the
launcher starts them. Each test has its own domain id (see conftest) and bounded waits."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.node import NodeNameNonExistentError
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from orbit_cli.launch import (
    LaunchError,
    NodeSpec,
    apply_overrides,
    load_profile,
    profile_names,
    publishes_command,
    set_start_barrier,
)
from orbit_mpc.teacher import MPCTeacher
from orbit_msgs_py import codecs
from orbit_msgs_py.bag import BagReader
from orbit_msgs_py.contract import STEP_NS, TOPICS
from orbit_msgs_py.runtime import STATS_QOS, stats_values
from orbit_msgs_py.validate import MessageError
from orbit_policy.checkpoint import save_policy
from orbit_policy.config import PolicyConfig
from orbit_policy.controller import DEFAULT_CHECKPOINT, PolicyController
from orbit_policy.nets import Actor
from orbit_policy.shot import ShotCommand, wrap_angle
from orbit_sim.env import OrbitEnv
from orbit_sim.metrics import EpisodeMetrics
from orbit_sim.scene import load_scene
from tests.conftest import short_scene_file

START_TIMEOUT = 90.0
"""Generous bound for a node process to come up (imports torch/pybullet/casadi)."""
RUN_TIMEOUT = 120.0
POLICY_ONLY_TOPICS = {"/camera/image_raw", "/clock", "/parameter_events"}


LAG = ("image", "shot_lag")


def make_checkpoint(path: Path, recurrent: str = "none", inputs: tuple[str, ...] = ("image",),
                    scene: dict | None = None) -> Path:
    """A policy file with freshly initialised (random) weights."""
    torch.manual_seed(0)
    cfg = PolicyConfig(recurrent=recurrent, inputs=inputs)
    save_policy(path, Actor(cfg), cfg, scene=scene or {"name": "test"})
    return path


@pytest.fixture
def checkpoint(tmp_path: Path) -> Path:
    return make_checkpoint(tmp_path / "random.safetensors")


def launch(procs, domain: int, profile: str, *args: str) -> subprocess.Popen[str]:
    """``orbit launch PROFILE`` (no status line: the output goes to a file), through
    ``python -m orbit_cli.launch`` to skip the other subcommands' imports."""
    return procs.start("-m", "orbit_cli.launch", profile, "--no-status",
                       "--domain-id", str(domain), *args)


def is_zero(msg: Twist) -> bool:
    return all(v == 0.0 for v in (msg.linear.x, msg.linear.y, msg.linear.z,
                                  msg.angular.x, msg.angular.y, msg.angular.z))


def record(ros, msg_type: type, topic: str, qos) -> list[tuple[float, object]]:
    """Subscribe the test node to ``topic``; the list fills with (arrival time, message)."""
    out: list[tuple[float, object]] = []
    ros.node.create_subscription(msg_type, topic, lambda m: out.append((time.monotonic(), m)),
                                 qos)
    return out


def observed_start(ros, profile: str) -> list[str]:
    """Subscribe this test node to the sim's image and return the ``orbit launch`` arguments
    that make the sim's start-up barrier count it beside the profile's own image subscribers.
    The test's other subscriptions belong to the same participant and are discovered with it,
    so (after ``lockstep_settle``) they see the run from its first step on a loaded machine too,
    where a late discovery can otherwise miss a whole short lockstep run."""
    record(ros, Image, TOPICS["image"].absolute, TOPICS["image"].qos)
    spec = load_profile(profile)
    set_start_barrier(spec)
    count = spec.node("sim").params["wait_for_subscribers"] + 1
    return ["--set", f"sim.wait_for_subscribers={count}"]


def republish_twice(ros, publish: Callable[[], None], cmds: list,
                    output: Callable[[], str]) -> None:
    """Publish a step (``publish()``) and wait for its answer on ``cmds``; publish it again:
    the answer was acknowledged, so this re-publication is taken for one that crossed it and
    gets nothing; publish it a third time: the sim evidently did not take the answer, which
    is re-sent. ``output()``: the responder's output, for a failure message."""
    publish()
    assert ros.spin_until(lambda: len(cmds) >= 1, 15.0), output()
    publish()
    ros.spin_for(1.0)
    assert len(cmds) == 1, "a copy of an acknowledged answer at its first re-publication"
    publish()
    assert ros.spin_until(lambda: len(cmds) >= 2, 15.0), output()
    ros.spin_for(0.3)


def image(ns: int, rng: np.random.Generator) -> Image:
    return codecs.encode_image(rng.integers(0, 256, (84, 84, 3), dtype=np.uint8), ns)


# --- controller and launcher (no ROS graph) --------------------------------------------------


def test_policy_controller_keeps_and_resets_recurrent_state(tmp_path: Path) -> None:
    ctrl = PolicyController.from_checkpoint(make_checkpoint(tmp_path / "gru.st", "gru"))
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (3, 84, 84, 3), dtype=np.uint8)
    first = [ctrl.act({"image": f}) for f in frames]
    again = [ctrl.act({"image": f}) for f in frames]
    ctrl.reset()
    fresh = [ctrl.act({"image": f}) for f in frames]
    assert all(a.shape == (3,) and a.dtype == np.float64 for a in first)
    assert not np.allclose(first[0], again[0])  # the hidden state carried over
    np.testing.assert_allclose(first, fresh, rtol=1e-6)  # reset cleared it
    view = frames[0].copy()
    view.flags.writeable = False  # decode_image hands out read-only views
    assert ctrl.act({"image": view}).shape == (3,)
    with pytest.raises(ValueError, match="84, 84, 3"):
        ctrl.act({"image": np.zeros((84, 84, 3), np.float32)})


def test_policy_controller_missing_checkpoint_names_orbit_train(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope"):
        PolicyController.from_checkpoint(tmp_path / "nope.safetensors")
    if not DEFAULT_CHECKPOINT.exists():
        with pytest.raises(FileNotFoundError, match="orbit train"):
            PolicyController.from_checkpoint(None)


def test_a_policy_flies_only_where_its_profile_says_so() -> None:
    """The policy node's default topic is the shield's input: a profile that sets no
    ``cmd_vel_topic`` does not fly it (the sim need not wait for its command)."""
    mavros = load_profile("fly-mavros").node("policy")
    assert mavros.params["cmd_vel_topic"] == "cmd_vel" and publishes_command(mavros)
    bare = NodeSpec("policy", mavros.module, {"checkpoint": ""})
    assert not publishes_command(bare)


def test_profiles_and_overrides() -> None:
    assert {"teacher", "fly", "fly-compare", "train"} <= set(profile_names())
    fly = load_profile("fly")
    apply_overrides(fly, ["sim.start=0,0", "sim.seed=3", "policy.checkpoint=x.st"], steps=5,
                    summary="s.json")
    sim = fly.node("sim").params
    assert (sim["start"], sim["seed"], sim["max_steps"]) == ("0,0", 3, 5)
    assert Path(sim["summary_path"]).is_absolute()
    assert load_profile("fly-compare").node("teacher").params["fly"] is False
    assert load_profile("teacher").node("teacher").params["fly"] is True
    for bad in (["nosuch.x=1"], ["sim=1"], ["sim.x="]):
        with pytest.raises(LaunchError):
            apply_overrides(load_profile("fly"), bad)
    with pytest.raises(LaunchError, match="no profile"):
        load_profile("nope")


def test_the_containers_sim_waits_for_the_shield_in_the_other_container() -> None:
    """docker/sim-teacher.yaml launches no flier (the shield runs in the onboard container), so
    the barrier must not leave wait_for_command to the launcher, which would set it false."""
    profile = load_profile(str(Path(__file__).parents[1] / "docker" / "sim-teacher.yaml"))
    set_start_barrier(profile)
    sim = profile.node("sim").params
    assert (sim["wait_for_subscribers"], sim["wait_for_command"]) == (1, True)
    assert not any(publishes_command(spec) for spec in profile.nodes)


SLOW_STOP = """\
import os, signal, time
from pathlib import Path
stop = []
signal.signal(signal.SIGINT, lambda *_: stop.append(1))
signal.signal(signal.SIGTERM, lambda *_: os._exit(143))  # the nodes' second signal
Path(os.environ["SLOW_STOP_DIR"], "ready").touch()
while not stop:
    time.sleep(0.01)
time.sleep(1.0)  # a checkpoint being written
Path(os.environ["SLOW_STOP_DIR"], "saved").touch()
"""


@pytest.mark.parametrize("own_timeout", [True, False])
def test_the_launcher_gives_a_slow_shutdown_its_modules_stop_timeout(
        tmp_path: Path, monkeypatch, own_timeout: bool) -> None:
    """A node that needs 1 s after SIGINT (the trainer's shutdown checkpoint) finishes when its
    module has a stop timeout of its own, and is cut off by SIGTERM after the default one."""
    from orbit_cli import launch as launcher

    (tmp_path / "slow_stop.py").write_text(SLOW_STOP)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.setenv("SLOW_STOP_DIR", str(tmp_path))
    monkeypatch.setattr(launcher, "STOP_TIMEOUT_S", 0.2)
    monkeypatch.setattr(launcher, "STOP_TIMEOUTS_S", {"slow_stop": 10.0} if own_timeout else {})
    graph = launcher.Graph(launcher.Profile("t", "", "node", [NodeSpec("node", "slow_stop")]),
                           domain_id=0)
    graph.start()
    deadline = time.monotonic() + 30.0
    while not (tmp_path / "ready").exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    codes = graph.stop()
    assert codes == {"node": 0 if own_timeout else 143}
    assert (tmp_path / "saved").exists() == own_timeout


def test_the_trainer_has_a_longer_stop_timeout() -> None:
    from orbit_cli.launch import STOP_TIMEOUT_S, STOP_TIMEOUTS_S, TRAINER_MODULE

    assert STOP_TIMEOUTS_S[TRAINER_MODULE] > STOP_TIMEOUT_S


def test_orbit_cli_wires_launch_and_bench_graph() -> None:
    from orbit_cli.main import build_parser, cmd_launch

    args = build_parser().parse_args(["launch", "fly", "--steps", "3", "--set", "sim.seed=1"])
    assert args.func is cmd_launch and args.steps == 3 and args.set == ["sim.seed=1"]
    assert build_parser().parse_args(["bench", "graph"]).what == "graph"


def test_policy_node_imports_nothing_of_the_workstation() -> None:
    forbidden = ("pybullet", "casadi", "orbit_sim", "orbit_trainer", "orbit_mpc", "gymnasium")
    code = ("import sys, orbit_policy.node; "
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {forbidden!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=RUN_TIMEOUT, cwd=Path(__file__).parents[1], check=True)
    assert out.stdout.strip() == "[]"


# --- graphs ----------------------------------------------------------------------------------


def test_teacher_profile_lockstep_flies_like_in_process(tmp_path: Path, procs,
                                                        ros_domain: int) -> None:
    summary = tmp_path / "summary.json"
    proc = launch(procs, ros_domain, "teacher", "--set", "sim.mode=lockstep",
                  "--set", "sim.start=0,0", "--steps", "100", "--summary", str(summary))
    code, out = procs.wait(proc, RUN_TIMEOUT)
    assert code == 0, out
    run = json.loads(summary.read_text())
    assert run["steps"] == 100 and run["bad_cmds"] == 0 and len(run["episodes"]) == 1
    graph = run["episodes"][0]

    env = OrbitEnv("paper")
    teacher = MPCTeacher.for_scene(env.scene)
    _, info = env.reset(seed=0, options={"start": (0.0, 0.0)})
    metrics = EpisodeMetrics(env.scene)
    metrics.add(info)
    for _ in range(100):
        _, _, terminated, truncated, info = env.step(teacher.act(info["ground_truth"]))
        metrics.add(info)
        if terminated or truncated:
            break
    env.close()
    np.testing.assert_allclose(graph["positions"], np.array(metrics.positions), atol=1e-6)
    for key, value in metrics.summary().items():
        assert graph[key] == pytest.approx(value, rel=1e-6, abs=1e-9), key
    assert graph["truncated"] and graph["collisions"] == 0
    assert graph["visible_share"] > 0.8 and graph["radius_rmse_m"] < 1.0  # it flies the orbit


def test_fly_profile_policy_sees_only_the_image(tmp_path: Path, procs, ros, ros_domain: int,
                                                checkpoint: Path) -> None:
    cmds = record(ros, Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
    summary = tmp_path / "summary.json"
    # The settle time before step 0 leaves this observer time to discover the policy node
    # even on a loaded machine (a lockstep run of 150 steps may take only a second or two).
    proc = launch(procs, ros_domain, "fly", "--set", f"policy.checkpoint={checkpoint}",
                  "--set", "sim.mode=lockstep", "--set", "sim.lockstep_settle=6.0",
                  "--steps", "150", "--summary", str(summary))
    topics: dict[str, list[str]] = {}

    def watch_policy() -> bool:
        """Collect the policy node's subscriptions from the graph until the run ends."""
        with contextlib.suppress(NodeNameNonExistentError):
            if ("orbit_policy", "/") in ros.node.get_node_names_and_namespaces():
                topics.update(ros.node.get_subscriber_names_and_types_by_node("orbit_policy",
                                                                              "/"))
        return proc.poll() is not None

    assert ros.spin_until(watch_policy, RUN_TIMEOUT + START_TIMEOUT)
    code, out = procs.wait(proc, 10)
    assert code == 0, out
    assert topics.get("/camera/image_raw") == ["sensor_msgs/msg/Image"], topics
    assert set(topics) <= POLICY_ONLY_TOPICS, topics
    run = json.loads(summary.read_text())
    assert run["steps"] == 150 and run["bad_cmds"] == 0
    moving = [m for _, m in cmds if not is_zero(m)]
    assert len(moving) >= 100, f"only {len(moving)} policy commands seen"
    assert all(math.isfinite(m.linear.x) for m in moving)


INPUT_TOPICS = {
    ("image",): {"/camera/image_raw"},
    ("image", "shot"): {"/camera/image_raw", "/orbit/shot"},
    ("image", "shot_lag", "altitude"): {"/camera/image_raw", "/odom", "/orbit/step_info"},
    ("image", "velocity", "heading"): {"/camera/image_raw", "/odom"},
}
"""What a policy node of these inputs must subscribe to (beside /clock, /parameter_events)."""


@pytest.mark.parametrize("inputs", INPUT_TOPICS, ids=["+".join(k) for k in INPUT_TOPICS])
def test_the_policy_node_subscribes_to_exactly_its_inputs_topics(tmp_path: Path, procs, ros,
                                                                 inputs: tuple[str, ...]) -> None:
    checkpoint = make_checkpoint(tmp_path / "p.safetensors", inputs=inputs,
                                 scene=load_scene("paper").to_dict())
    node = procs.node("orbit_policy.node", "-p", f"checkpoint:={checkpoint}")
    topics: dict[str, list[str]] = {}

    def subscribed() -> bool:
        with contextlib.suppress(NodeNameNonExistentError):
            if ("orbit_policy", "/") in ros.node.get_node_names_and_namespaces():
                topics.update(ros.node.get_subscriber_names_and_types_by_node("orbit_policy",
                                                                              "/"))
        return "/camera/image_raw" in topics  # the image is subscribed last

    assert ros.spin_until(subscribed, START_TIMEOUT), procs.output(node)
    assert set(topics) - {"/clock", "/parameter_events"} == INPUT_TOPICS[inputs], topics
    published = dict(ros.node.get_publisher_names_and_types_by_node("orbit_policy", "/"))
    assert "/policy/cmd_vel" in published and "/cmd_vel" not in published  # the shield's input
    code, out = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, out


def test_a_changed_shot_command_reaches_sim_teacher_and_policy(tmp_path: Path, procs, ros,
                                                                ros_domain: int) -> None:
    """Mid-run, a new /orbit/shot: the sim's step info shows the new shot and counts it, the
    reference path the teacher solves on moves to the new radius and altitude (and the teacher
    keeps solving), and a policy with the shot input sees it in its observation, its own
    shot-lag estimate restarting with the sim's at every stamp; an invalid command is dropped
    and counted."""
    checkpoint = make_checkpoint(tmp_path / "shot.safetensors",
                                 inputs=("image", "shot", "shot_lag"),
                                 scene=load_scene("paper").to_dict())
    infos = record(ros, DiagnosticArray, "/orbit/step_info", TOPICS["step_info"].qos)
    paths = record(ros, TOPICS["reference_path"].msg_type, "/orbit/reference_path",
                   TOPICS["reference_path"].qos)
    stats = record(ros, DiagnosticArray, "/policy/stats", STATS_QOS)
    teacher = record(ros, DiagnosticArray, "/teacher/stats", STATS_QOS)
    shot_pub = ros.node.create_publisher(DiagnosticArray, TOPICS["shot_command"].name,
                                         TOPICS["shot_command"].qos)
    summary = tmp_path / "summary.json"
    proc = launch(procs, ros_domain, "fly-compare", "--set", f"policy.checkpoint={checkpoint}",
                  "--set", "sim.mode=lockstep", "--set", "sim.lockstep_settle=2.0",
                  *observed_start(ros, "fly-compare"), "--set", "sim.start=0,0",
                  "--steps", "140", "--summary", str(summary))
    assert ros.spin_until(lambda: len(infos) >= 15 or proc.poll() is not None,
                          RUN_TIMEOUT + START_TIMEOUT)
    shot_pub.publish(codecs.encode_shot_command(ShotCommand(-6.0, 3.5, 9.0)))  # v^2/r > a_max
    ros.spin_for(0.05)
    shot_pub.publish(codecs.encode_shot_command(ShotCommand(5.0, 3.0, 1.5)))  # cw, r 5, higher
    assert ros.spin_until(lambda: proc.poll() is not None, RUN_TIMEOUT)
    ros.spin_for(0.5)
    code, out = procs.wait(proc, 10)
    assert code == 0, out
    assert "shot command dropped" in out and "new shot at step" in out, out
    assert json.loads(summary.read_text())["rejected_shots"] == 1
    steps = sorted((codecs.stamp_ns(m), codecs.decode_step_info(m)) for _, m in infos)
    radii = [i["shot_radius"] for _, i in steps]
    assert radii[0] == -6.0 and radii[-1] == 5.0, radii
    changed = next(ns for ns, i in steps if i["shot_radius"] == 5.0)
    assert all(i["shot_count"] == (2 if ns >= changed else 1) for ns, i in steps
               if i["episode"] == 0)  # each episode counts its own shots
    assert steps[-1][1]["shot_altitude"] == 3.0 and steps[-1][1]["shot_speed"] == 1.5
    center = np.array(load_scene("paper").orbit_center)

    def radius(ns: int) -> tuple[float, float]:
        poses = codecs.decode_reference_path(next(m for _, m in paths
                                                  if codecs.stamp_ns(m) == ns)).positions
        return float(np.linalg.norm(poses[:, :2] - center, axis=1).mean()), float(poses[0, 2])

    last = max(ns for ns, _ in steps)
    assert radius(steps[0][0]) == pytest.approx((6.0, 2.5), abs=1e-6)
    assert radius(last) == pytest.approx((5.0, 3.0), abs=1e-6)
    assert max(codecs.stamp_ns(m) for _, m in teacher) >= changed  # it solved the new shot
    seen = {codecs.stamp_ns(m): stats_values(m) for _, m in stats}
    assert float(seen[last]["shot_radius"]) == 5.0 and float(seen[last]["shot_speed"]) == 1.5
    assert float(seen[min(seen)]["shot_radius"]) == -6.0
    sim = dict(steps)
    both = sorted(set(sim) & set(seen))
    assert changed in both and len(both) >= 100
    for ns in both:  # the stats print 6 significant digits
        assert float(seen[ns]["shot_lag"]) == pytest.approx(sim[ns]["shot_lag"], rel=1e-5,
                                                            abs=1e-6), ns


def test_orbit_shot_publishes_a_latched_command_and_exits(procs, ros, ros_domain: int) -> None:
    got = record(ros, DiagnosticArray, TOPICS["shot_command"].name, TOPICS["shot_command"].qos)
    proc = procs.start("-m", "orbit_cli.main", "shot", "--radius", "5", "--altitude", "3",
                       "--speed", "1.5", "--direction", "ccw", "--domain-id", str(ros_domain))
    assert ros.spin_until(lambda: proc.poll() is not None and bool(got), START_TIMEOUT), \
        procs.output(proc)
    code, out = procs.wait(proc, 5)
    assert code == 0, out
    assert codecs.decode_shot_command(got[0][1]) == ShotCommand(-5.0, 3.0, 1.5)
    line = json.loads(out.strip().splitlines()[-1])
    assert line["radius"] == -5.0 and line["subscribers"] >= 1
    bad = procs.start("-m", "orbit_cli.main", "shot", "--radius", "5", "--altitude", "3")
    code, out = procs.wait(bad, START_TIMEOUT)
    assert code == 2 and "--speed required" in out, out


def test_orbit_shot_commands_a_namespaced_graph(procs, ros, ros_domain: int) -> None:
    got = record(ros, DiagnosticArray, "/drone1/orbit/shot", TOPICS["shot_command"].qos)
    root = record(ros, DiagnosticArray, "/orbit/shot", TOPICS["shot_command"].qos)
    proc = procs.start("-m", "orbit_cli.main", "shot", "--radius", "4", "--altitude", "3",
                       "--speed", "1.0", "--namespace", "/drone1", "--domain-id",
                       str(ros_domain))
    assert ros.spin_until(lambda: proc.poll() is not None and bool(got), START_TIMEOUT), \
        procs.output(proc)
    code, out = procs.wait(proc, 5)
    line = json.loads(out.strip().splitlines()[-1])
    assert code == 0 and line["topic"] == "/drone1/orbit/shot" and line["acknowledged"], out
    assert not root


def test_orbit_shot_succeeds_only_when_its_command_was_acknowledged() -> None:
    from orbit_cli.shot import outcome

    assert outcome(1, True) == (0, None)
    assert outcome(0, False)[0] == 1
    code, why = outcome(2, False)
    assert code == 1 and "did not acknowledge" in why


def test_a_shot_lag_policy_node_finds_the_sims_lag_from_odom_and_the_shot_clock(
        tmp_path: Path, procs, ros, ros_domain: int) -> None:
    """The node's own estimate (heading of /odom, shots starting at step 0 of the step info)
    equals the sim's onboard estimate at every stamp, across episodes."""
    scene = short_scene_file(tmp_path, 15)
    checkpoint = make_checkpoint(tmp_path / "lag.safetensors", inputs=LAG,
                                 scene=load_scene(str(scene)).to_dict())
    infos = record(ros, DiagnosticArray, "/orbit/step_info", TOPICS["step_info"].qos)
    stats = record(ros, DiagnosticArray, "/policy/stats", STATS_QOS)
    proc = launch(procs, ros_domain, "fly", "--set", f"policy.checkpoint={checkpoint}",
                  "--set", f"sim.scene={scene}", "--set", "sim.mode=lockstep",
                  "--set", "sim.lockstep_settle=2.0", *observed_start(ros, "fly"),
                  "--steps", "60")
    assert ros.spin_until(lambda: proc.poll() is not None, RUN_TIMEOUT + START_TIMEOUT)
    ros.spin_for(0.5)
    code, out = procs.wait(proc, 10)
    assert code == 0, out
    assert "shots start at step_info" in out, out
    sim = {codecs.stamp_ns(m): codecs.decode_step_info(m) for _, m in infos}
    node = {codecs.stamp_ns(m): stats_values(m) for _, m in stats}
    both = sorted(set(sim) & set(node))
    assert len(both) >= 55, out  # the stats of the last steps may still be in flight
    for ns in both:
        # the stats print 6 significant digits
        assert float(node[ns]["shot_lag"]) == pytest.approx(sim[ns]["shot_lag"], rel=1e-5, abs=1e-6)
    assert sum(sim[ns]["step"] == 0 for ns in both) >= 2  # shots restarted with the episodes
    assert max(abs(i["shot_lag"]) for i in sim.values()) > 0.1


def test_a_drone_side_shot_starts_at_the_first_image_and_again_after_the_failsafe(
        tmp_path: Path, procs, ros) -> None:
    """shot_start first_image: the lag is omega t minus the /odom heading turned since the
    first image, whichever of image and odometry comes first; a gap restarts the shot."""
    checkpoint = make_checkpoint(tmp_path / "lag.safetensors", inputs=LAG)
    period, omega, turn = 0.2, 0.5, 0.1
    node = procs.node("orbit_policy.node", "-p", f"checkpoint:={checkpoint}",
                      "-p", "shot_start:=first_image", "-p", f"shot_omega:={omega}",
                      "-p", f"frame_period:={period}")
    pubs = {role: ros.node.create_publisher(TOPICS[role].msg_type, TOPICS[role].name,
                                            TOPICS[role].qos) for role in ("image", "odom")}
    stats = record(ros, DiagnosticArray, "/policy/stats", STATS_QOS)
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                          and ros.node.count_publishers("/policy/stats") > 0, START_TIMEOUT), \
        procs.output(node)
    ros.spin_for(0.5)
    rng = np.random.default_rng(0)

    def shot(first: int, n: int) -> None:
        for k in range(first, first + n):
            ns = k * STEP_NS
            msgs = [("odom", codecs.encode_odom(np.zeros(3), wrap_angle(3.0 + turn * k),
                                                np.zeros(3), ns)), ("image", image(ns, rng))]
            for role, msg in msgs[::1 if k % 2 else -1]:  # either order
                pubs[role].publish(msg)
            ros.spin_for(period / 2)

    shot(10, 8)
    ros.spin_for(6 * period)  # the failsafe: the next image starts a new shot
    shot(30, 5)
    ros.spin_for(0.5)
    lags = {codecs.stamp_ns(m) // STEP_NS: float(stats_values(m)["shot_lag"]) for _, m in stats}
    assert sorted(lags) == [*range(10, 18), *range(30, 35)], procs.output(node)
    for k, lag in lags.items():
        since = k - (10 if k < 30 else 30)
        want = wrap_angle((omega * STEP_NS * 1e-9 - turn) * since)
        assert lag == pytest.approx(want, abs=1e-5), k
    code, out = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, out


def test_realtime_fly_with_record_starts_when_policy_and_recorder_are_ready(
        tmp_path: Path, procs, ros_domain: int, checkpoint: Path) -> None:
    """The launcher makes the realtime sim wait for the policy and the recorder (two image
    subscribers): the policy answers from step 0 on, and the bag holds step 0."""
    bag, summary = tmp_path / "fly.mcap", tmp_path / "summary.json"
    proc = launch(procs, ros_domain, "fly", "--set", f"policy.checkpoint={checkpoint}",
                  "--set", "sim.start=0,0", "--steps", "10", "--summary", str(summary),
                  "--record", str(bag))
    code, out = procs.wait(proc, RUN_TIMEOUT + START_TIMEOUT)
    assert code == 0, out
    assert "2 image subscriber(s) after" in out and "starting anyway" not in out, out
    assert "not every reliable subscriber acknowledged" not in out, out  # 100 ms heartbeats
    run = json.loads(summary.read_text())
    assert run["steps"] == 10 and run["stale_steps"] == 0, run  # no hover: step 0 answered
    with BagReader(bag) as reader:
        infos = [codecs.decode_step_info(m.message) for m in
                 reader.messages(topics=["/orbit/step_info"])]
    assert (infos[0]["episode"], infos[0]["step"]) == (0, 0), infos[:3]
    assert [i["step"] for i in infos] == list(range(len(infos))) and len(infos) >= 10


def test_policy_failsafe_then_sigint_shutdown(procs, ros, checkpoint: Path) -> None:
    """Stale images: zero Twist within ~3 periods, resume on new ones; SIGINT: exit 0 after
    a final zero Twist."""
    period = 0.2
    node = procs.node("orbit_policy.node", "-p", f"checkpoint:={checkpoint}",
                      "-p", f"frame_period:={period}", "-p", "cmd_vel_topic:=/cmd_vel")
    pub = ros.node.create_publisher(Image, "/camera/image_raw", TOPICS["image"].qos)
    cmds = record(ros, Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and
                          ros.node.count_publishers("/cmd_vel") > 0, START_TIMEOUT), \
        procs.output(node)
    ros.spin_for(0.5)
    rng = np.random.default_rng(0)
    k = 0

    def feed(seconds: float) -> float:
        nonlocal k
        end = time.monotonic() + seconds
        last = 0.0
        while time.monotonic() < end:
            k += 1
            pub.publish(image(k * STEP_NS, rng))
            last = time.monotonic()
            ros.spin_for(period)
        return last

    last_image = feed(2.0)
    assert sum(not is_zero(m) for _, m in cmds) >= 5, procs.output(node)
    ros.spin_for(6 * period)
    zeros = [t for t, m in cmds if t > last_image and is_zero(m)]
    assert zeros, procs.output(node)
    assert 3 * period <= zeros[0] - last_image <= 3 * period + 0.5
    assert len(zeros) >= 2  # keeps commanding zero while the images stay away
    assert not [m for t, m in cmds if t > zeros[0] and not is_zero(m)]
    feed(1.0)
    assert any(t > zeros[-1] and not is_zero(m) for t, m in cmds)

    stop = time.monotonic()
    code, out = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, out
    assert any(t > stop and is_zero(m) for t, m in cmds), "no final zero Twist"
    assert "commanding zero velocity" in out and "resuming control" in out


def _bad_images() -> list[Image]:
    good = image(STEP_NS, np.random.default_rng(1))
    out = []
    for field, value in (("encoding", "bgr8"), ("encoding", "mono8"), ("width", 83),
                         ("height", 0), ("step", 100), ("width", 1_000_000)):
        msg = image(STEP_NS, np.random.default_rng(1))
        setattr(msg, field, value)
        out.append(msg)
    short = image(STEP_NS, np.random.default_rng(1))
    short.data = good.data[:-3]
    frame = image(STEP_NS, np.random.default_rng(1))
    frame.header.frame_id = "odom"
    tiny = codecs.encode_image(np.zeros((1, 1, 3), np.uint8), STEP_NS)
    return [*out, short, frame, tiny]


def _bad_teacher_inputs() -> list[tuple[str, object]]:
    ns = 7 * STEP_NS
    odom_nan = codecs.encode_odom(np.zeros(3), 0.0, np.zeros(3), ns)
    odom_nan.pose.pose.position.x = math.nan
    odom_quat = codecs.encode_odom(np.zeros(3), 0.0, np.zeros(3), ns)
    odom_quat.pose.pose.orientation.w = 3.0
    odom_frame = codecs.encode_odom(np.zeros(3), 0.0, np.zeros(3), ns)
    odom_frame.child_frame_id = "camera_link"
    odom_stamp = codecs.encode_odom(np.zeros(3), 0.0, np.zeros(3), ns)
    odom_stamp.header.stamp.nanosec = 2_000_000_000
    path_nan = codecs.encode_reference_path(np.ones((10, 3)), ns)
    path_nan.poses[3].pose.position.z = math.inf
    path_order = codecs.encode_reference_path(np.ones((10, 3)), ns)
    path_order.poses[2].header.stamp = path_order.poses[1].header.stamp
    info_missing = DiagnosticArray()
    info_missing.header.stamp = codecs.time_from_ns(ns)
    info_missing.status = [DiagnosticStatus(name="orbit/step_info",
                                            values=[KeyValue(key="step", value="x")])]
    info_float = codecs.encode_step_info({"step": 1.5, "episode": 0}, ns)
    info_digits = codecs.encode_step_info({"step": 1, "episode": 0}, ns)
    info_digits.status[0].values[0].value = "9" * 5000
    short_paths = [codecs.encode_reference_path(np.ones((n, 3)), ns) for n in (0, 5)]
    eight = np.column_stack([np.arange(8.0), np.zeros(8), np.full(8, 2.0), np.ones(8)])
    too_many = codecs.encode_obstacles(np.zeros((0, 7)), eight, ns)
    bad_ns = codecs.encode_obstacles(np.zeros((0, 7)), np.array([[1.0, 1.0, 1.0, 1.0]]), ns)
    bad_ns.markers[1].ns = "trees"
    bad_scale = codecs.encode_obstacles(np.zeros((0, 7)), np.array([[1.0, 1.0, 1.0, 1.0]]), ns)
    bad_scale.markers[1].scale.x = -1.0
    empty = MarkerArray(markers=[])
    cube_sphere = codecs.encode_obstacles(np.zeros((0, 7)), np.array([[1.0, 1.0, 1.0, 1.0]]), ns)
    cube_sphere.markers[1].type = Marker.CUBE
    return [("odom", m) for m in (odom_nan, odom_quat, odom_frame, odom_stamp)] + \
        [("reference_path", m) for m in (path_nan, path_order, *short_paths)] + \
        [("step_info", m) for m in (info_missing, info_float, info_digits)] + \
        [("obstacles", m) for m in (bad_ns, bad_scale, empty, cube_sphere, too_many)]


def test_malformed_messages_never_crash_a_node(procs, ros, ros_domain: int,
                                               checkpoint: Path) -> None:
    teacher_cmds = record(ros, TwistStamped, "/teacher/cmd_vel", TOPICS["teacher_cmd_vel"].qos)
    infos = record(ros, DiagnosticArray, "/orbit/step_info", TOPICS["step_info"].qos)
    policy_stats = record(ros, DiagnosticArray, "/policy/stats", TOPICS["step_info"].qos)
    proc = launch(procs, ros_domain, "fly-compare", "--set", f"policy.checkpoint={checkpoint}")
    assert ros.spin_until(lambda: len(teacher_cmds) >= 2 and len(policy_stats) >= 2,
                          START_TIMEOUT), procs.output(proc)

    pubs = {role: ros.node.create_publisher(TOPICS[role].msg_type, TOPICS[role].name,
                                            TOPICS[role].qos)
            for role in ("cmd_vel", "image", "odom", "reference_path", "step_info",
                         "obstacles")}
    ros.spin_for(1.0)
    bad_twists = []
    for field in ("x", "y", "z"):
        for value in (math.nan, math.inf, -math.inf):
            t = Twist()
            setattr(t.linear, field, value)
            bad_twists.append(t)
    for _ in range(3):
        for msg in bad_twists:
            pubs["cmd_vel"].publish(msg)
        for msg in _bad_images():
            pubs["image"].publish(msg)
        for role, msg in _bad_teacher_inputs():
            pubs[role].publish(msg)
        ros.spin_for(0.3)

    reset = ros.node.create_client(Trigger, "/orbit_sim/reset")
    assert reset.wait_for_service(timeout_sec=10.0)
    future = reset.call_async(Trigger.Request())
    assert ros.spin_until(future.done, 10.0) and future.result().success

    n_teacher, n_policy = len(teacher_cmds), len(policy_stats)
    assert ros.spin_until(lambda: len(teacher_cmds) > n_teacher + 3 and
                          len(policy_stats) > n_policy + 3, 15.0), procs.output(proc)
    assert proc.poll() is None, procs.output(proc)
    sim_infos = []  # the test's own malformed step infos arrive here too
    for _, msg in infos:
        with contextlib.suppress(MessageError):
            sim_infos.append((codecs.stamp_ns(msg), codecs.decode_step_info(msg)["episode"]))
    assert max(ep for _, ep in sim_infos) >= 1  # the reset service started a new episode
    stamps = [ns for ns, _ in sim_infos]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)

    proc.send_signal(signal.SIGTERM)
    code, out = procs.wait(proc, 30)
    assert code == 0, out
    for name in ("sim", "teacher", "policy"):
        assert any(line.startswith(f"[{name}]") and "dropped a malformed" in line
                   for line in out.splitlines()), f"{name} did not report a bad message"
    assert "Traceback" not in out


def test_sigterm_shutdown_of_a_flying_teacher_sends_a_final_zero(procs, ros) -> None:
    cmd_sub = record(ros, Twist, "/cmd_vel", TOPICS["cmd_vel"].qos)
    teacher = procs.node("orbit_mpc.node", "-p", "fly:=true", "-p", "use_sim_time:=true")
    assert ros.spin_until(lambda: ros.node.count_publishers("/cmd_vel") > 0 and
                          ros.node.count_publishers("/teacher/cmd_vel") > 0, START_TIMEOUT), \
        procs.output(teacher)
    ros.spin_for(1.0)
    teacher.send_signal(signal.SIGTERM)
    assert ros.spin_until(lambda: teacher.poll() is not None, 15.0), procs.output(teacher)
    ros.spin_for(0.3)
    code, out = procs.wait(teacher, 5)
    assert code == 0, out
    assert [m for _, m in cmd_sub] and all(is_zero(m) for _, m in cmd_sub), "no final zero"
    assert procs.leftovers() == []


def test_teacher_resends_its_answer_to_a_step_published_again(procs, ros) -> None:
    """A lockstep re-publication gets the first answer again, without a second solve, unless
    it is the first since an acknowledged answer (see republish_twice)."""
    gt = OrbitEnv("paper").reset(seed=0)[1]["ground_truth"]
    step = [("obstacles", codecs.encode_obstacles(np.zeros((0, 7)), gt.spheres, 0)),
            ("odom", codecs.encode_odom(gt.q, gt.yaw, gt.a_prev, 0)),
            ("reference_path", codecs.encode_reference_path(gt.q_ref, 0)),
            ("step_info", codecs.encode_step_info({"episode": 0, "step": 0}, 0))]
    pubs = {role: ros.node.create_publisher(TOPICS[role].msg_type, TOPICS[role].name,
                                            TOPICS[role].qos) for role, _ in step}
    answers = record(ros, TwistStamped, "/teacher/cmd_vel", TOPICS["teacher_cmd_vel"].qos)
    stats = record(ros, DiagnosticArray, "/teacher/stats", TOPICS["step_info"].qos)
    teacher = procs.node("orbit_mpc.node")
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                          and ros.node.count_publishers("/teacher/stats") > 0,
                          START_TIMEOUT), procs.output(teacher)
    ros.spin_for(1.0)

    def publish() -> None:
        for role, msg in step:
            pubs[role].publish(msg)

    republish_twice(ros, publish, answers, lambda: procs.output(teacher))
    assert [codecs.stamp_ns(m) for _, m in answers] == [0, 0]
    np.testing.assert_array_equal(codecs.decode_twist_stamped(answers[0][1]),
                                  codecs.decode_twist_stamped(answers[1][1]))
    assert len(stats) == 1, "the step published again was solved again"
    teacher.send_signal(signal.SIGTERM)
    assert procs.wait(teacher, 15)[0] == 0

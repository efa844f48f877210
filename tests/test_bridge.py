"""The flight-stack bridge: its core (frames, hold, timeout, rate) and the bridge in the graph
(the failsafe through real processes, the closed loop sim -> policy -> bridge -> sim)."""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image

from orbit_cli.launch import blocked_run_code, load_profile, set_start_barrier
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import RELIABLE_QOS, STEP_NS, TOPICS
from orbit_msgs_py.runtime import STATS_QOS, stats_values
from orbit_policy.bridge import (
    ARDUPILOT_BODY_FRAME,
    FRAME_IDS,
    MAVROS_FRAME,
    OUTPUT_TOPICS,
    Bridge,
    BridgeConfig,
    base_to_enu,
)
from tests.test_graph import (
    RUN_TIMEOUT,
    START_TIMEOUT,
    image,
    is_zero,
    launch,
    make_checkpoint,
    observed_start,
    record,
)

CMD = np.array([1.0, 0.5, -0.2])


def bridge(output: str, **kw: float) -> Bridge:
    return Bridge(BridgeConfig(output=output, **kw))


# --- the core: frames ------------------------------------------------------------------------


@pytest.mark.parametrize(("yaw", "enu"), [
    (0.0, [1.0, 0.5, -0.2]),
    (math.pi / 2, [-0.5, 1.0, -0.2]),
    (math.pi, [-1.0, -0.5, -0.2]),
    (-math.pi / 2, [0.5, -1.0, -0.2]),
])
def test_mavros_rotates_the_command_by_the_camera_heading_into_enu(yaw: float,
                                                                  enu: list[float]) -> None:
    b = bridge("mavros")
    b.on_heading(yaw, 0.0, 0.0)
    b.on_command(CMD, 0.0)
    sp = b.setpoint(0.0)
    np.testing.assert_allclose(sp.linear, enu, atol=1e-12)
    assert sp.frame_id == MAVROS_FRAME == "map" and sp.held
    assert np.linalg.norm(sp.linear) == pytest.approx(np.linalg.norm(CMD))


def test_enu_rotation_is_the_inverse_of_the_sims_base_link_conversion() -> None:
    from orbit_mpc.frames import world_to_base

    for yaw in np.linspace(-3.0, 3.0, 7):
        np.testing.assert_allclose(world_to_base(base_to_enu(CMD, yaw), yaw), CMD, atol=1e-12)


def test_ardupilot_sends_the_body_frame_command_unrotated() -> None:
    b = bridge("ardupilot")
    b.on_heading(1.2, 0.0, 0.0)
    b.on_command(CMD, 0.0)
    sp = b.setpoint(0.0)
    np.testing.assert_array_equal(sp.linear, CMD)
    assert sp.frame_id == ARDUPILOT_BODY_FRAME == "base_link"


def test_twist_passes_the_command_on_without_yaw_rate() -> None:
    b = bridge("twist")
    b.on_command(CMD, 0.0)
    b.on_heading(0.0, 0.0, 0.0)
    b.on_heading(0.4, 0.4, 0.0)
    sp = b.setpoint(0.0)
    np.testing.assert_array_equal(sp.linear, CMD)
    assert sp.yaw_rate == 0.0 and sp.frame_id == ""
    assert OUTPUT_TOPICS["twist"] != TOPICS["cmd_vel"].name  # never its own input


@pytest.mark.parametrize("output", ["mavros", "ardupilot"])
def test_angular_z_is_the_yaw_rate_of_the_camera_heading(output: str) -> None:
    b = bridge(output)
    b.on_command(CMD, 0.0)
    b.on_heading(0.2, 10.0, 0.0)
    assert b.setpoint(0.0).yaw_rate == 0.0  # one heading: no rate yet
    b.on_heading(0.3, 10.4, 0.0)
    assert b.setpoint(0.0).yaw_rate == pytest.approx(0.25)
    b.on_heading(3.1, 10.8, 0.0)
    b.on_heading(-3.1, 11.2, 0.0)  # across +-pi: turned +0.083 rad, not -6.2
    assert b.setpoint(0.0).yaw_rate == pytest.approx((2 * math.pi - 6.2) / 0.4)
    b.on_heading(-3.1, 11.2, 0.0)  # the same stamp again: the rate stays
    assert b.setpoint(0.0).yaw_rate == pytest.approx((2 * math.pi - 6.2) / 0.4)
    b.on_heading(1.0, 0.0, 0.0)  # a restarted stream
    assert b.setpoint(0.0).yaw_rate == 0.0


@pytest.mark.parametrize("output", ["mavros", "ardupilot"])
def test_the_heading_outputs_stream_zero_until_a_heading_is_known(output: str) -> None:
    b = bridge(output)
    b.on_command(CMD, 0.0)
    sp = b.setpoint(0.0)
    assert not sp.held and not sp.linear.any() and sp.yaw_rate == 0.0
    assert sp.frame_id == FRAME_IDS[output] and sp.reason == "no heading"


@pytest.mark.parametrize("output", ["mavros", "ardupilot"])
def test_a_stale_heading_zeroes_the_stream_while_the_command_stays_fresh(output: str) -> None:
    """Odometry stops at t = 0 while commands keep coming: no later than command_timeout on,
    the stream holds (zero velocity and yaw rate) instead of rotating by the frozen heading at
    the last rate; the next heading resumes it."""
    b = bridge(output, rate_hz=20.0, command_timeout=0.5)
    b.on_heading(0.0, 10.0, 0.0)
    b.on_heading(0.2, 10.4, 0.0)  # turning at 0.5 rad/s
    ticks = np.arange(0, 21) * 0.05
    stream = []
    for t in ticks:
        b.on_command(CMD, t)
        stream.append(b.setpoint(t))
    held = [t for t, sp in zip(ticks, stream, strict=True) if sp.held]
    assert held and all(sp.yaw_rate == pytest.approx(0.5) for sp in stream if sp.held)
    first_zero = next(t for t, sp in zip(ticks, stream, strict=True) if not sp.held)
    assert 0.5 - 0.05 < first_zero <= 0.5 and max(held) < first_zero
    for sp in stream[len(held):]:
        assert sp.reason == "stale heading" and not sp.linear.any() and sp.yaw_rate == 0.0
    b.on_heading(0.3, 10.8, 1.0)
    assert b.setpoint(1.0).held and b.setpoint(1.0).reason == "command"


@pytest.mark.parametrize("output", ["twist", "mavros", "ardupilot"])
def test_yaw_source_tracker_sends_the_trackers_rate_until_it_is_stale(output: str) -> None:
    """The tracker's yaw rate replaces the heading's; it stops at most command_timeout after the
    last one, while the velocity goes on; the next one resumes it."""
    b = bridge(output, rate_hz=20.0, command_timeout=0.5, yaw_source="tracker")
    b.on_heading(0.0, 10.0, 0.0)
    b.on_heading(0.2, 10.4, 0.0)  # the heading turns at 0.5 rad/s: not what goes out
    b.on_command(CMD, 0.0)
    assert b.setpoint(0.0).stale_yaw and b.setpoint(0.0).yaw_rate == 0.0  # none yet
    b.on_yaw_rate(-0.7, 0.0)
    stream = []
    for t in np.arange(0, 21) * 0.05:
        b.on_command(CMD, t)
        b.on_heading(0.2, 10.4 + t, t)
        stream.append((t, b.setpoint(t)))
    assert all(sp.held for _, sp in stream)
    turning = [t for t, sp in stream if sp.yaw_rate == -0.7 and not sp.stale_yaw]
    first_still = next(t for t, sp in stream if sp.stale_yaw)
    assert turning and max(turning) < first_still and 0.5 - 0.05 < first_still <= 0.5
    assert all(sp.yaw_rate == 0.0 and sp.stale_yaw for t, sp in stream if t >= first_still)
    assert all(np.linalg.norm(sp.linear) == pytest.approx(np.linalg.norm(CMD))
               for _, sp in stream)
    assert b.on_yaw_rate(0.3, 1.0, age=0.1)
    assert b.setpoint(1.0).yaw_rate == 0.3
    with pytest.raises(ValueError):
        b.on_yaw_rate(math.nan, 1.0)
    assert b.setpoint(1.0).yaw_rate == 0.3
    # the rate of an image already older than command_timeout when it arrives is not taken
    assert not b.on_yaw_rate(0.9, 1.1, age=0.6)
    b.on_command(CMD, 1.5)
    b.on_heading(0.2, 11.9, 1.5)
    assert b.setpoint(1.1).yaw_rate == 0.3 and b.setpoint(1.5).stale_yaw  # 0.3 ages out


def test_yaw_source_odom_is_the_default_and_ignores_the_tracker() -> None:
    b = bridge("mavros")
    assert b.cfg.yaw_source == "odom"
    b.on_heading(0.0, 10.0, 0.0)
    b.on_heading(0.2, 10.4, 0.0)
    b.on_command(CMD, 0.0)
    b.on_yaw_rate(-0.7, 0.0)
    sp = b.setpoint(0.0)
    assert sp.yaw_rate == pytest.approx(0.5) and not sp.stale_yaw
    with pytest.raises(ValueError, match="yaw_source"):
        BridgeConfig(yaw_source="gimbal")


# --- the core: hold, timeout, rate -----------------------------------------------------------


def test_holds_the_command_and_zeroes_it_no_later_than_the_timeout() -> None:
    b = bridge("twist", rate_hz=20.0, command_timeout=0.5)
    assert b.setpoint(0.0).reason == "no command"  # nothing commanded yet: zero
    b.on_command(CMD, 100.0)
    for t in (100.0, 100.2, 100.44):
        sp = b.setpoint(t)
        assert sp.held
        np.testing.assert_array_equal(sp.linear, CMD)
    # From here the next tick (one period on) would come after the timeout: zero now.
    for t in (100.451, 100.5, 130.0):
        sp = b.setpoint(t)
        assert not sp.held and not sp.linear.any() and sp.reason == "stale command"
    b.on_command(-CMD, 130.0)  # a fresh command resumes
    np.testing.assert_array_equal(b.setpoint(130.0).linear, -CMD)


def test_stream_ticks_send_zero_within_the_timeout_of_the_last_command() -> None:
    b = bridge("twist", rate_hz=20.0, command_timeout=0.5)
    b.on_command(CMD, 0.513)  # between two ticks
    stream = [(k * 0.05, b.tick(k * 0.05)) for k in range(11, 40)]
    first_zero = next(t for t, sp in stream if not sp.held)
    assert all(sp.held for t, sp in stream if t < first_zero)
    assert all(not sp.held for t, sp in stream if t >= first_zero)
    assert 0.513 + 0.5 - 0.05 < first_zero <= 0.513 + 0.5


def test_stream_rate_with_a_fake_clock() -> None:
    b = bridge("twist", rate_hz=20.0)
    ticks = [t for t in np.arange(11_000) * 1e-3 if b.tick(t) is not None]  # a 1 kHz poll
    assert sum(0 < t - ticks[0] <= 10.0 for t in ticks) == 200
    np.testing.assert_allclose(np.diff(ticks[1:]), 0.05, atol=1.01e-3)
    b = bridge("twist", rate_hz=20.0)
    delays = np.random.default_rng(0).uniform(0.0, 0.01, 200)  # a timer is never early
    assert all(b.tick(k * 0.05 + d) is not None for k, d in enumerate(delays))
    b = bridge("twist", rate_hz=20.0)
    b.tick(0.0)
    assert b.tick(5.0) is not None and b.tick(5.001) is None  # a stall: no burst to catch up
    assert b.tick(5.05) is not None


def test_config_and_inputs_are_checked() -> None:
    for bad in ({"output": "px4"}, {"rate_hz": 0.0}, {"rate_hz": math.nan},
                {"command_timeout": 0.01}, {"command_timeout": math.inf}):
        with pytest.raises(ValueError):
            BridgeConfig(**bad)
    b = bridge("mavros")
    for bad in ([1.0, 2.0], [math.nan, 0.0, 0.0]):
        with pytest.raises(ValueError):
            b.on_command(np.array(bad), 0.0)
    with pytest.raises(ValueError):
        b.on_heading(math.inf, 0.0, 0.0)
    assert b.command is None and b.yaw is None


def test_fly_mavros_profile_waits_for_the_bridge() -> None:
    profile = load_profile("fly-mavros")
    set_start_barrier(profile)
    sim = profile.node("sim").params
    assert sim["cmd_input"] == "mavros" and sim["mode"] == "realtime"
    assert sim["wait_for_subscribers"] == 1 and sim["wait_for_command"] is True
    assert profile.node("bridge").params["output"] == "mavros"


# --- graphs ----------------------------------------------------------------------------------


def test_bridge_zeroes_the_stream_before_the_policy_failsafe(tmp_path: Path, procs, ros) -> None:
    """Images stop: the bridge's zero reaches the MAVROS topic after the last image and before
    the policy node's own failsafe zero on /cmd_vel; malformed input is dropped and counted."""
    policy = procs.node("orbit_policy.node", "-p",
                        f"checkpoint:={make_checkpoint(tmp_path / 'p.safetensors')}",
                        "-p", "cmd_vel_topic:=/cmd_vel")
    node = procs.start("-c", blocked_run_code("orbit_policy.bridge_node"), "--ros-args",
                       "-p", "output:=mavros")
    images = ros.node.create_publisher(Image, TOPICS["image"].absolute, TOPICS["image"].qos)
    odom = ros.node.create_publisher(Odometry, TOPICS["odom"].absolute, TOPICS["odom"].qos)
    bad_cmd = ros.node.create_publisher(Twist, TOPICS["cmd_vel"].absolute, TOPICS["cmd_vel"].qos)
    out = record(ros, TwistStamped, OUTPUT_TOPICS["mavros"], RELIABLE_QOS)
    cmds = record(ros, Twist, TOPICS["cmd_vel"].absolute, TOPICS["cmd_vel"].qos)
    stats = record(ros, DiagnosticArray, "/bridge/stats", STATS_QOS)
    assert ros.spin_until(lambda: images.get_subscription_count() > 0 and len(out) > 0
                          and odom.get_subscription_count() > 0, START_TIMEOUT), (
        procs.output(policy) + procs.output(node))
    nan = Twist()
    nan.linear.x = math.nan
    bad_cmd.publish(nan)
    bad_odom = codecs.encode_odom(np.zeros(3), 0.0, np.zeros(3), 0)
    bad_odom.header.frame_id = "x" * 10_000
    odom.publish(bad_odom)
    rng = np.random.default_rng(0)
    yaw = 0.7
    sent = []
    for k in range(8):
        odom.publish(codecs.encode_odom(np.zeros(3), yaw, np.zeros(3), k * STEP_NS))
        images.publish(image(k * STEP_NS, rng))
        sent.append(ros.node.get_clock().now())
        ros.spin_for(0.4)
    last_image = len(out), len(cmds)
    assert ros.spin_until(lambda: any(is_zero(m) for _, m in cmds[last_image[1]:]), 5.0)
    ros.spin_for(1.2)
    assert policy.poll() is None and node.poll() is None

    answered = [m for _, m in cmds[:last_image[1]] if not is_zero(m)]
    assert answered, "the policy answered no image"
    held = [m for _, m in out[:last_image[0]] if m.twist.linear.x or m.twist.linear.y]
    assert held and all(m.header.frame_id == MAVROS_FRAME for _, m in out)
    expected = base_to_enu(codecs.decode_twist(answered[-1]), yaw)
    np.testing.assert_allclose(codecs.decode_twist_stamped(held[-1], MAVROS_FRAME), expected,
                               atol=1e-9)
    policy_zero = next(t for t, m in cmds[last_image[1]:] if is_zero(m))
    bridge_zero = next(t for t, m in out[last_image[0]:] if is_zero(m.twist))
    assert bridge_zero < policy_zero
    assert all(is_zero(m.twist) for t, m in out if t >= bridge_zero)  # and it stays zero
    assert int(stats_values(stats[-1][1])["bad_msgs"]) == 2

    code, log = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, log
    assert is_zero(out[-1][1].twist)
    assert procs.stop(policy, signal.SIGINT, ros, 15.0)[0] == 0


def test_sim_refuses_mavros_input_in_lockstep(procs) -> None:
    proc = procs.node("orbit_sim.node", "-p", "mode:=lockstep", "-p", "cmd_input:=mavros")
    code, out = procs.wait(proc, START_TIMEOUT)
    assert code == 2 and "cmd_input mavros needs mode realtime" in out


def test_closed_loop_through_the_bridge(tmp_path: Path, procs, ros, ros_domain: int) -> None:
    """sim (MAVROS input) -> policy -> bridge -> sim: each executed action is a command of the
    policy, rotated into ENU by the bridge (the setpoints differ from the commands) and back
    into base_link by the sim."""
    cmds = record(ros, Twist, TOPICS["cmd_vel"].absolute, TOPICS["cmd_vel"].qos)
    infos = record(ros, DiagnosticArray, TOPICS["step_info"].absolute, TOPICS["step_info"].qos)
    setpoints = record(ros, TwistStamped, OUTPUT_TOPICS["mavros"], RELIABLE_QOS)
    summary = tmp_path / "summary.json"
    ckpt = make_checkpoint(tmp_path / "p.safetensors")
    proc = launch(procs, ros_domain, "fly-mavros", "--set", f"policy.checkpoint={ckpt}",
                  "--set", "sim.lockstep_settle=3.0", *observed_start(ros, "fly-mavros"),
                  "--steps", "12", "--summary", str(summary))
    assert ros.spin_until(lambda: proc.poll() is not None, RUN_TIMEOUT + START_TIMEOUT)
    code, out = procs.wait(proc, 5)
    assert code == 0, out
    run = json.loads(summary.read_text())
    assert run["steps"] == 12 and run["bad_cmds"] == 0
    commanded = np.array([codecs.decode_twist(m) for _, m in cmds if not is_zero(m)])
    executed = [np.array([float(stats_values(m)[k]) for k in ("action_x", "action_y",
                                                              "action_z")])
                for _, m in infos if "action_x" in stats_values(m)]
    moved = [a for a in executed if a.any()]
    assert len(commanded) >= 6 and len(moved) >= 6, out
    for a in moved:
        assert np.abs(commanded - a).max(axis=1).min() < 1e-9, (a, commanded)
    enu = [codecs.decode_twist_stamped(m, MAVROS_FRAME) for _, m in setpoints]
    turned = [v for v in enu if v.any()]
    assert turned and all(np.abs(commanded - v).max(axis=1).min() > 1e-6 for v in turned)
    positions = np.array(run["episodes"][0]["positions"])
    assert np.linalg.norm(positions[-1] - positions[0]) > 1e-3  # the drone moved


@pytest.mark.parametrize(("output", "msg_type"), [("ardupilot", TwistStamped), ("twist", Twist)])
def test_bridge_node_streams_the_held_command(procs, ros, output: str, msg_type: type) -> None:
    node = procs.node("orbit_policy.bridge_node", "-p", f"output:={output}")
    cmd = ros.node.create_publisher(Twist, TOPICS["cmd_vel"].absolute, TOPICS["cmd_vel"].qos)
    odom = ros.node.create_publisher(Odometry, TOPICS["odom"].absolute, TOPICS["odom"].qos)
    out = record(ros, msg_type, OUTPUT_TOPICS[output], RELIABLE_QOS)
    assert ros.spin_until(lambda: cmd.get_subscription_count() > 0 and len(out) > 0,
                          START_TIMEOUT), procs.output(node)
    for k, yaw in enumerate((0.5, 0.6)):
        odom.publish(codecs.encode_odom(np.zeros(3), yaw, np.zeros(3), k * STEP_NS))
    ros.spin_for(0.1)  # the heading is fresh for command_timeout (0.5 s) from here
    cmd.publish(codecs.encode_twist(CMD))
    assert ros.spin_until(lambda: sum(not is_zero(getattr(m, "twist", m)) for _, m in out) >= 5,
                          10.0), procs.output(node)
    held = [m for _, m in out if not is_zero(getattr(m, "twist", m))]
    twist = [getattr(m, "twist", m) for m in held]
    np.testing.assert_allclose([codecs.decode_twist(t) for t in twist], [CMD] * len(held))
    if output == "ardupilot":
        assert {m.header.frame_id for m in held} == {ARDUPILOT_BODY_FRAME}
        assert twist[-1].angular.z == pytest.approx(0.1 / (STEP_NS * 1e-9))
    else:
        assert twist[-1].angular.z == 0.0
    assert ros.spin_until(lambda: is_zero(getattr(out[-1][1], "twist", out[-1][1])), 5.0)
    code, log = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, log


@pytest.mark.parametrize("output", ["twist", "mavros"])
def test_a_namespaced_bridge_streams_under_its_namespace(procs, ros, output: str) -> None:
    node = procs.node("orbit_policy.bridge_node", "-r", "__ns:=/drone1", "-p",
                      f"output:={output}")
    msg_type = Twist if output == "twist" else TwistStamped
    moved = record(ros, msg_type, f"/drone1/{OUTPUT_TOPICS[output]}", RELIABLE_QOS)
    root = record(ros, msg_type, f"/{OUTPUT_TOPICS[output]}", RELIABLE_QOS)
    assert ros.spin_until(lambda: len(moved) >= 3, START_TIMEOUT), procs.output(node)
    code, log = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, log
    assert not root


def test_bridge_node_holds_once_the_odometry_stops_while_commands_keep_coming(procs,
                                                                            ros) -> None:
    """/odom stops, /cmd_vel does not: within command_timeout the MAVROS stream is zero (no
    rotation by the frozen heading, no turning at the last rate), and bridge/stats counts it
    in ``stale``."""
    node = procs.node("orbit_policy.bridge_node", "-p", "output:=mavros")
    cmd = ros.node.create_publisher(Twist, TOPICS["cmd_vel"].absolute, TOPICS["cmd_vel"].qos)
    odom = ros.node.create_publisher(Odometry, TOPICS["odom"].absolute, TOPICS["odom"].qos)
    out = record(ros, TwistStamped, OUTPUT_TOPICS["mavros"], RELIABLE_QOS)
    stats = record(ros, DiagnosticArray, "/bridge/stats", STATS_QOS)
    assert ros.spin_until(lambda: cmd.get_subscription_count() > 0 and len(out) > 0
                          and odom.get_subscription_count() > 0, START_TIMEOUT), \
        procs.output(node)
    for k in range(6):  # 0.1 s apart, turning at 0.1 rad per step
        odom.publish(codecs.encode_odom(np.zeros(3), 0.1 * k, np.zeros(3), k * STEP_NS))
        cmd.publish(codecs.encode_twist(CMD))
        ros.spin_for(0.1)
    odom_end = time.monotonic()
    for _ in range(10):  # commands only
        cmd.publish(codecs.encode_twist(CMD))
        ros.spin_for(0.1)
    turning = [m for t, m in out if t < odom_end and not is_zero(m.twist)]
    assert turning and turning[-1].twist.angular.z == pytest.approx(0.1 / (STEP_NS * 1e-9))
    late = [m for t, m in out if t > odom_end + 0.5]
    assert late and all(is_zero(m.twist) for m in late)
    assert ros.spin_until(lambda: stats and int(stats_values(stats[-1][1])["stale"]) > 0, 3.0)
    code, log = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, log
    assert "no odometry for command_timeout" in log


def test_bridge_node_turns_at_the_trackers_yaw_rate_until_it_stops(procs, ros) -> None:
    """yaw_source tracker: the MAVROS setpoints carry the tracker's angular z (not the
    heading's rate); the tracker stops while commands and odometry go on: within
    command_timeout the yaw rate is 0, the velocity is not, and ``stale_yaw`` counts it."""
    node = procs.start("-c", blocked_run_code("orbit_policy.bridge_node"), "--ros-args",
                       "-p", "output:=mavros", "-p", "yaw_source:=tracker")
    cmd = ros.node.create_publisher(Twist, TOPICS["cmd_vel"].absolute, TOPICS["cmd_vel"].qos)
    odom = ros.node.create_publisher(Odometry, TOPICS["odom"].absolute, TOPICS["odom"].qos)
    spec = TOPICS["tracker_yaw_rate"]
    yaw = ros.node.create_publisher(TwistStamped, spec.absolute, spec.qos)
    out = record(ros, TwistStamped, OUTPUT_TOPICS["mavros"], RELIABLE_QOS)
    stats = record(ros, DiagnosticArray, "/bridge/stats", STATS_QOS)
    assert ros.spin_until(lambda: yaw.get_subscription_count() > 0 and len(out) > 0
                          and odom.get_subscription_count() > 0, START_TIMEOUT), \
        procs.output(node)
    bad = codecs.encode_twist_stamped(np.zeros(3), 0, 0.0)
    bad.twist.angular.z = math.nan
    yaw.publish(bad)
    late_image = ros.node.get_clock().now().nanoseconds - 2 * 10**9  # 2 s old: not taken
    yaw.publish(codecs.encode_twist_stamped(np.zeros(3), late_image, 0.9))
    for k in range(6):  # the heading turns at 0.1 rad per step, the tracker asks for 0.6 rad/s
        odom.publish(codecs.encode_odom(np.zeros(3), 0.1 * k, np.zeros(3), k * STEP_NS))
        now = ros.node.get_clock().now().nanoseconds  # the images of a live camera
        yaw.publish(codecs.encode_twist_stamped(np.zeros(3), now, 0.6))
        cmd.publish(codecs.encode_twist(CMD))
        ros.spin_for(0.1)
    tracker_end = time.monotonic()
    for k in range(6, 16):  # no tracker
        odom.publish(codecs.encode_odom(np.zeros(3), 0.5, np.zeros(3), k * STEP_NS))
        cmd.publish(codecs.encode_twist(CMD))
        ros.spin_for(0.1)
    turning = [m for t, m in out if t < tracker_end and not is_zero(m.twist)]
    assert turning and turning[-1].twist.angular.z == 0.6
    assert all(m.twist.angular.z != 0.9 for _, m in out)
    late = [m for t, m in out if t > tracker_end + 0.5]
    assert late and all(m.twist.angular.z == 0.0 and m.twist.linear.x for m in late)
    assert ros.spin_until(lambda: stats and int(stats_values(stats[-1][1])["stale_yaw"]) > 0,
                          3.0)
    assert int(stats_values(stats[-1][1])["bad_msgs"]) == 1
    assert int(stats_values(stats[-1][1])["late_yaw"]) == 1
    code, log = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, log
    assert "no tracker yaw rate for command_timeout" in log


def test_orbit_bench_failsafe_is_registered() -> None:
    from orbit_cli.main import build_parser

    assert build_parser().parse_args(["bench", "failsafe"]).what == "failsafe"

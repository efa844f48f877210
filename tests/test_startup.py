"""The sim's start-up barrier: no clock and no step 0 until the image has
``wait_for_subscribers`` matched subscriptions (or ``wait_timeout`` passed), and the count the
launcher derives from a profile. Real node processes over Fast DDS on loopback."""

from __future__ import annotations

import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image

from orbit_cli.launch import (
    add_recorder,
    apply_overrides,
    complete_params,
    load_profile,
    set_start_barrier,
)
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import TOPICS

START_TIMEOUT = 90.0
"""Generous bound for the sim process to come up (imports pybullet) on a loaded machine."""


def received(ros, msg_type: type, role: str) -> list[tuple[float, object]]:
    """Subscribe the test node to contract topic ``role``; (arrival time, message) pairs."""
    out: list[tuple[float, object]] = []
    spec = TOPICS[role]
    ros.node.create_subscription(msg_type, spec.name, lambda m: out.append((time.monotonic(), m)),
                                 spec.qos)
    return out


def wait_for_output(procs, proc, ros, text: str, timeout: float) -> None:
    """Spin the test node until the process printed ``text``."""
    assert ros.spin_until(lambda: text in procs.output(proc) or proc.poll() is not None,
                          timeout), procs.output(proc)
    assert text in procs.output(proc), procs.output(proc)


@pytest.mark.parametrize(("profile", "record", "sets", "expected"), [
    ("teacher", False, [], 0),
    ("teacher", True, [], 1),
    ("fly", False, [], 1),
    ("fly-compare", False, [], 1),
    ("fly-compare", True, [], 2),
    ("train", True, [], 2),
    ("fly", True, ["recorder.topics=odom,step_info"], 1),
    ("fly", True, ["recorder.topics=/camera/image_raw"], 2),
    ("fly", True, ["sim.wait_for_subscribers=5"], 5),
])
def test_launcher_counts_the_profiles_image_subscribers(profile: str, record: bool,
                                                        sets: list[str], expected: int) -> None:
    spec = load_profile(profile)
    if record:
        add_recorder(spec, "run.mcap")
    apply_overrides(spec, sets)
    set_start_barrier(spec)
    assert spec.node("sim").params["wait_for_subscribers"] == expected


@pytest.mark.parametrize(("profile", "sets", "expected"), [
    ("fly", ["sim.mode=lockstep"], 0.5),  # half the shield's default scan_timeout of 1 s
    ("fly", ["sim.mode=lockstep", "shield.scan_timeout=0.6"], 0.3),
    ("fly", ["sim.mode=lockstep", "sim.lockstep_resend=1.5"], 1.5),  # an override stands
    ("fly", [], None),  # realtime: nothing to re-send
    ("train", [], None),  # lockstep without a shield: the sim's own default
])
def test_a_lockstep_sim_behind_a_shield_resends_within_its_scan_timeout(
        profile: str, sets: list[str], expected: float | None) -> None:
    spec = load_profile(profile)
    apply_overrides(spec, sets)
    complete_params(spec)
    assert spec.node("sim").params.get("lockstep_resend") == expected


@pytest.mark.parametrize(("profile", "sets", "expected"), [
    ("teacher", [], True),
    ("teacher", ["teacher.fly=false"], False),
    ("fly", [], True),
    ("fly-compare", [], True),
    ("train", [], True),
    ("fly", ["sim.wait_for_command=false"], False),
])
def test_launcher_makes_the_sim_wait_for_the_node_that_flies(profile: str, sets: list[str],
                                                             expected: bool) -> None:
    spec = load_profile(profile)
    apply_overrides(spec, sets)
    set_start_barrier(spec)
    assert spec.node("sim").params["wait_for_command"] is expected


def test_realtime_sim_with_wait_for_command_starts_after_a_cmd_vel_publisher(procs, ros) -> None:
    infos = received(ros, DiagnosticArray, "step_info")
    sim = procs.node("orbit_sim.node", "-p", "mode:=realtime", "-p", "wait_for_command:=true")
    wait_for_output(procs, sim, ros, "waiting for a /cmd_vel publisher", START_TIMEOUT)
    assert ros.spin_until(lambda: ros.node.count_publishers(TOPICS["step_info"].absolute) > 0, 10.0)
    ros.spin_for(2.0)  # five ticks of the realtime timer
    assert not infos, procs.output(sim)

    spec = TOPICS["cmd_vel"]
    ros.node.create_publisher(spec.msg_type, spec.name, spec.qos)
    published = time.monotonic()
    assert ros.spin_until(lambda: bool(infos), 15.0), procs.output(sim)
    assert infos[0][0] - published >= 0.4  # lockstep_settle (0.5 s) after the match
    assert codecs.decode_step_info(infos[0][1])["step"] == 0
    code, out = procs.stop(sim, signal.SIGINT, ros, 15.0)
    assert code == 0, out


def test_realtime_sim_waits_for_an_image_subscriber(procs, ros) -> None:
    clock = received(ros, Clock, "clock")
    infos = received(ros, DiagnosticArray, "step_info")
    sim = procs.node("orbit_sim.node", "-p", "mode:=realtime", "-p", "wait_for_subscribers:=1")
    wait_for_output(procs, sim, ros, "waiting for 1 image subscriber(s)", START_TIMEOUT)
    assert ros.spin_until(lambda: ros.node.count_publishers(TOPICS["step_info"].absolute) > 0, 10.0)
    ros.spin_for(2.0)  # five ticks of the realtime timer
    assert not clock and not infos, procs.output(sim)

    images = received(ros, Image, "image")
    assert ros.spin_until(lambda: len(images) >= 3, 15.0), procs.output(sim)
    assert codecs.stamp_ns(images[0][1]) == 0  # step 0 itself reached the new subscriber
    first = codecs.decode_step_info(infos[0][1])
    assert (first["episode"], first["step"]) == (0, 0)
    code, out = procs.stop(sim, signal.SIGINT, ros, 15.0)
    assert code == 0, out
    assert "1 image subscriber(s) after" in out and "starting anyway" not in out


def test_lockstep_barrier_times_out_with_a_warning(procs, ros) -> None:
    infos = received(ros, DiagnosticArray, "step_info")
    ros.node.create_publisher(TOPICS["cmd_vel"].msg_type, TOPICS["cmd_vel"].absolute,
                              TOPICS["cmd_vel"].qos)
    sim = procs.node("orbit_sim.node", "-p", "mode:=lockstep", "-p", "wait_for_subscribers:=2",
                     "-p", "wait_timeout:=3.0", "-p", "lockstep_resend:=0.0")
    wait_for_output(procs, sim, ros, "waiting for 2 image subscriber(s)", START_TIMEOUT)
    waiting = time.monotonic()
    assert ros.spin_until(lambda: bool(infos), 15.0), procs.output(sim)
    assert infos[0][0] - waiting >= 2.0  # held back until the timeout despite /cmd_vel
    assert codecs.decode_step_info(infos[0][1])["step"] == 0
    code, out = procs.stop(sim, signal.SIGINT, ros, 15.0)
    assert code == 0, out
    assert "only 0 of 2 image subscriber(s) after 3 s (wait_timeout): starting anyway" in out

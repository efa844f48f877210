"""The camera-yaw tracker onboard: its config, the yaw-rate command, and the tracker node over
DDS (simulator modules blocked from import) turning toward a non-orange subject."""

from __future__ import annotations

import dataclasses
import json
import math
import signal
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import Image

from orbit_cli.launch import blocked_run_code, load_profile, set_start_barrier, set_step_period
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import RELIABLE_QOS, STEP_NS, TOPICS
from orbit_msgs_py.runtime import STATS_QOS, stats_values
from orbit_policy.appearance_tracker import AppearanceTracker
from orbit_policy.bridge import MAVROS_FRAME, OUTPUT_TOPICS
from orbit_policy.shot import wrap_angle
from orbit_policy.tracker import TrackerConfig, YawTracker, make_tracker, tracker_parameters
from orbit_policy.tracker_node import tracker_config
from orbit_sim.env import OrbitEnv
from orbit_sim.scene import CameraConfig, load_scene
from tests.conftest import TAG_VAR
from tests.test_graph import RUN_TIMEOUT, START_TIMEOUT, launch, observed_start, record
from tests.test_onboard import split_process

CFG = TrackerConfig()
SUBJECT_ROWS = (32, 50)
"""Rows of the synthetic subject."""


def column_of(bearing: float) -> int:
    """The image column (left edge of the centre pixel) at which a subject ``bearing`` rad to
    the left of the heading appears (90 deg field of view)."""
    u = -math.tan(bearing) / math.tan(math.radians(CFG.fov_deg) / 2)
    return round((u + 1) * CFG.image_size / 2 - 0.5)


def scene_image(rng: np.random.Generator, bearing: float | None) -> np.ndarray:
    """Sky over ground with a purple, person-sized subject at ``bearing`` (None: out of view)
    and camera noise."""
    img = np.empty((84, 84, 3), np.uint8)
    img[:40] = (150, 190, 230)
    img[40:] = (90, 110, 70)
    if bearing is not None:
        c = column_of(bearing)
        img[SUBJECT_ROWS[0]:SUBJECT_ROWS[1], c - 2:c + 3] = (120, 40, 160)
    return np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)


# --- the core --------------------------------------------------------------------------------


def test_the_sims_camera_gives_the_onboard_defaults_and_its_own_fields() -> None:
    assert CameraConfig().tracker_config(0.4) == CFG
    scene = load_scene("paper")
    cam = dataclasses.replace(scene.camera, tracker="appearance", yaw_gain=0.5, size=64)
    cfg = cam.tracker_config(0.25)
    assert (cfg.kind, cfg.yaw_gain, cfg.image_size, cfg.frame_period) == (
        "appearance", 0.5, 64, 0.25)
    assert isinstance(make_tracker(cfg), AppearanceTracker)


def test_config_is_checked_and_gives_the_operator_box() -> None:
    for bad in ({"kind": "orange"}, {"yaw_rate_max": 0.0}, {"frame_period": -1.0},
                {"operator_box": (1, 2, 3)}, {"operator_box": (80, 0, 10, 10)},
                {"operator_box_size": (0, 4)}, {"scan_rate": -0.1}, {"fov_deg": 180.0}):
        with pytest.raises(ValueError):
            TrackerConfig(**bad)
    assert CFG.start_box() == (39, 34, 6, 16)  # centred
    assert TrackerConfig(operator_box=(10, 20, 5, 9)).start_box() == (10, 20, 5, 9)
    assert TrackerConfig(image_size=8).start_box() == (1, 0, 6, 8)  # clipped to the image


def test_node_parameters_make_the_config() -> None:
    values = {f.name: f.default for f in dataclasses.fields(TrackerConfig)}
    assert tracker_config(values) == CFG
    cfg = tracker_config({**values, "operator_box": [1, 2, 3, 4], "operator_box_size": None})
    assert cfg.operator_box == (1, 2, 3, 4) and cfg.operator_box_size == CFG.operator_box_size
    for bad in ([1.5, 2, 3, 4], ["a", 1, 2, 3], [True, 1, 2, 3]):
        with pytest.raises(ValueError, match="list of integers"):
            tracker_config({**values, "operator_box": bad})


def test_command_is_the_turn_over_one_frame_period_and_the_state_follows_the_loss() -> None:
    rng = np.random.default_rng(0)
    tracker = make_tracker(dataclasses.replace(CFG, kind="appearance"))
    first = scene_image(rng, 0.3)
    c = column_of(0.3)
    tracker.start(first, (c - 2, SUBJECT_ROWS[0], 5, SUBJECT_ROWS[1] - SUBJECT_ROWS[0]))
    assert YawTracker(CFG).detect(first) is None  # not orange
    rate, seen = tracker.command(first)
    assert seen and tracker.state == "tracking"
    assert rate == pytest.approx(CFG.yaw_gain * 0.3 / CFG.frame_period, abs=0.1)
    far = dataclasses.replace(CFG, kind="appearance", yaw_gain=10.0)
    clipped = make_tracker(far)
    clipped.start(first, (c - 2, SUBJECT_ROWS[0], 5, SUBJECT_ROWS[1] - SUBJECT_ROWS[0]))
    assert clipped.command(first)[0] == pytest.approx(CFG.yaw_rate_max)
    states, rates = [], []
    for _ in range(CFG.lost_hold_steps + 2):
        rate, seen = tracker.command(scene_image(rng, None))
        assert not seen
        states.append(tracker.state)
        rates.append(rate)
    assert states == ["holding"] * CFG.lost_hold_steps + ["scanning"] * 2
    assert rates[:CFG.lost_hold_steps] == [0.0] * CFG.lost_hold_steps
    assert rates[-1] == pytest.approx(CFG.scan_rate)  # toward where it was last seen (left)


def test_sim_camera_turns_at_the_commanded_yaw_rate_with_camera_yaw_command() -> None:
    env = OrbitEnv(load_scene("paper"), camera_yaw="command")
    try:
        env.reset(seed=0, options={"start_index": 0})
        yaw0, dt = env.yaw, env.scene.dt
        env.step(np.zeros(3))
        assert env.yaw == yaw0  # not turned until commanded
        env.command_yaw_rate(0.5)
        env.step(np.zeros(3))
        assert wrap_angle(env.yaw - yaw0) == pytest.approx(0.5 * dt)
        env.command_yaw_rate(-10.0)  # beyond the gimbal's limit
        env.step(np.zeros(3))
        assert wrap_angle(env.yaw - yaw0) == pytest.approx((0.5 - CFG.yaw_rate_max) * dt)
        env.reset(seed=1)
        yaw1 = env.yaw
        env.step(np.zeros(3))
        assert env.yaw == yaw1  # a reset stops the turn
    finally:
        env.close()
    tracked = OrbitEnv(load_scene("paper"))
    try:
        with pytest.raises(RuntimeError, match="camera_yaw"):
            tracked.command_yaw_rate(0.5)
    finally:
        tracked.close()
    with pytest.raises(ValueError, match="camera_yaw"):
        OrbitEnv(load_scene("paper"), camera_yaw="gimbal")


# --- the node over DDS -----------------------------------------------------------------------


def test_tracker_node_turns_toward_a_non_orange_subject_and_reports_its_loss(procs,
                                                                             ros) -> None:
    """Onboard (simulator imports blocked), appearance tracker from the operator's box: the
    camera, turned by the node's yaw rates, brings a subject 0.25 rad to the left into the
    centre (the tracker's gate follows the subject within about 12 px per image, so one turn
    moves it less); once the subject is gone the status says holding, then scanning (WARN); a
    malformed image is dropped and counted; a restarted source (an older stamp) restarts the
    tracker from the operator's box; no odometry is needed; shutdown leaves a zero yaw rate."""
    bearing0 = 0.25
    c = column_of(bearing0)
    box = f"[{c - 2},{SUBJECT_ROWS[0]},5,{SUBJECT_ROWS[1] - SUBJECT_ROWS[0]}]"
    node = procs.start("-c", blocked_run_code("orbit_policy.tracker_node"), "--ros-args",
                       "-p", "tracker:=appearance", "-p", "shot_start:=first_image",
                       "-p", f"operator_box:={box}")
    images = ros.node.create_publisher(Image, TOPICS["image"].absolute, TOPICS["image"].qos)
    spec = TOPICS["tracker_yaw_rate"]
    rates = record(ros, TwistStamped, spec.absolute, spec.qos)
    status = record(ros, DiagnosticArray, "/tracker/status", STATS_QOS)
    assert ros.spin_until(lambda: images.get_subscription_count() > 0
                          and ros.node.count_publishers(spec.absolute) > 0, START_TIMEOUT), \
        procs.output(node)
    rng = np.random.default_rng(0)
    yaw = 0.0

    def step(k: int, bearing: float | None) -> tuple[float, dict[str, str]]:
        """Image k with the subject at ``bearing`` from the heading: the commanded rate and
        the status of stamp k (the image is sent again until answered: best effort)."""
        ns = k * STEP_NS
        frame = scene_image(rng, bearing)
        for _ in range(5):
            images.publish(codecs.encode_image(frame, ns))
            if ros.spin_until(lambda: all(any(codecs.stamp_ns(m) == ns for _, m in topic)
                                          for topic in (rates, status)), 2.0):
                break
        answer = next(m for _, m in rates if codecs.stamp_ns(m) == ns)
        report = next(m for _, m in status if codecs.stamp_ns(m) == ns)
        assert answer.header.frame_id == "base_link" and not answer.twist.linear.x
        values = stats_values(report)
        assert report.status[0].message == values["state"]
        assert (report.status[0].level == DiagnosticStatus.OK) == (values["state"] == "tracking")
        return answer.twist.angular.z, values

    turned = []
    for k in range(6):
        rate, values = step(k, bearing0 - yaw)
        assert values["state"] == "tracking", (k, values, procs.output(node))
        turned.append(rate)
        yaw += rate * CFG.frame_period
    assert turned[0] == pytest.approx(CFG.yaw_gain * bearing0 / CFG.frame_period, abs=0.1)
    assert turned[1] > 0 and abs(bearing0 - yaw) < 0.05, turned  # centred, to a pixel
    images.publish(codecs.encode_image(np.zeros((10, 10, 3), np.uint8), 6 * STEP_NS))
    lost = [step(k, None) for k in range(7, 7 + CFG.lost_hold_steps + 2)]
    assert [v["state"] for _, v in lost] == (["holding"] * CFG.lost_hold_steps
                                            + ["scanning"] * 2)
    assert [r for r, _ in lost[:CFG.lost_hold_steps]] == [0.0] * CFG.lost_hold_steps
    assert abs(lost[-1][0]) == pytest.approx(CFG.scan_rate)
    last = lost[-1][1]
    assert (last["lost_steps"], last["lost_images"], last["images"], last["shots"]) == (
        str(CFG.lost_hold_steps + 2), str(CFG.lost_hold_steps + 2),
        str(6 + CFG.lost_hold_steps + 2), "1")
    assert last["bad_msgs"] == "1"
    yaw = 0.0  # a restarted source starts from the operator's box again, and finds the subject
    rate, values = step(6, bearing0)
    assert (values["state"], values["shots"]) == ("tracking", "2") and rate > 0, values
    # the operator reframes at run time: a box off the image is refused, a good one starts a
    # shot on the next image
    setter = ros.node.create_client(SetParameters, "/orbit_tracker/set_parameters")
    assert ros.spin_until(setter.service_is_ready, START_TIMEOUT)

    def set_box(box: list[int]) -> SetParameters.Response:
        value = ParameterValue(type=ParameterType.PARAMETER_INTEGER_ARRAY, integer_array_value=box)
        future = setter.call_async(SetParameters.Request(
            parameters=[Parameter(name="operator_box", value=value)]))
        assert ros.spin_until(future.done, 10.0)
        return future.result().results[0]

    refused = set_box([80, 0, 10, 10])
    assert not refused.successful and "operator_box" in refused.reason, refused
    c = column_of(-0.2)
    assert set_box([c - 2, SUBJECT_ROWS[0], 5, SUBJECT_ROWS[1] - SUBJECT_ROWS[0]]).successful
    yaw = 0.0
    rate, values = step(20, -0.2)
    assert (values["state"], values["shots"]) == ("tracking", "3") and rate < 0, values
    code, log = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, log
    assert rates[-1][1].twist.angular.z == 0.0 and "blocked" not in log


def test_fly_onboard_profile_waits_for_the_tracker_and_turns_the_camera_by_command() -> None:
    profile = load_profile("fly-onboard")
    set_start_barrier(profile)
    set_step_period(profile)
    sim = profile.node("sim").params
    assert (sim["cmd_input"], sim["camera_yaw"], sim["mode"]) == ("mavros", "command",
                                                                  "realtime")
    assert sim["wait_for_subscribers"] == 2 and sim["wait_for_command"] is True  # + tracker
    tracker, paper = profile.node("tracker").params, load_scene("paper")
    camera = tracker_parameters(paper.camera.tracker_config(paper.dt))
    assert {k: tracker[k] for k in camera} == camera and camera["frame_period"] == paper.dt
    bridge = profile.node("bridge").params
    assert (bridge["output"], bridge["yaw_source"]) == ("mavros", "tracker")
    person = "orbit_sim/scenes/suite_visual/person.toml"  # the scene's tracker kind is taken
    profile = load_profile("fly-onboard")
    profile.node("sim").params["scene"] = person
    set_step_period(profile)
    assert profile.node("tracker").params["tracker"] == load_scene(person).camera.tracker \
        == "appearance"


def test_sim_refuses_a_commanded_camera_yaw_without_the_mavros_input(procs) -> None:
    proc = procs.node("orbit_sim.node", "-p", "camera_yaw:=command")
    code, out = procs.wait(proc, START_TIMEOUT)
    assert code == 2 and "it needs cmd_input mavros" in out


def test_fly_onboard_turns_the_sims_camera_by_the_tracker_node(tmp_path: Path, procs, ros,
                                                               ros_domain: int) -> None:
    """The closed loop as on a real drone (profile fly-onboard, committed default policy, 40
    realtime steps from [0, 0]; ``--split``: policy and tracker with the simulator's modules
    blocked from import): the sim turns its camera only at the setpoints' yaw rate,
    which are the tracker node's, and the subject stays in view while the drone orbits it
    (docs/deploy.md compares the visible share and reward with the sim's own tracker)."""
    spec = TOPICS["tracker_yaw_rate"]
    rates = record(ros, TwistStamped, spec.absolute, spec.qos)
    setpoints = record(ros, TwistStamped, OUTPUT_TOPICS["mavros"], RELIABLE_QOS)
    summary = tmp_path / "summary.json"
    proc = launch(procs, ros_domain, "fly-onboard", "--split", "--set", 'sim.start="0,0"',
                  *observed_start(ros, "fly-onboard"), "--steps", "40",
                  "--summary", str(summary))
    split: list[dict] = []

    def finished() -> bool:
        """Whether the launcher ended; until the split tracker process is seen, look for it."""
        if not split:
            split.extend(filter(None, [split_process(procs.env[TAG_VAR],
                                                     "orbit_policy.tracker_node")]))
        return proc.poll() is not None

    assert ros.spin_until(finished, RUN_TIMEOUT + START_TIMEOUT)
    code, out = procs.wait(proc, 5)
    assert code == 0, out
    assert split, "the tracker node did not run split off"
    run = json.loads(summary.read_text())
    assert run["steps"] == 40 and run["bad_cmds"] == 0, out
    episode = run["episodes"][0]
    assert episode["collisions"] == 0 and episode["visible_share"] >= 0.8, episode
    # The tracker process matches this test's subscription on its own discovery, so its first
    # commands can go unseen here: compare the setpoints stamped two steps after the first seen.
    commanded = {m.twist.angular.z for _, m in rates}
    first_seen = min(codecs.stamp_ns(m) for _, m in rates)
    turned = [m.twist.angular.z for _, m in setpoints
              if m.twist.angular.z and codecs.stamp_ns(m) >= first_seen + 2 * STEP_NS]
    assert len(commanded) > 5 and turned and set(turned) <= commanded
    assert all(m.header.frame_id == MAVROS_FRAME for _, m in setpoints)

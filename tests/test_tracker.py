"""The camera-yaw tracker onboard: its config, the yaw-rate command, and the tracker node over
DDS (simulator modules blocked from import) turning toward a non-orange subject."""

from __future__ import annotations

import dataclasses
import math
import signal

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image

from orbit_cli.launch import blocked_run_code
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import STEP_NS, TOPICS
from orbit_msgs_py.runtime import STATS_QOS, stats_values
from orbit_policy.appearance_tracker import AppearanceTracker
from orbit_policy.tracker import TrackerConfig, YawTracker, make_tracker
from orbit_policy.tracker_node import tracker_config
from orbit_sim.scene import CameraConfig, load_scene
from tests.test_graph import START_TIMEOUT, record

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
    rate, seen = tracker.command(0.1, first)
    assert seen and tracker.state == "tracking"
    assert rate == pytest.approx(CFG.yaw_gain * 0.3 / CFG.frame_period, abs=0.1)
    far = dataclasses.replace(CFG, kind="appearance", yaw_gain=10.0)
    clipped = make_tracker(far)
    clipped.start(first, (c - 2, SUBJECT_ROWS[0], 5, SUBJECT_ROWS[1] - SUBJECT_ROWS[0]))
    assert clipped.command(math.pi - 0.01, first)[0] == pytest.approx(CFG.yaw_rate_max)
    states, rates = [], []
    for _ in range(CFG.lost_hold_steps + 2):
        rate, seen = tracker.command(0.0, scene_image(rng, None))
        assert not seen
        states.append(tracker.state)
        rates.append(rate)
    assert states == ["holding"] * CFG.lost_hold_steps + ["scanning"] * 2
    assert rates[:CFG.lost_hold_steps] == [0.0] * CFG.lost_hold_steps
    assert rates[-1] == pytest.approx(CFG.scan_rate)  # toward where it was last seen (left)


# --- the node over DDS -----------------------------------------------------------------------


def test_tracker_node_turns_toward_a_non_orange_subject_and_reports_its_loss(procs,
                                                                             ros) -> None:
    """Onboard (simulator imports blocked), appearance tracker from the operator's box: the
    camera, turned by the node's yaw rates, brings a subject 0.25 rad to the left into the
    centre (the tracker's gate follows the subject within about 12 px per image, so one turn
    moves it less); once the subject is gone the status says holding, then scanning (WARN); a
    malformed image is dropped and counted; shutdown leaves a zero yaw rate."""
    bearing0 = 0.25
    c = column_of(bearing0)
    box = f"[{c - 2},{SUBJECT_ROWS[0]},5,{SUBJECT_ROWS[1] - SUBJECT_ROWS[0]}]"
    node = procs.start("-c", blocked_run_code("orbit_policy.tracker_node"), "--ros-args",
                       "-p", "tracker:=appearance", "-p", "shot_start:=first_image",
                       "-p", f"operator_box:={box}")
    images = ros.node.create_publisher(Image, TOPICS["image"].absolute, TOPICS["image"].qos)
    odom = ros.node.create_publisher(Odometry, TOPICS["odom"].absolute, TOPICS["odom"].qos)
    spec = TOPICS["tracker_yaw_rate"]
    rates = record(ros, TwistStamped, spec.absolute, spec.qos)
    status = record(ros, DiagnosticArray, "/tracker/status", STATS_QOS)
    assert ros.spin_until(lambda: images.get_subscription_count() > 0
                          and odom.get_subscription_count() > 0
                          and ros.node.count_publishers(spec.absolute) > 0, START_TIMEOUT), \
        procs.output(node)
    rng = np.random.default_rng(0)
    yaw = 0.0

    def step(k: int, bearing: float | None) -> tuple[float, dict[str, str]]:
        """Image k with the subject at ``bearing`` from the heading: the commanded rate and
        the status of stamp k (the image is sent again until answered: best effort)."""
        ns = k * STEP_NS
        odom.publish(codecs.encode_odom(np.zeros(3), yaw, np.zeros(3), ns))
        frame = scene_image(rng, bearing)
        for _ in range(5):
            images.publish(codecs.encode_image(frame, ns))
            if ros.spin_until(lambda: any(codecs.stamp_ns(m) == ns for _, m in status), 2.0):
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
    code, log = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, log
    assert rates[-1][1].twist.angular.z == 0.0 and "blocked" not in log

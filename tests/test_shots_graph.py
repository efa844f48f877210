"""The graph carries the moving subject: a Chase of a walking subject flown by the sim and
teacher nodes in lockstep equals the in-process trajectory."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import TwistStamped

from orbit_mpc.teacher import MPCTeacher
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import ODOM_FRAME, STEP_NS, TOPICS
from orbit_sim.env import OrbitEnv
from orbit_sim.metrics import EpisodeMetrics
from orbit_sim.scene import load_scene, scene_to_toml
from tests.test_graph import RUN_TIMEOUT, START_TIMEOUT, launch, observed_start, record

STEPS = 40
SCENE = Path(__file__).resolve().parents[1] / "orbit_sim/scenes/shots/chase/walking_boxes.toml"


def test_the_graph_chases_a_walking_subject_like_in_process(tmp_path: Path, procs, ros,
                                                            ros_domain: int) -> None:
    scene = dataclasses.replace(load_scene(SCENE), max_steps=STEPS, calibration=None)
    path = tmp_path / "chase.toml"
    path.write_text(scene_to_toml(scene))
    start = tuple(scene.starts[0])
    summary = tmp_path / "summary.json"
    twists = record(ros, TwistStamped, "/ground_truth/target_twist",
                    TOPICS["target_twist"].qos)
    proc = launch(procs, ros_domain, "teacher", "--set", f"sim.scene={path}",
                  "--set", f"teacher.scene={path}", "--set", "sim.mode=lockstep",
                  "--set", "sim.lockstep_settle=2.0", *observed_start(ros, "teacher"),
                  "--set", f"sim.start={start[0]},{start[1]}", "--steps", str(STEPS),
                  "--summary", str(summary))
    assert ros.spin_until(lambda: proc.poll() is not None, RUN_TIMEOUT + START_TIMEOUT)
    ros.spin_for(0.5)
    code, out = procs.wait(proc, 10)
    assert code == 0, out
    run = json.loads(summary.read_text())
    assert run["steps"] == STEPS and run["bad_cmds"] == 0
    graph = run["episodes"][0]

    env = OrbitEnv(str(path))
    teacher = MPCTeacher.for_scene(env.scene)
    _, info = env.reset(seed=0, options={"start": start})
    metrics = EpisodeMetrics(env.scene)
    metrics.add(info)
    velocity = {0: info["ground_truth"].target_velocity}
    for _ in range(STEPS):
        _, _, terminated, truncated, info = env.step(teacher.act(info["ground_truth"]))
        metrics.add(info)
        velocity[info["ground_truth"].step] = info["ground_truth"].target_velocity
        if terminated or truncated:
            break
    moved = np.linalg.norm(env.subject.state.position - np.array(scene.target.position))
    env.close()
    assert moved > 10.0  # the subject walked
    np.testing.assert_allclose(graph["positions"], np.array(metrics.positions), atol=1e-6)
    for key in ("mean_reward", "tracking_rmse_m", "visible_share", "collisions"):
        assert graph[key] == pytest.approx(metrics.summary()[key], rel=1e-6, abs=1e-9), key
    assert graph["tracking_rmse_m"] < 0.6
    first = graph["first_stamp_ns"]
    sent = {(codecs.stamp_ns(m) - first) // STEP_NS: codecs.decode_twist_stamped(m, ODOM_FRAME)
            for _, m in twists}
    assert len(sent) >= STEPS - 2  # the last twists may still be in flight
    for step, v in sent.items():
        assert v.tolist() == velocity[step].tolist(), step  # the twist the teacher joins

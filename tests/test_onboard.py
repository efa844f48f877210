"""The policy node as on the companion computer: simulator, MPC, trainer and bag modules
blocked from import, a cleared environment, and ``orbit launch fly --split``."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image

from orbit_cli.launch import blocked_run_code, import_blocker_code, split_env
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import STEP_NS, TOPICS
from orbit_policy.export import export_policy
from tests.conftest import TAG_VAR, tagged_pids
from tests.test_export import make_checkpoint

START_TIMEOUT = 90.0
RUN_TIMEOUT = 180.0
CANARY = "SIM_SIDE_ONLY_CANARY"  # no ORBIT_/ROS_ prefix: split must drop it


def test_blocker_refuses_simulator_imports() -> None:
    out = subprocess.run([sys.executable, "-c", blocked_run_code("orbit_sim.env")],
                         capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).parents[1])
    assert out.returncode != 0
    assert "orbit_sim is blocked" in out.stderr
    assert split_env({"ROS_DOMAIN_ID": "3", "PATH": "/bin", "DISPLAY": ":0", "FOO": "1"}) == {
        "ROS_DOMAIN_ID": "3", "PATH": "/bin"}


@pytest.mark.parametrize("module", ["orbit_policy.tracker_node", "orbit_policy.bridge_node",
                                    "orbit_policy.shield_node"])
def test_the_other_onboard_nodes_import_without_the_simulator(module: str) -> None:
    """The nodes beside the policy's (the DDS tests run them blocked too: tests/test_tracker.py,
    tests/test_bridge.py)."""
    out = subprocess.run([sys.executable, "-c", f"{import_blocker_code()}\nimport {module}"],
                         capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).parents[1])
    assert out.returncode == 0, out.stderr


@pytest.mark.parametrize(("backend", "shot_lag"), [("torch", False), ("onnx", False),
                                                   ("onnx", True)])
def test_onboard_policy_node_answers_an_image(tmp_path: Path, procs, ros, backend: str,
                                              shot_lag: bool) -> None:
    """A shot-lag policy also needs /odom, the drone's own heading, which a flight controller
    stamps apart from the camera (here 17 ms before each image)."""
    ckpt = make_checkpoint(tmp_path / "p.safetensors",
                           inputs=("image", "shot_lag") if shot_lag else ("image",))
    model = ckpt
    if backend != "torch":
        model = tmp_path / f"policy.{backend}"
        rng = np.random.default_rng(1)
        export_policy(ckpt, backend, model, rng.integers(0, 256, (2, 84, 84, 3), np.uint8))
    procs.env = split_env(procs.env)
    node = procs.start("-c", blocked_run_code("orbit_policy.node"), "--ros-args",
                       "-p", f"checkpoint:={model}", "-p", f"backend:={backend}",
                       "-p", "shot_start:=first_image", "-p", "shot_omega:=0.3",
                       "-p", "cmd_vel_topic:=/cmd_vel")
    pub = ros.node.create_publisher(Image, "/camera/image_raw", TOPICS["image"].qos)
    odom = ros.node.create_publisher(Odometry, "/odom", TOPICS["odom"].qos)
    cmds: list[Twist] = []
    ros.node.create_subscription(Twist, "/cmd_vel", cmds.append, TOPICS["cmd_vel"].qos)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and
                          ros.node.count_publishers("/cmd_vel") > 0, START_TIMEOUT), \
        procs.output(node)
    rng = np.random.default_rng(0)
    for k in range(1, 6):  # sensor QoS is best effort: resend (new stamp) until answered
        odom.publish(codecs.encode_odom(np.zeros(3), 0.1 * k, np.zeros(3),
                                        k * STEP_NS - 17_000_000))
        pub.publish(codecs.encode_image(rng.integers(0, 256, (84, 84, 3), np.uint8), k * STEP_NS))
        if ros.spin_until(lambda: any(c.linear.x or c.linear.y for c in cmds), 3.0):
            break  # (a command lost to discovery leaves the failsafe's zero first)
    assert any(c.linear.x or c.linear.y for c in cmds), procs.output(node)
    node.send_signal(signal.SIGINT)
    assert ros.spin_until(lambda: node.poll() is not None, 15.0), procs.output(node)
    code, out = procs.wait(node, 5)
    assert code == 0, out
    assert f"backend {backend}" in out and "blocked" not in out
    assert ("shot omega 0.3000 rad/s" in out) == shot_lag, out


def split_process(tag: str, module: str = "orbit_policy.node") -> dict | None:
    """Pid, process group and environment of the split node of ``module``, if it runs."""
    for pid in tagged_pids(tag):
        with contextlib.suppress(OSError, ProcessLookupError):
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            if b"OnboardImportBlocker" in cmdline and module.encode() in cmdline:
                raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
                env = dict(e.decode().split("=", 1) for e in raw if b"=" in e)
                return {"pid": pid, "pgid": os.getpgid(pid), "env": env}
    return None


def test_launch_fly_split(tmp_path: Path, procs, ros_domain: int) -> None:
    """The compose scenario on one host: sim in the launcher's graph, the policy node split
    off (own group, cleared environment, no sim imports) on an ONNX artifact."""
    model = tmp_path / "policy.onnx"
    export_policy(make_checkpoint(tmp_path / "p.safetensors"), "onnx", model,
                  np.zeros((1, 84, 84, 3), np.uint8))
    summary = tmp_path / "summary.json"
    procs.env[CANARY] = "1"
    launcher = procs.start("-m", "orbit_cli.launch", "fly", "--split", "--no-status",
                           "--domain-id", str(ros_domain), "--set", f"policy.checkpoint={model}",
                           "--set", "policy.backend=onnx",
                           "--set", "sim.mode=lockstep", "--set", "sim.lockstep_settle=2.0",
                           "--steps", "20", "--summary", str(summary))
    seen = None
    deadline = time.monotonic() + RUN_TIMEOUT
    while launcher.poll() is None and time.monotonic() < deadline:
        seen = seen or split_process(procs.env[TAG_VAR])
        time.sleep(0.2)
    code, out = procs.wait(launcher, 10)
    assert code == 0, out
    assert seen is not None, out
    assert seen["pgid"] == seen["pid"] != os.getpgrp()  # own group, not the launcher's
    assert seen["env"]["ROS_DOMAIN_ID"] == str(ros_domain)
    assert CANARY not in seen["env"] and "PYTHONPATH" in seen["env"]
    run = json.loads(summary.read_text())
    assert run["steps"] == 20 and run["bad_cmds"] == 0

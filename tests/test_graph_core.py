"""The graph core: the ROS-free cores import without rclpy or any message package."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from orbit_cli.launch import import_blocker_code

REPO = Path(__file__).resolve().parents[1]
ROS_MODULES = ("builtin_interfaces", "diagnostic_msgs", "geometry_msgs", "nav_msgs",
               "rcl_interfaces", "rclpy", "rosgraph_msgs", "sensor_msgs", "std_msgs", "std_srvs",
               "tf2_msgs", "visualization_msgs")
"""rclpy and every message package the graph uses."""


def core_modules() -> list[str]:
    """Every module of orbit_sim, orbit_mpc, orbit_policy and orbit_trainer but the nodes, the
    suite, and the ROS-free part of orbit_msgs_py."""
    modules = []
    for package in ("orbit_sim", "orbit_mpc", "orbit_policy", "orbit_trainer"):
        for path in sorted((REPO / package).glob("*.py")):
            name = package if path.stem == "__init__" else f"{package}.{path.stem}"
            if not path.stem.endswith("node"):
                modules.append(name)
    return [*modules, "orbit_cli.suite", "orbit_msgs_py.names", "orbit_msgs_py.frames",
            "orbit_msgs_py.stamp_join", "orbit_msgs_py.validate", "orbit_msgs_py.cdr",
            "orbit_msgs_py.bag_reader"]


def import_blocked(modules: list[str]) -> dict[str, str]:
    """Module -> '' when it imports in a fresh interpreter with :data:`ROS_MODULES`
    blocked, else the error."""
    code = import_blocker_code(ROS_MODULES) + (
        "import importlib, json\n"
        "errors = {}\n"
        f"for m in {modules!r}:\n"
        "    try:\n"
        "        importlib.import_module(m)\n"
        "        errors[m] = ''\n"
        "    except Exception as exc:\n"
        "        errors[m] = f'{type(exc).__name__}: {exc}'\n"
        "print(json.dumps(errors))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.splitlines()[-1])


def test_ros_free_cores_import_without_rclpy():
    modules = core_modules()
    assert {"orbit_trainer.assembly", "orbit_trainer.from_bag", "orbit_sim.env",
            "orbit_sim.episode_runner", "orbit_mpc.teacher", "orbit_policy.shot",
            "orbit_cli.suite"} <= set(modules)
    assert not [m for m in modules if m.endswith("node")]
    errors = import_blocked(modules)
    assert set(errors) == set(modules)
    assert {m: e for m, e in errors.items() if e} == {}


def test_the_blocker_blocks():
    errors = import_blocked(["orbit_msgs_py.contract", "orbit_msgs_py.codecs",
                             "orbit_msgs_py.bag", "orbit_policy.node"])
    assert all("is blocked" in e for e in errors.values()), errors


def test_the_ros_free_topic_names_and_types_are_the_contracts():
    from orbit_msgs_py.contract import TOPICS
    from orbit_msgs_py.names import TOPIC_NAMES, TOPIC_TYPES

    assert {role: spec.name for role, spec in TOPICS.items()} == TOPIC_NAMES
    assert {role: spec.type_name for role, spec in TOPICS.items()} == TOPIC_TYPES


def test_the_default_step_is_the_default_scenes_dt():
    from orbit_msgs_py.names import STEP_NS, STEP_S
    from orbit_policy.shield import ShieldConfig
    from orbit_sim.scene import load_scene

    dt = load_scene("paper", calibrated=False).dt
    assert round(dt * 1e9) == STEP_NS
    assert dt == STEP_S == ShieldConfig().period


def test_launch_gives_the_scene_step_to_the_nodes_without_a_scene(tmp_path):
    from orbit_cli.launch import apply_overrides, load_profile, set_step_period

    scene = tmp_path / "fast.toml"
    text = (REPO / "orbit_sim/scenes/paper.toml").read_text()
    assert "\ndt = 0.4\n" in text
    scene.write_text(text.replace("\ndt = 0.4\n", "\ndt = 0.25\n"))
    profile = load_profile("fly")
    apply_overrides(profile, [f"sim.scene={scene}", "shield.period=0.3"])
    set_step_period(profile)
    assert profile.node("policy").params["frame_period"] == 0.25
    assert profile.node("shield").params["period"] == 0.3  # an explicit value stays
    assert profile.node("shield").params["future_tolerance"] == 0.25  # one sim step
    assert "frame_period" not in profile.node("sim").params

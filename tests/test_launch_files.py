"""The ROS 2 packaging: launch/<profile>.launch.py against the YAML profiles (parsed with
``ast``: launch and launch_ros are not installed here) and package.xml against the code."""

from __future__ import annotations

import ast
import re
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from orbit_cli import launch_files
from orbit_cli.launch import REPO_ROOT, load_profile, profile_names, set_start_barrier

PACKAGE_XML = REPO_ROOT / "package.xml"


def launch_nodes(path: Path) -> list[dict]:
    """The keyword arguments of every ``Node(...)`` call of a launch file, as literals (the
    ``on_exit`` action as the name of the action class)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    functions = [n.name for n in tree.body if isinstance(n, ast.FunctionDef)]
    assert functions == ["generate_launch_description"], functions
    nodes = []
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and getattr(call.func, "id", None) == "Node":
            kwargs = {}
            for kw in call.keywords:
                if isinstance(kw.value, ast.Call):
                    kwargs[kw.arg] = kw.value.func.id
                else:
                    kwargs[kw.arg] = ast.literal_eval(kw.value)
            nodes.append(kwargs)
    return nodes


@pytest.mark.parametrize("name", profile_names())
def test_launch_file_starts_the_profile_nodes_with_its_parameters(name: str) -> None:
    path = launch_files.launch_path(name)
    assert path.is_file(), f"{path} missing: run python -m orbit_cli.launch_files"
    profile = load_profile(name)
    set_start_barrier(profile)  # what orbit launch adds: the sim's start-up barrier
    scripts = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    nodes = launch_nodes(path)
    assert len(nodes) == len(profile.nodes)
    for spec, node in zip(profile.nodes, nodes, strict=True):
        assert node["package"] == "orbit"
        assert scripts[node["executable"]] == f"{spec.module}:main", (spec.name, node)
        assert node["name"] == node["executable"].replace("-", "_")
        assert node["parameters"] == [spec.params], spec.name
        assert node["on_exit"] == "Shutdown"
    sim = nodes[[s.name for s in profile.nodes].index("sim")]
    assert "wait_for_subscribers" in sim["parameters"][0]


def test_launch_files_are_generated_and_current(tmp_path: Path) -> None:
    assert launch_files.stale() == []
    assert launch_files.main(["--check"]) == 0
    written = launch_files.write_all(tmp_path)
    assert sorted(p.name for p in written) == sorted(
        p.name for p in (REPO_ROOT / "launch").glob("*.launch.py"))
    assert all(p.read_text() == launch_files.launch_path(p.name.split(".")[0]).read_text()
               for p in written)
    edited = tmp_path / "fly.launch.py"
    edited.write_text(edited.read_text().replace("'realtime'", "'lockstep'"))
    assert launch_files.stale(tmp_path) == ["fly"]
    assert "'sim exited'" in edited.read_text()


def test_an_unknown_module_has_no_executable(tmp_path: Path) -> None:
    profile = tmp_path / "odd.yaml"
    profile.write_text("nodes:\n  sim:\n    module: orbit_sim.node\n"
                       "  x:\n    module: orbit_sim.env\n")
    with pytest.raises(ValueError, match=r"orbit_sim\.env has no console script"):
        launch_files.render(load_profile(str(profile)))


def test_package_xml_is_format_3_ament_python_with_every_imported_interface() -> None:
    root = ET.parse(PACKAGE_XML).getroot()
    assert root.tag == "package" and root.get("format") == "3"
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    assert root.findtext("name") == launch_files.PACKAGE
    assert root.findtext("version") == project["version"]
    assert root.findtext("license") == project["license"]["text"]
    assert root.findtext("export/build_type") == "ament_python"
    depends = {e.text for e in root.findall("exec_depend")}
    imported = set()
    interface_import = re.compile(r"^\s*from (\w+)\.(?:msg|srv|action) import \(?\s*[A-Z]",
                                  re.MULTILINE)  # message classes, not rosidl's tools
    for source in REPO_ROOT.glob("orbit_*/**/*.py"):
        imported |= set(interface_import.findall(source.read_text()))
    assert "sensor_msgs" in imported and "std_srvs" in imported
    assert {"rclpy", "launch", "launch_ros"} | imported <= depends, imported - depends
    rosdep = {"cv2": "python3-opencv", "numpy": "python3-numpy", "yaml": "python3-yaml"}
    python_import = re.compile(rf"^\s*(?:import|from) ({'|'.join(rosdep)})\b", re.MULTILINE)
    used = set()
    for source in REPO_ROOT.glob("orbit_*/**/*.py"):
        used |= set(python_import.findall(source.read_text()))
    assert used == set(rosdep) and {rosdep[m] for m in used} <= depends, used
    assert (REPO_ROOT / "resource" / launch_files.PACKAGE).is_file()  # the ament index marker

"""Shared fixtures: an isolated ROS domain per test, a test-side rclpy node, node processes.

Every ROS test runs on loopback only (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a domain
id that no other run on this machine holds at the same time (a file lock per id, see
:func:`orbit_cli.launch.reserve_domain_id`). Processes started through :class:`Processes`
carry a per-test tag in their environment, so the fixture can find and kill any process the
test left behind, including grandchildren started by the launcher, and fail the test.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from orbit_sim.scene import SCENES_DIR, calibration_path

REPO = Path(__file__).resolve().parents[1]
TAG_VAR = "ORBIT_TEST_TAG"


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A reserved ROS domain id, exported with LOCALHOST discovery for this test."""
    from orbit_cli.launch import reserve_domain_id

    domain, lock = reserve_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # UDP on loopback only: Fast DDS's shared-memory transport keeps port segments in /dev/shm
    # that the tests' SIGKILLed processes leave behind; they are the suspected cause of one
    # full run in which the teacher never heard the sim (domain 72's stale ports were there).
    monkeypatch.setenv("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
    # The test's own participants get the Fast DDS defaults run() gives every node (heartbeats
    # every 100 ms), so a test-side reliable writer is acknowledged as fast as a node's.
    from orbit_msgs_py.runtime import FASTDDS_PROFILE, FASTDDS_PROFILE_ENV

    if FASTDDS_PROFILE_ENV not in os.environ:
        monkeypatch.setenv(FASTDDS_PROFILE_ENV, str(FASTDDS_PROFILE))
    with lock:
        yield domain


class RosHarness:
    """A test-side rclpy node in its own context, with a bounded spin helper."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("orbit_test", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``predicate()`` is true or ``timeout`` seconds passed; its last value."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def spin_for(self, seconds: float) -> None:
        """Process messages for ``seconds``."""
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        self.node.destroy_node()
        self.executor.shutdown()
        self._rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros(ros_domain: int) -> Iterator[RosHarness]:
    """The test's own rclpy node on the test's domain."""
    harness = RosHarness(ros_domain)
    yield harness
    harness.close()


def tagged_pids(tag: str) -> list[int]:
    """Pids of live processes whose environment carries ``ORBIT_TEST_TAG=tag``."""
    needle = f"{TAG_VAR}={tag}".encode()
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        with contextlib.suppress(OSError):
            if needle in (entry / "environ").read_bytes().split(b"\0"):
                stat = (entry / "stat").read_text()
                if stat.rsplit(")", 1)[1].split()[0] != "Z":
                    pids.append(int(entry.name))
    return pids


class Processes:
    """Starts tagged subprocesses (nodes, the CLI), each logging to a file; cleans up."""

    def __init__(self, tag: str, log_dir: Path) -> None:
        self.tag = tag
        self.log_dir = log_dir
        self.procs: list[subprocess.Popen[str]] = []
        self.logs: dict[int, Path] = {}
        self.env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
        self.env[TAG_VAR] = tag
        self.env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)

    def start(self, *args: str, **kwargs: Any) -> subprocess.Popen[str]:
        """``python ARGS`` with the test's environment; stdout and stderr go to a log file."""
        log = self.log_dir / f"proc{len(self.procs)}.log"
        with log.open("w") as out:
            proc = subprocess.Popen([sys.executable, *args], env=self.env, cwd=REPO, text=True,
                                    stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.STDOUT, **kwargs)
        self.procs.append(proc)
        self.logs[proc.pid] = log
        return proc

    def output(self, proc: subprocess.Popen[str]) -> str:
        """Everything the process wrote so far."""
        return self.logs[proc.pid].read_text(errors="replace")

    def wait(self, proc: subprocess.Popen[str], timeout: float) -> tuple[int, str]:
        """Exit code and output of a process, killing it after ``timeout`` seconds."""
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
            raise AssertionError(f"process did not exit within {timeout} s; output:\n"
                                 f"{self.output(proc)}") from None
        return proc.returncode, self.output(proc)

    def stop(self, proc: subprocess.Popen[str], sig: int, ros: RosHarness,
             timeout: float) -> tuple[int, str]:
        """Send ``sig``, keep spinning ``ros`` until the process exits (so its final messages
        arrive), and return its exit code and output."""
        proc.send_signal(sig)
        assert ros.spin_until(lambda: proc.poll() is not None, timeout), self.output(proc)
        ros.spin_for(0.3)
        return self.wait(proc, 5)

    def node(self, module: str, *ros_args: str) -> subprocess.Popen[str]:
        """A node process ``python -m MODULE --ros-args ROS_ARGS``."""
        return self.start("-m", module, "--ros-args", *ros_args)

    def leftovers(self) -> list[int]:
        """Tagged processes still alive."""
        return tagged_pids(self.tag)

    def cleanup(self) -> list[int]:
        """Kill whatever is left (own processes and tagged descendants); what was left."""
        left = self.leftovers()
        for pid in left:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=5)
        return left


@pytest.fixture
def procs(ros_domain: int, tmp_path: Path) -> Iterator[Processes]:
    """Process starter for the test; fails the test if a process outlives it."""
    del ros_domain
    log_dir = tmp_path / "logs"
    log_dir.mkdir()
    registry = Processes(uuid.uuid4().hex, log_dir)
    yield registry
    left = registry.cleanup()
    assert not left, f"processes left behind (killed now): {left}"


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Torch on one core, as onboard and next to the simulator (the libraries leave threads
    to their callers)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def short_scene_file(tmp_path: Path, max_steps: int) -> Path:
    """The paper scene with ``max_steps``-step episodes (and its calibration), in tmp_path."""
    src = SCENES_DIR / "paper.toml"
    text = src.read_text().replace("max_steps = 100", f"max_steps = {max_steps}")
    assert f"max_steps = {max_steps}\n" in text
    path = tmp_path / "short.toml"
    path.write_text(text)
    shutil.copy(calibration_path(src), calibration_path(path))
    return path


@pytest.fixture
def tiny_suite(tmp_path: Path) -> Path:
    """Two scenes of the dev suite, ``open14`` and ``radius4`` (4 + 3 episodes), in tmp_path."""
    folder = tmp_path / "suite"
    folder.mkdir()
    for name in ("open14.toml", "radius4.toml"):
        shutil.copy(SCENES_DIR / "suite" / name, folder / name)
    return folder


@pytest.fixture
def short_scene(tmp_path: Path) -> Path:
    """The paper scene with 12-step episodes."""
    return short_scene_file(tmp_path, 12)

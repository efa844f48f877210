"""``orbit launch PROFILE``: start a node graph from a profile, one process per node.

A profile (``orbit_cli/profiles/<name>.yaml``) is data: a description, the node whose normal
exit ends the run (``until``), and the nodes in start order, each with its module (started
as ``python -m MODULE --ros-args --params-file FILE``, so no install is needed) and its
parameters. ``--set node.param=value`` overrides a parameter (the value is read as YAML),
``--steps N`` sets ``sim.max_steps`` and ``--summary PATH`` sets ``sim.summary_path``.
``--record PATH`` adds the recorder (orbit_msgs_py.recorder, sim time, every contract topic)
as node ``recorder``, started first and stopped last; PATH is a rosbag2 directory, or a bare
file when it ends in ``.mcap``.

The sim's start-up barrier (parameter ``wait_for_subscribers``, unless the profile or
``--set`` gives it) is the number of launched nodes that subscribe to the camera image: the
policy and trainer nodes, and a recorder that records the image. They subscribe once their
imports and checkpoint are loaded, so the sim starts its clock and step 0 only when they are
ready and a recorder sees the whole run, in both modes. When a launched node flies (the
policy, the trainer, the teacher with ``fly``), the sim also waits for its /cmd_vel publisher
(``wait_for_command``), so that the answer to step 0 is not lost. ``--split`` changes
nothing here: the split policy node is still started by this launcher. A consumer started
elsewhere (another container or machine) is not counted; set ``sim.wait_for_subscribers`` to
the total then.

Every process gets ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (LOCALHOST unless
told otherwise) and its own process group, so a Ctrl-C reaches the launcher only. On Linux each
node also gets SIGTERM when the launcher dies, even of SIGKILL (``PR_SET_PDEATHSIG``), so no
node outlives it; the nodes are forked from the main thread, as that signal fires when the
forking *thread* ends. ``--split``
runs the policy node (module ``orbit_policy.node``) and the camera-yaw tracker
(``orbit_policy.tracker_node``) as on the companion computer: with a
cleared environment (ROS/DDS/``ORBIT_*`` variables, ``PATH``, ``HOME``, ``LANG`` and the Python
path only) and with the simulator, MPC, trainer and bag modules blocked from import, so they
can only talk to the sim over DDS. The
launcher is itself a small rclpy observer: it prints a live status line from
``/orbit/step_info``, ``/orbit/reward`` and the nodes' stats topics, and forwards each node's
output prefixed with its name. The run ends on Ctrl-C/SIGTERM, when the ``until`` node exits,
or when any other node dies (its exit code and last lines are reported). Nodes are then
stopped in reverse start order with SIGINT (SIGTERM, then SIGKILL, if they hang: after
``STOP_TIMEOUT_S``, the trainer, which checkpoints on shutdown, after its own
``STOP_TIMEOUTS_S``). The exit
code is 0 when the run ended normally and every node shut down cleanly, 1 otherwise and 2 for
a bad profile or option.
"""

from __future__ import annotations

import argparse
import ctypes
import fcntl
import importlib.machinery
import importlib.util
import math
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

PROFILES_DIR = Path(__file__).parent / "profiles"
REPO_ROOT = Path(__file__).resolve().parents[1]
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF")
LOG_LINES = 30
STOP_TIMEOUT_S = 5.0
"""How long a node may take to shut down after SIGINT before it gets SIGTERM (a second signal,
which ends it at once) unless :data:`STOP_TIMEOUTS_S` gives its module longer."""
KILL_TIMEOUT_S = 2.0
STATUS_PERIOD_S = 0.25
STATUS_PERIOD_PLAIN_S = 5.0
STATUS_TOPICS = ("orbit/step_info", "orbit/reward", "orbit/sim_stats", "teacher/stats",
                 "policy/stats")
"""What the status line reads, resolved in the graph's namespace."""
SIM_MODULE = "orbit_sim.node"
TRACKER_MODULE = "orbit_policy.tracker_node"
"""Gets the sim's camera and its tracker (``CameraConfig.tracker_config``) as parameters."""
RECORDER_MODULE = "orbit_msgs_py.recorder"
IMAGE_SUBSCRIBERS = ("orbit_policy.node", "orbit_trainer.node", TRACKER_MODULE)
"""Modules whose node always subscribes to the camera image (the recorder: see its topics)."""
COMMAND_PUBLISHERS = ("orbit_policy.node", "orbit_trainer.node", "orbit_policy.shield_node")
"""Modules whose node publishes ``cmd_vel`` in the graph's namespace (unless its
``cmd_vel_topic`` names another topic, as the policy's does behind the shield)."""
CMD_VEL_TOPICS = ("/cmd_vel", "cmd_vel")
DEFAULT_CMD_TOPICS = {"orbit_policy.node": "policy/cmd_vel"}
"""A command publisher's ``cmd_vel_topic`` when the profile sets none (else ``cmd_vel``): the
policy's is the shield's input."""
TEACHER_MODULE = "orbit_mpc.node"
TRAINER_MODULE = "orbit_trainer.node"
SHIELD_MODULE = "orbit_policy.shield_node"
"""The teacher publishes /cmd_vel only with its parameter ``fly`` true."""
STOP_TIMEOUTS_S = {TRAINER_MODULE: 300.0}
"""Per-module shutdown time after SIGINT, where :data:`STOP_TIMEOUT_S` is too short: the
trainer writes its checkpoint on shutdown, replay buffer included (``buffer.npz``, GBs for a
long run)."""
PERIOD_PARAMS = {"orbit_policy.node": ("frame_period",),
                 "orbit_policy.shield_node": ("period", "future_tolerance")}
"""The step-period parameters of the nodes that do not load the scene (the shield's
``future_tolerance`` is one sim step)."""



class LaunchError(Exception):
    """A profile or an option is invalid; the text says why."""


@dataclass
class NodeSpec:
    """One node of a profile: its name in the profile, module and parameters."""

    name: str
    module: str
    params: dict[str, Any] = field(default_factory=dict)
    namespace: str = ""
    """Relative to the launch's namespace ("": the launch's own), e.g. ``drone1``."""


@dataclass
class Profile:
    """A named node graph."""

    name: str
    description: str
    until: str
    nodes: list[NodeSpec]
    also_until: tuple[str, ...] = ()
    """Other nodes whose clean exit ends the run too (the copies of ``until``, --graphs)."""

    def node(self, name: str) -> NodeSpec:
        """The node called ``name``."""
        for spec in self.nodes:
            if spec.name == name:
                return spec
        raise LaunchError(f"profile {self.name!r} has no node {name!r} "
                          f"(nodes: {', '.join(n.name for n in self.nodes)})")


def profile_names() -> list[str]:
    """The profiles shipped in ``orbit_cli/profiles``."""
    return sorted(p.stem for p in PROFILES_DIR.glob("*.yaml"))


def load_profile(name: str) -> Profile:
    """Read a profile by name (or from a YAML path) and check its structure."""
    path = Path(name) if name.endswith((".yaml", ".yml")) else PROFILES_DIR / f"{name}.yaml"
    if not path.is_file():
        raise LaunchError(f"no profile {name!r} (available: {', '.join(profile_names())})")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise LaunchError(f"{path}: not valid YAML ({exc})") from None
    nodes = data.get("nodes")
    if not isinstance(nodes, dict) or not nodes:
        raise LaunchError(f"{path}: 'nodes' must map node names to {{module, params}}")
    specs = []
    for node_name, body in nodes.items():
        if not isinstance(body, dict) or not isinstance(body.get("module"), str):
            raise LaunchError(f"{path}: node {node_name!r} needs a 'module'")
        params = body.get("params") or {}
        if not isinstance(params, dict):
            raise LaunchError(f"{path}: params of node {node_name!r} must be a mapping")
        specs.append(NodeSpec(str(node_name), body["module"], dict(params)))
    profile = Profile(path.stem, str(data.get("description", "")),
                      str(data.get("until", specs[0].name)), specs)
    profile.node(profile.until)
    return profile


def apply_overrides(profile: Profile, sets: list[str], steps: int | None = None,
                    summary: str | None = None) -> None:
    """Apply ``--set node.param=value`` (YAML values), ``--steps`` and ``--summary``."""
    for item in sets:
        key, sep, text = item.partition("=")
        node_name, dot, param = key.partition(".")
        if not (sep and dot and node_name and param):
            raise LaunchError(f"--set {item!r}: expected node.param=value")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise LaunchError(f"--set {item!r}: value is not YAML ({exc})") from None
        if value is None:
            raise LaunchError(f"--set {item!r}: empty value (use '' for an empty string)")
        profile.node(node_name).params[param] = value
    if steps is not None:
        profile.node("sim").params["max_steps"] = int(steps)
    if summary:
        profile.node("sim").params["summary_path"] = str(Path(summary).resolve())


def add_recorder(profile: Profile, path: str) -> None:
    """Add node ``recorder`` writing ``path``, first in start order (so stopped last)."""
    if any(spec.name == "recorder" for spec in profile.nodes):
        raise LaunchError(f"profile {profile.name!r} already has a node 'recorder'")
    profile.nodes.insert(0, NodeSpec("recorder", RECORDER_MODULE, {
        "path": str(Path(path).resolve()), "use_sim_time": True}))


def subscribes_image(spec: NodeSpec) -> bool:
    """Whether the node subscribes to the camera image (a recorder: unless its ``topics``
    leave the image out)."""
    if spec.module in IMAGE_SUBSCRIBERS:
        return True
    if spec.module != RECORDER_MODULE:
        return False
    from orbit_msgs_py.contract import TOPICS
    from orbit_msgs_py.recorder import split_topics

    try:
        return TOPICS["image"] in split_topics(str(spec.params.get("topics") or ""))[0]
    except ValueError:
        return False  # the recorder itself will refuse to start, naming the topic


def publishes_command(spec: NodeSpec) -> bool:
    """Whether the node flies the UAV: publishes /cmd_vel (the teacher only with ``fly``)."""
    if spec.module == TEACHER_MODULE:
        return spec.params.get("fly") is True
    return (spec.module in COMMAND_PUBLISHERS
            and spec.params.get("cmd_vel_topic", DEFAULT_CMD_TOPICS.get(spec.module, "cmd_vel"))
            in CMD_VEL_TOPICS)


def set_start_barrier(profile: Profile) -> None:
    """Make each sim wait for the profile's image subscribers (``wait_for_subscribers``) and,
    when a launched node flies, for its /cmd_vel publisher (``wait_for_command``), unless the
    profile or an override sets them."""
    count = sum(subscribes_image(spec) for spec in profile.nodes)
    flies = any(publishes_command(spec) for spec in profile.nodes)
    for spec in profile.nodes:
        if spec.module == SIM_MODULE:
            spec.params.setdefault("wait_for_subscribers", count)
            spec.params.setdefault("wait_for_command", flies)


def set_step_period(profile: Profile) -> None:
    """Give the nodes that do not load the scene (:data:`PERIOD_PARAMS`) the ``dt`` of the
    sim's scene, and the tracker node the scene's camera and tracker with that ``dt`` as its
    frame period, unless the profile or an override sets them."""
    sims = [spec for spec in profile.nodes if spec.module == SIM_MODULE]
    if not sims:
        return
    from orbit_sim.scene import SceneError, load_scene

    scene = str(sims[0].params.get("scene", "paper"))
    try:
        scene_cfg = load_scene(scene, calibrated=False)
    except (SceneError, OSError) as exc:
        raise LaunchError(f"sim.scene {scene!r}: {exc}") from None
    dt = scene_cfg.dt
    from orbit_policy.tracker import tracker_parameters

    camera = tracker_parameters(scene_cfg.camera.tracker_config(dt))
    for spec in profile.nodes:
        for name in PERIOD_PARAMS.get(spec.module, ()):
            spec.params.setdefault(name, dt)
        if spec.module == TRACKER_MODULE:
            for name, value in camera.items():
                spec.params.setdefault(name, value)


def set_lockstep_resend(profile: Profile) -> None:
    """Behind a LiDAR shield, make a lockstep sim re-publish an unanswered step within half
    the shield's ``scan_timeout`` (unless the profile or an override sets
    ``lockstep_resend``): the shield ages its scan by arrival as well as by stamp, and the
    sim's clock stands still while it waits, so a slower re-send would have the shield's
    hover flown through a slow answer."""
    from orbit_policy.shield import ShieldConfig

    shields = [spec for spec in profile.nodes if spec.module == SHIELD_MODULE]
    if not shields:
        return
    timeout = min(float(spec.params.get("scan_timeout", ShieldConfig.scan_timeout))
                  for spec in shields)
    for spec in profile.nodes:
        if spec.module == SIM_MODULE and spec.params.get("mode") == "lockstep":
            spec.params.setdefault("lockstep_resend", timeout / 2)


def complete_params(profile: Profile) -> None:
    """The parameters the launcher derives from the whole profile, after the overrides: the
    start-up barrier, the step period and the lockstep re-send."""
    set_start_barrier(profile)
    set_step_period(profile)
    set_lockstep_resend(profile)


def replicate_graphs(profile: Profile, graphs: int) -> None:
    """``--graphs K``: K copies of every node but the trainer, copy i named ``<name>i`` in the
    namespace ``drone<i>``; the trainer learns from all of them (its ``graphs`` parameter). The
    run ends when a copy of ``until`` finishes."""
    if not any(spec.module == TRAINER_MODULE for spec in profile.nodes):
        raise LaunchError(f"--graphs: profile {profile.name!r} has no {TRAINER_MODULE} node")
    from orbit_msgs_py.names import GRAPH_NAMESPACE

    nodes = []
    for spec in profile.nodes:
        if spec.module == TRAINER_MODULE:
            spec.params["graphs"] = graphs
            nodes.append(spec)
            continue
        nodes += [NodeSpec(f"{spec.name}{i}", spec.module, dict(spec.params),
                           GRAPH_NAMESPACE.format(i)) for i in range(1, graphs + 1)]
    if profile.node(profile.until).module != TRAINER_MODULE:
        profile.until, *rest = (f"{profile.until}{i}" for i in range(1, graphs + 1))
        profile.also_until = tuple(rest)
    profile.nodes = nodes


def module_exists(name: str) -> bool:
    """Whether module ``name`` can be imported, found without importing its packages."""
    top, *rest = name.split(".")
    spec = importlib.util.find_spec(top)
    for i in range(len(rest)):
        if spec is None or not spec.submodule_search_locations:
            return False
        full = ".".join([top, *rest[: i + 1]])
        spec = importlib.machinery.PathFinder.find_spec(full, spec.submodule_search_locations)
    return spec is not None


def check_modules(profile: Profile) -> None:
    """Fail early, and clearly, when a node's module does not exist (e.g. the trainer)."""
    for spec in profile.nodes:
        if not module_exists(spec.module):
            raise LaunchError(f"profile {profile.name!r}: node {spec.name!r} needs module "
                              f"{spec.module}, which is not available in this installation")


def node_env(domain_id: int, discovery: str, base: dict[str, str] | None = None,
             ) -> dict[str, str]:
    """The environment of a node process: domain, discovery range, unbuffered, repo on path."""
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH"))
                                        if p)
    return env


POLICY_MODULE = "orbit_policy.node"
SPLIT_MODULES = (POLICY_MODULE, TRACKER_MODULE)
"""The onboard nodes ``--split`` runs as on the companion computer: the policy and the camera-yaw
tracker."""
ONBOARD_BLOCKED = ("casadi", "gymnasium", "mcap", "orbit_mpc", "orbit_sim", "orbit_trainer",
                   "pybullet")
"""Top-level modules the onboard policy node must not import (blocked by ``--split``)."""
SPLIT_ENV_PREFIXES = ("ROS_", "RMW_", "FASTDDS_", "FASTRTPS_", "RCUTILS_", "ORBIT_", "PYTHON")
SPLIT_ENV_KEYS = ("PATH", "HOME", "LANG", "LC_ALL", "LD_LIBRARY_PATH", "TMPDIR")
_BLOCKER = """\
import runpy, sys
class OnboardImportBlocker:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in {blocked!r}:
            raise ModuleNotFoundError(f"{{name}} is blocked in this process",
                                      name=name)
        return None
sys.meta_path.insert(0, OnboardImportBlocker())
"""


def import_blocker_code(blocked: tuple[str, ...] = ONBOARD_BLOCKED) -> str:
    """``python -c`` code that makes the top-level modules ``blocked`` unimportable."""
    return _BLOCKER.format(blocked=tuple(sorted(blocked)))


def blocked_run_code(module: str, blocked: tuple[str, ...] = ONBOARD_BLOCKED) -> str:
    """``python -c`` code that runs ``module`` as ``__main__`` with ``blocked`` unimportable."""
    return (import_blocker_code(blocked)
            + f"runpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n")


def split_env(env: dict[str, str]) -> dict[str, str]:
    """The part of a node environment the split policy node keeps."""
    return {k: v for k, v in env.items() if k in SPLIT_ENV_KEYS or k.startswith(SPLIT_ENV_PREFIXES)}


MAX_DOMAIN_ID = 232
DOMAIN_IDS = (*range(1, 102), *range(215, 233))
"""ROS domain ids whose Fast DDS ports stay clear of Linux's ephemeral range."""
LOCK_DIR = Path(tempfile.gettempdir())


def reserve_domain_id() -> tuple[int, IO[bytes]]:
    """A domain id no other orbit run on this machine holds, and the lock that holds it.

    Each id is guarded by an exclusive ``flock`` on ``orbit-ros-domain-<id>.lock`` in the temp
    directory; the search starts at a pid-dependent id. Keep the file open while the graph
    runs and close it to release the id.
    """
    start = os.getpid() % len(DOMAIN_IDS)
    for i in range(len(DOMAIN_IDS)):
        domain = DOMAIN_IDS[(start + i) % len(DOMAIN_IDS)]
        lock = open(LOCK_DIR / f"orbit-ros-domain-{domain}.lock", "wb")  # noqa: SIM115
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            continue
        return domain, lock
    raise LaunchError("every ROS domain id is held by another orbit run")


PR_SET_PDEATHSIG = 1
"""prctl(2) option: the signal a process gets when the thread that forked it ends."""


def die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes the child get SIGTERM when this process dies (Linux; None
    elsewhere). A parent that died before the child armed the signal makes it exit at once.
    Call it, and fork, from a thread that lives as long as the process (the main thread)."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl
    parent = os.getpid()

    def arm() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:
            os._exit(1)

    return arm


class Graph:
    """The processes of one profile: start, watch, stop in reverse order."""

    def __init__(self, profile: Profile, domain_id: int, discovery: str = "LOCALHOST",
                 split: bool = False, namespace: str = "/") -> None:
        self.profile = profile
        self.namespace = namespace
        self.env = node_env(domain_id, discovery)
        self.split = split
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.logs: dict[str, deque[str]] = {n.name: deque(maxlen=LOG_LINES)
                                            for n in profile.nodes}
        self.output: queue.Queue[tuple[str, str]] = queue.Queue()
        self._tmp = tempfile.TemporaryDirectory(prefix="orbit-launch-")
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        """Start every node (own process group, parameters in a params file, SIGTERM when
        the launcher dies: see :func:`die_with_parent`); from the main thread only."""
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("Graph.start forks the nodes from the main thread only: their "
                               "parent-death signal fires when the forking thread ends")
        preexec = die_with_parent()
        for spec in self.profile.nodes:
            params = Path(self._tmp.name) / f"{spec.name}.yaml"
            params.write_text(yaml.safe_dump({"/**": {"ros__parameters": spec.params}}))
            ros_args = ["--ros-args", "--params-file", str(params)]
            namespace = node_namespace(self.namespace, spec)
            if namespace != "/":
                ros_args += ["-r", f"__ns:={namespace}"]
            cmd, env = [sys.executable, "-m", spec.module, *ros_args], self.env
            if self.split and spec.module in SPLIT_MODULES:
                cmd = [sys.executable, "-c", blocked_run_code(spec.module), *ros_args]
                env = split_env(self.env)
            self.procs[spec.name] = subprocess.Popen(
                cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, text=True, bufsize=1, process_group=0,
                preexec_fn=preexec)
        for name, proc in self.procs.items():
            thread = threading.Thread(target=self._read, args=(name, proc), daemon=True)
            thread.start()
            self._threads.append(thread)

    def _read(self, name: str, proc: subprocess.Popen[str]) -> None:
        for line in proc.stdout:
            line = line.rstrip("\n")
            self.logs[name].append(line)
            self.output.put((name, line))

    def exited(self) -> tuple[str, int] | None:
        """The first node (in start order) that has exited, with its code, or None."""
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is not None:
                return name, code
        return None

    def stop(self) -> dict[str, int]:
        """Stop the running nodes in reverse start order; every node's exit code."""
        modules = {spec.name: spec.module for spec in self.profile.nodes}
        for name in reversed(list(self.procs)):
            proc = self.procs[name]
            grace = STOP_TIMEOUTS_S.get(modules[name], STOP_TIMEOUT_S)
            for sig, timeout in ((signal.SIGINT, grace), (signal.SIGTERM, KILL_TIMEOUT_S),
                                 (signal.SIGKILL, KILL_TIMEOUT_S)):
                if proc.poll() is not None:
                    break
                proc.send_signal(sig)
                try:
                    proc.wait(timeout)
                except subprocess.TimeoutExpired:
                    continue
        for thread in self._threads:
            thread.join(timeout=1.0)
        self._tmp.cleanup()
        return {name: proc.wait() for name, proc in self.procs.items()}

    def last_lines(self, name: str, n: int = 15) -> str:
        """The last ``n`` output lines of a node, indented."""
        return "\n".join(f"    {line}" for line in list(self.logs[name])[-n:])


class _Stop:
    """SIGINT/SIGTERM/SIGHUP handler of the launcher: ask the main loop to stop."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum: int, frame: Any) -> None:
        del frame
        self.signum = signum


def _fmt(value: Any, spec: str) -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "-"
    return format(v, spec) if math.isfinite(v) else "-"


class StatusLine:
    """The launcher's observer node and its one-line summary of the run."""

    def __init__(self, domain_id: int, namespace: str = "/") -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        from orbit_msgs_py.contract import TOPICS, absolute_name
        from orbit_msgs_py.runtime import make_executor, stats_values

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("orbit_launch", context=self.context,
                                      start_parameter_services=False)
        self.executor = make_executor(self.context)
        self.executor.add_node(self.node)
        self.values: dict[str, str] = {}
        qos = TOPICS["step_info"].qos
        for topic in STATUS_TOPICS:
            self.node.create_subscription(
                DiagnosticArray, absolute_name(topic, namespace),
                lambda msg, t=topic: self.values.update(
                    {f"{t}:{k}": v for k, v in stats_values(msg).items()}), qos)

    def spin(self, timeout_s: float) -> None:
        """Process incoming messages for up to ``timeout_s``."""
        self.executor.spin_once(timeout_sec=timeout_s)

    def text(self) -> str:
        """``step … | reward … | solve … ms | infer … ms | loop … ms``."""
        v = self.values
        parts = [f"steps {v.get('orbit/sim_stats:steps', '-')}",
                 f"ep {v.get('orbit/step_info:episode', '-')}"
                 f" k {v.get('orbit/step_info:step', '-')}",
                 f"reward {_fmt(v.get('orbit/reward:total'), '+.3f')}"]
        if "teacher/stats:solve_ms" in v:
            parts.append(f"solve {_fmt(v['teacher/stats:solve_ms'], '.1f')} ms")
        if "policy/stats:infer_ms" in v:
            parts.append(f"infer {_fmt(v['policy/stats:infer_ms'], '.2f')} ms")
        parts.append(f"loop {_fmt(v.get('orbit/sim_stats:loop_ms'), '.1f')} ms")
        return " | ".join(parts)

    def close(self) -> None:
        """Destroy the observer and shut its context down."""
        self.node.destroy_node()
        self.executor.shutdown()
        self._rclpy.try_shutdown(context=self.context)


def node_namespace(namespace: str, spec: NodeSpec) -> str:
    """The absolute namespace of node ``spec`` in a launch in ``namespace``."""
    from orbit_msgs_py.names import absolute_name

    return absolute_name(spec.namespace, namespace) if spec.namespace else namespace


def namespace_arg(text: str) -> str:
    """``--namespace``: an absolute ROS namespace (``/`` or ``/a/b``, name tokens of letters,
    digits and underscores, not starting with a digit)."""
    tokens = text.strip("/").split("/") if text.strip("/") else []
    if not text.startswith("/") or any(
            not t or not (t[0].isalpha() or t[0] == "_") or not t.replace("_", "").isalnum()
            for t in tokens):
        raise argparse.ArgumentTypeError(f"{text!r} is not an absolute ROS namespace "
                                         "(e.g. /drone1)")
    return "/" + "/".join(tokens)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``orbit launch``."""
    parser.add_argument("profile", help=f"profile name ({', '.join(profile_names())}) or YAML")
    parser.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override a node parameter (value read as YAML); repeatable")
    parser.add_argument("--steps", type=int, help="end the run after N sim steps")
    parser.add_argument("--summary", metavar="PATH", help="the sim writes the run's metrics here")
    parser.add_argument("--record", metavar="PATH",
                        help="also record the run to this rosbag2 directory (or .mcap file)")
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", 0)),
                        help="ROS_DOMAIN_ID of the graph (default: $ROS_DOMAIN_ID or 0)")
    parser.add_argument("--discovery", choices=DISCOVERY_RANGES, default="LOCALHOST",
                        help="ROS_AUTOMATIC_DISCOVERY_RANGE of the nodes")
    parser.add_argument("--namespace", default="/", type=namespace_arg,
                        help="run every node in this namespace (-r __ns:=NS), e.g. /drone1")
    parser.add_argument("--graphs", type=int, default=0, metavar="K",
                        help="K copies of the graph but its trainer, in the namespaces drone1 "
                             "... droneK, and one trainer learning from them all")
    parser.add_argument("--no-status", action="store_true", help="no status line")
    parser.add_argument("--split", action="store_true",
                        help="run the policy (and tracker) node as onboard: own environment, "
                        "no sim imports")


def run(args: argparse.Namespace) -> int:
    """Run ``orbit launch``; the exit code."""
    try:
        if not 0 <= args.domain_id <= MAX_DOMAIN_ID:
            raise LaunchError(f"--domain-id {args.domain_id}: must be within 0..{MAX_DOMAIN_ID}")
        profile = load_profile(args.profile)
        if args.record:
            add_recorder(profile, args.record)
        apply_overrides(profile, args.set, args.steps, args.summary)
        complete_params(profile)
        check_modules(profile)
        if args.split and not any(n.module == POLICY_MODULE for n in profile.nodes):
            raise LaunchError(f"--split: profile {profile.name!r} has no {POLICY_MODULE} node")
        if args.graphs < 0 or (args.graphs and (args.record or args.summary)):
            raise LaunchError("--graphs K: K must be >= 0, and is not combined with --record "
                              "or --summary (the copies would write one file)")
        if args.graphs:
            replicate_graphs(profile, args.graphs)
    except LaunchError as exc:
        print(f"orbit launch: {exc}", file=sys.stderr)
        return 2
    stop = _Stop()
    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    graph = Graph(profile, args.domain_id, args.discovery, split=args.split,
                  namespace=args.namespace)
    where = "" if args.namespace == "/" else f", namespace {args.namespace}"
    print(f"orbit launch {profile.name}: {profile.description} (domain {args.domain_id}"
          f"{where})")
    status = None
    try:
        graph.start()
        status = None if args.no_status else StatusLine(
            args.domain_id, node_namespace(args.namespace, profile.node(profile.until)))
        reason, failed = _watch(graph, status, stop)
    finally:
        if status is not None:
            status.close()
        codes = graph.stop()
        _drain(graph, None)
        for s, handler in previous.items():
            signal.signal(s, handler)
    return _report(graph, reason, failed, codes, args.summary)


def _watch(graph: Graph, status: StatusLine | None, stop: _Stop) -> tuple[str, str | None]:
    """Forward output and refresh the status until the run ends; (reason, failed node)."""
    tty = sys.stdout.isatty()
    last = 0.0
    while True:
        if stop.signum is not None:
            return f"stopped by {signal.Signals(stop.signum).name}", None
        exited = graph.exited()
        if exited is not None:
            name, code = exited
            if name in (graph.profile.until, *graph.profile.also_until) and code == 0:
                return f"{name} finished", None
            return f"node {name!r} exited with code {code}", name
        if status is not None:
            status.spin(0.05)
        else:
            time.sleep(0.05)
        _drain(graph, status if tty else None)
        now = time.monotonic()
        if status is not None and now - last >= (STATUS_PERIOD_S if tty else STATUS_PERIOD_PLAIN_S):
            last = now
            if tty:
                sys.stdout.write(f"\r\x1b[2K{status.text()}")
                sys.stdout.flush()
            else:
                print(status.text(), flush=True)


def _drain(graph: Graph, status: StatusLine | None) -> None:
    """Print the nodes' pending output lines, keeping the status line at the bottom."""
    lines = []
    while True:
        try:
            lines.append(graph.output.get_nowait())
        except queue.Empty:
            break
    if not lines:
        return
    if status is not None:
        sys.stdout.write("\r\x1b[2K")
    for name, line in lines:
        print(f"[{name}] {line}")
    if status is not None:
        sys.stdout.write(status.text())
    sys.stdout.flush()


def _report(graph: Graph, reason: str, failed: str | None, codes: dict[str, int],
            summary: str | None) -> int:
    """Print how the run ended; 0 when it ended normally and every node exited cleanly."""
    print(f"\norbit launch: {reason}")
    unclean = {n: c for n, c in codes.items() if c != 0 and n != failed}
    if failed is not None:
        print(f"  {failed} exited with code {codes[failed]}; its last lines:\n"
              f"{graph.last_lines(failed)}", file=sys.stderr)
    for name, code in unclean.items():
        print(f"  {name} did not shut down cleanly (exit code {code}); its last lines:\n"
              f"{graph.last_lines(name)}", file=sys.stderr)
    if summary and Path(summary).is_file():
        print(f"  metrics of the run: {summary}")
    return 1 if failed is not None or unclean else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m orbit_cli.launch``: the same as ``orbit launch``, without the other
    subcommands' imports."""
    parser = argparse.ArgumentParser(prog="orbit launch", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())

"""Shared runtime of the orbit nodes: parameters, signal handling, spin loop, clean shutdown.

:func:`run` initialises rclpy without its own signal handlers
(``SignalHandlerOptions.NO``) and installs handlers for SIGINT and SIGTERM that only set a
flag. The spin loop (``spin_once`` with a short timeout, so the flag is seen within
``SPIN_TIMEOUT_S``) then ends, and the shutdown runs in a fixed order: the node's
:meth:`OrbitNode.on_shutdown` (command publishers send a final zero Twist and wait until it is
acknowledged, the sim writes its summary), the node is destroyed, the executor shut down and
``rclpy.try_shutdown()`` called; the exit code is 0. A second signal during that shutdown
exits at once with ``128 + signum``. A node ends the loop itself by setting ``done``; an
internal error in a contract subscription's callback does so with exit code 1
(:meth:`OrbitNode.fail`), while a malformed message is only dropped. A
callback that blocks for long (an MPC solve) polls :meth:`OrbitNode.stop_requested` and
gives up when it turns true, so the signal also ends a node in the middle of it.

The executor is rclpy's C++ ``EventsExecutor`` (``rclpy.experimental``, in Jazzy since
rclpy 7.1.4): per message it costs a fraction of the Python ``SingleThreadedExecutor``.
Set ``ORBIT_EXECUTOR=single`` to use the latter. After start-up the objects allocated so far
are moved out of the garbage collector's reach (``gc.freeze``), which keeps full collections,
and so latency spikes, short.

Fast DDS's reliable writers announce what they sent (heartbeat) every 3 s by default, and a
subscriber acknowledges only when asked, so waiting for the acknowledgement of a last message
took up to 3 s. :func:`run` points Fast DDS at ``FASTDDS_PROFILE`` (heartbeats every 100 ms)
unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` already names a profile file of the user's.

A lockstep responder (teacher, policy, trainer) answers each step through a
:class:`StepAnswer`: the answer of the stamp it answered last is cached and, when the sim
publishes that step again, re-sent unless it reached every reader and this is the first
re-publication since, so a late first answer is not followed by a copy (which the sim would
take for the next step).
"""

from __future__ import annotations

import gc
import math
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.timer import Timer

from orbit_msgs_py.codecs import time_from_ns
from orbit_msgs_py.contract import TOPICS
from orbit_msgs_py.frames import frame_prefix, is_frame_prefix
from orbit_msgs_py.validate import MessageError, clip_text

SPIN_TIMEOUT_S = 0.1
"""Longest time the spin loop waits before it looks at the stop flag again."""
ACK_TIMEOUT_S = 0.5
"""How long a final command waits for its reliable subscribers' acknowledgements (five
heartbeat periods of ``FASTDDS_PROFILE``)."""
FASTDDS_PROFILE = Path(__file__).with_name("fastdds_profile.xml")
"""Fast DDS defaults of the orbit nodes: reliable writers send a heartbeat every 100 ms."""
FASTDDS_PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"
"""The variable Fast DDS 2.x (ROS 2 Jazzy) reads its default XML profile file from."""
STATS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
"""Per-step statistics: reliable with a deep history, so a slow observer misses none."""
WARN_THROTTLE_S = 2.0
"""Shortest interval between two log lines about dropped messages."""
DIAGNOSTICS_PERIOD_S = 1.0
"""Shortest interval between two ``/diagnostics`` reports of a node (diagnostic_updater's)."""
HEALTH_COUNTERS = ("bad_msgs", "bad_cmds", "stale_steps", "dropped_steps", "late_pieces",
                   "failsafes", "fallbacks", "stale", "duplicate_cmds", "lost_images",
                   "stale_yaw")
"""Statistics counters whose growth makes a node's ``/diagnostics`` status WARN: dropped
malformed messages, stale inputs, fallbacks, the sim's held copies of late answers, images in
which the yaw tracker did not find the subject, setpoints without a fresh tracker yaw rate."""
EXECUTOR_ENV = "ORBIT_EXECUTOR"
EXECUTORS = ("events", "single")


@dataclass(frozen=True)
class Settable:
    """How a dynamic parameter (:meth:`OrbitNode.param`) applies at run time."""

    attr: str
    """The node attribute a set value is written to (the node reads it where it uses it)."""
    low: float | None = None
    """The least value a set may give (None: any); a lower one is refused with that reason."""
    check: Callable[[Any], str | None] | None = None
    """Why a (coerced) value is refused, or None to accept it (None: no check)."""


class NodeStartError(RuntimeError):
    """A node cannot start because of its configuration; the text says why (no traceback)."""


class OrbitNode(Node):
    """Base of the orbit nodes: typed parameters (read-only unless dynamic), topic-name
    parameters, steady timers, node health on ``/diagnostics``."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.done = False
        """Set to end the spin loop; :func:`run` then shuts the node down cleanly."""
        self.exit_code = 0
        self.bad_msgs = 0
        """Messages dropped by :meth:`reject` or by the guard of a contract subscription."""
        self.stop_flag: _StopFlag | None = None
        """The signal flag of :func:`run` (set once the node is created)."""
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._dynamic: dict[str, tuple[Any, Settable]] = {}
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def param(self, name: str, default: Any, description: str = "",
              dynamic: Settable | None = None) -> Any:
        """Declare a parameter and return its value, coerced to the type of ``default``.

        Float parameters accept integers (``-p stale_timeout:=1``); a ``None`` default makes an
        optional parameter of any type (None while unset), and so does an empty list default
        (rclpy cannot type an empty list; ``-p name:=[]`` gives None). A value that cannot be
        coerced, or of another type than a bool, int or str default (which rclpy refuses),
        raises :class:`NodeStartError` naming the parameter. The parameter is read-only
        (rclpy refuses a set with the reason "parameter is read-only") unless ``dynamic`` says
        how it applies: then a set at run time is coerced the same way, checked against
        ``dynamic.low`` and ``dynamic.check`` (refused with the reason otherwise) and, once
        rclpy has stored it,
        written to the attribute ``dynamic.attr``, so the node uses it at once.
        """
        numeric = isinstance(default, float) or (
            isinstance(default, (list, tuple)) and any(isinstance(v, float) for v in default))
        untyped = default is None or (isinstance(default, (list, tuple)) and not default)
        descriptor = ParameterDescriptor(description=description, read_only=dynamic is None,
                                         dynamic_typing=numeric or untyped)
        try:
            value = self.declare_parameter(name, list(default) if isinstance(default, tuple)
                                           else default, descriptor).value
        except InvalidParameterTypeException as exc:  # rclpy types bool, int, str parameters
            raise NodeStartError(f"parameter {name}: {clip_text(exc)}") from None
        try:
            value = coerce_param(value, default)
        except (TypeError, ValueError):
            raise NodeStartError(f"parameter {name}: {value!r} is not a {type(default).__name__}"
                                 ) from None
        if dynamic is not None:
            self._dynamic[name] = (default, dynamic)
        return value

    def frame_prefix_param(self) -> str:
        """Declare the read-only ``frame_prefix`` and return it: the prefix of every frame id
        the node publishes, by default from its namespace (:func:`frames.frame_prefix`);
        NodeStartError when consumers would not accept it."""
        prefix = self.param("frame_prefix", frame_prefix(self.get_namespace()),
                            "prefix of every frame id published ('' in the root namespace, "
                            "else the namespace without its leading / plus /: drone1/base_link)")
        if not is_frame_prefix(prefix):
            raise NodeStartError(f"parameter frame_prefix: {prefix!r} must be '' or end in '/', "
                                 "without a leading '/' (e.g. drone1/)")
        return prefix

    def _check_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Refuse a set of a dynamic parameter that cannot be coerced or is below its
        ``low``; rclpy then stores none of the request."""
        for p in params:
            if p.name in self._dynamic:
                default, how = self._dynamic[p.name]
                try:
                    value = coerce_param(p.value, default)
                except (TypeError, ValueError):
                    return SetParametersResult(successful=False, reason=clip_text(
                        f"{p.name}: {p.value!r} is not a {type(default).__name__}"))
                if how.low is not None and value < how.low:
                    return SetParametersResult(successful=False,
                                               reason=f"{p.name} must be >= {how.low:g}")
                problem = how.check(value) if how.check is not None else None
                if problem is not None:
                    return SetParametersResult(successful=False,
                                               reason=clip_text(f"{p.name}: {problem}"))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        """Write the stored values of dynamic parameters to their attributes."""
        for p in params:
            if p.name in self._dynamic:
                default, how = self._dynamic[p.name]
                setattr(self, how.attr, coerce_param(p.value, default))

    def topic(self, role: str) -> str:
        """The name of contract topic ``role``, a parameter ``<role>_topic`` whose default is
        the contract name resolved in the node's namespace and remappings (so the parameter
        reports the name the node really uses)."""
        return self.param(f"{role}_topic", self.resolve_topic_name(TOPICS[role].name),
                          f"topic of {role}")

    def contract_publisher(self, role: str, topic: str | None = None) -> Publisher:
        """A publisher of contract topic ``role`` with its type and QoS (on ``topic`` when
        given, else :meth:`topic`)."""
        spec = TOPICS[role]
        return self.create_publisher(spec.msg_type, topic or self.topic(role), spec.qos)

    def contract_subscription(self, role: str, callback: Callable[[Any], None],
                              topic: str | None = None) -> Subscription:
        """A subscription to contract topic ``role`` with its type and QoS (on ``topic`` when
        given, else :meth:`topic`). A :class:`MessageError` (a decoding error) out of
        ``callback`` drops the message (:meth:`reject`): no malformed message takes a node
        down, whatever the callback did not catch. Any other exception is an internal error
        (a bug, an I/O error, a scene that cannot reset) and ends the node (:meth:`fail`), so
        it can neither hide behind ``bad_msgs`` nor leave the node in a half-updated state."""
        spec = TOPICS[role]

        def guarded(msg: Any) -> None:
            try:
                callback(msg)
            except MessageError as exc:
                self.reject(role, exc)
            except Exception as exc:  # an internal error: end the node, see docstring
                self.fail(f"the {role} callback", exc)

        return self.create_subscription(spec.msg_type, topic or self.topic(role), guarded,
                                        spec.subscription_qos)

    def reject(self, what: str, exc: Exception) -> None:
        """Count a malformed ``what`` message in ``bad_msgs`` and log why (throttled, the
        text clipped: it may quote the sender's strings)."""
        self.bad_msgs += 1
        self.get_logger().warn(f"dropped a malformed {what} message: {clip_text(exc)}",
                               throttle_duration_sec=WARN_THROTTLE_S)

    def fail(self, where: str, exc: Exception) -> None:
        """An internal error in ``where``: log it with its traceback (the exception's text
        clipped) and end the node with exit code 1 through :func:`run`'s clean shutdown."""
        trace = "".join(traceback.format_tb(exc.__traceback__))
        self.get_logger().error(f"{where} raised {type(exc).__name__}: {clip_text(exc)}; "
                                f"ending the node. Traceback:\n{trace}")
        self.exit_code = 1
        self.done = True

    def stats_publisher(self, default_topic: str) -> StatsPublisher:
        """The node's statistics topic (DiagnosticArray, :data:`STATS_QOS`), a parameter
        ``stats_topic`` (default resolved in the node's namespace), which also reports the
        node's health on ``/diagnostics`` (see :class:`StatsPublisher`)."""
        topic = self.param("stats_topic", self.resolve_topic_name(default_topic))
        return StatsPublisher(self.create_publisher(DiagnosticArray, topic, STATS_QOS),
                              self.contract_publisher("diagnostics"),
                              self.get_fully_qualified_name())

    def steady_timer(self, period_s: float, callback: Callable[[], None]) -> Timer:
        """A wall-clock timer, independent of use_sim_time (failsafes, the realtime loop)."""
        return self.create_timer(period_s, callback, clock=self._steady)

    def warn_unknown_parameters(self) -> None:
        """Warn about ``-p``/params-file values no parameter was declared for (typos)."""
        # rclpy keeps the command-line overrides in a private dict and has no public getter.
        unknown = sorted(set(self._parameter_overrides) - set(self._parameters))
        if unknown:
            self.get_logger().warn(f"ignoring unknown parameters: {', '.join(unknown)}")

    def stop_requested(self) -> bool:
        """Whether a signal asked the node to stop: for callbacks that run long to poll."""
        return self.stop_flag is not None and self.stop_flag.requested

    def on_shutdown(self) -> None:
        """Called once before the node is destroyed (override: final commands, summaries)."""


class StatsPublisher:
    """Publishes a node's statistics and, at most every :data:`DIAGNOSTICS_PERIOD_S` (wall),
    its health on ``/diagnostics``: one status named after the node (fully qualified), with
    the statistics as key values and the level of :func:`health_level` against the previous
    report."""

    def __init__(self, stats: Publisher, diagnostics: Publisher, node_name: str) -> None:
        self.stats = stats
        self.diagnostics = diagnostics
        self.node_name = node_name
        self._counters: dict[str, float] = {}
        self._last_t = -math.inf

    def publish(self, msg: DiagnosticArray) -> None:
        """Publish the statistics ``msg`` (a :func:`stats_message`); report health if due."""
        self.stats.publish(msg)
        now = time.monotonic()
        if now - self._last_t < DIAGNOSTICS_PERIOD_S:
            return
        self._last_t = now
        values = stats_values(msg)
        health = DiagnosticArray(header=msg.header)
        level, message = health_level(values, self._counters)
        health.status = [DiagnosticStatus(level=level, name=self.node_name, message=message,
                                          hardware_id="orbit", values=msg.status[0].values)]
        self._counters = {k: float(values[k]) for k in HEALTH_COUNTERS if k in values}
        self.diagnostics.publish(health)


def wait_for_acks(publishers: list[Publisher], timeout_s: float = ACK_TIMEOUT_S) -> bool:
    """Wait, at most ``timeout_s`` in all, until the reliable subscribers of ``publishers``
    acknowledged every message (best-effort ones need no acknowledgement); True if all did."""
    deadline = time.monotonic() + timeout_s
    acked = True
    for pub in publishers:
        if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
            remaining = Duration(seconds=max(0.0, deadline - time.monotonic()))
            acked = pub.wait_for_all_acked(remaining) and acked
    return acked


def publish_final_zero(publisher: Publisher) -> bool:
    """Publish a zero Twist and wait until reliable subscribers acknowledged it."""
    publisher.publish(Twist())
    return wait_for_acks([publisher])


class StepAnswer:
    """A lockstep responder's answers on one publisher: the answer to a stamp is published
    and cached (:meth:`publish`). When the sim publishes that step again (it got no command
    within ``lockstep_resend``), :meth:`resend` publishes the cached answer again, except at
    the first re-publication after an answer that reached every reader (:meth:`delivered`):
    that answer was late, not lost, and crossed the re-publication, and a copy would be taken
    for the next step's action. A further re-publication of the stamp means the sim did not
    take the answer (an overflowing queue drops what DDS acknowledged), so it is re-sent."""

    def __init__(self, publisher: Publisher, ack_timeout_s: float = ACK_TIMEOUT_S) -> None:
        self.publisher = publisher
        self.ack_timeout_s = ack_timeout_s
        """Longest wait for the acknowledgements of the first publication (s)."""
        self.ns = -1
        """The stamp answered last (-1: none yet)."""
        self.msg: Any = None
        """The cached answer to :attr:`ns`."""
        self.resent = 0
        """Answers published again."""
        self.repeats = 0
        """Re-publications of :attr:`ns` seen since it was answered."""
        self._readers = 0

    def publish(self, ns: int, msg: Any) -> None:
        """Publish ``msg`` as the answer to stamp ``ns`` and cache it."""
        self._send(msg)
        self.ns, self.msg, self.repeats = ns, msg, 0

    def resend(self, ns: int) -> bool:
        """Step ``ns`` was published again: re-send its cached answer if ``ns`` is the stamp
        answered last, unless this is the first re-publication since an answer that reached
        every reader; True if re-sent."""
        if ns != self.ns or self.msg is None:
            return False
        self.repeats += 1
        if self.repeats == 1 and self.delivered():
            return False
        self._send(self.msg)
        self.resent += 1
        return True

    def delivered(self) -> bool:
        """Whether the last publication reached every reader matched now: there was one, none
        matched since, and the reliable ones acknowledged it within ``ack_timeout_s`` (a
        best-effort reader never says, so it counts as not reached)."""
        readers = self.publisher.get_subscription_count()
        if self._readers == 0 or readers > self._readers:
            return False
        if self.publisher.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
            return False
        return wait_for_acks([self.publisher], self.ack_timeout_s)

    def final_zero(self) -> bool:
        """Publish the final zero Twist (:func:`publish_final_zero`)."""
        return publish_final_zero(self.publisher)

    def _send(self, msg: Any) -> None:
        self.publisher.publish(msg)
        self._readers = self.publisher.get_subscription_count()


def coerce_param(value: Any, default: Any) -> Any:
    """A parameter value coerced to the type of ``default`` (see :meth:`OrbitNode.param`);
    TypeError or ValueError when it cannot be. Only the dynamically typed parameters (float,
    float list, untyped) need it: rclpy itself refuses a value of another type for the others
    (bool, int, str and their lists), at declaration and at a set."""
    if isinstance(default, float):
        return float(value)
    if isinstance(default, (list, tuple)) and any(isinstance(v, float) for v in default):
        return [float(v) for v in value]
    return value


def health_level(values: dict[str, str], previous: dict[str, float]) -> tuple[bytes, str]:
    """The ``/diagnostics`` level and message of a node's statistics: ERROR when ``success``
    is false (the MPC found no solution), WARN when a :data:`HEALTH_COUNTERS` counter grew
    since ``previous`` or a ``fallback`` was used, else OK."""
    if values.get("success", "true") == "false":
        return DiagnosticStatus.ERROR, "no solution"
    grown = [k for k in HEALTH_COUNTERS
             if k in values and k in previous and float(values[k]) > previous[k]]
    if grown:
        return DiagnosticStatus.WARN, f"{', '.join(grown)} grew"
    if values.get("fallback", "none") not in ("none", ""):
        return DiagnosticStatus.WARN, f"fallback {values['fallback']}"
    return DiagnosticStatus.OK, ""


def stats_message(name: str, ns: int, values: dict[str, Any]) -> DiagnosticArray:
    """A DiagnosticArray stamped ``ns`` with one status ``name`` of key/value statistics."""
    msg = DiagnosticArray()
    msg.header.stamp = time_from_ns(ns)
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=name, hardware_id="orbit")
    status.values = [KeyValue(key=k, value=_text(v)) for k, v in values.items()]
    msg.status = [status]
    return msg


def stats_values(msg: Any) -> dict[str, str]:
    """The key/value pairs of the first status of a DiagnosticArray (empty if none)."""
    return {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def make_executor(context: Context | None = None) -> Executor:
    """The executor named by ``ORBIT_EXECUTOR`` ("events", the default, or "single")."""
    kind = os.environ.get(EXECUTOR_ENV, "events")
    if kind not in EXECUTORS:
        raise NodeStartError(f"{EXECUTOR_ENV}={kind!r}: choose one of {EXECUTORS}")
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


class _StopFlag:
    """SIGINT/SIGTERM handler: the first signal asks to stop, a second one exits at once."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum: int, frame: Any) -> None:
        del frame
        if self.signum is not None:
            os._exit(128 + signum)
        self.signum = signum

    @property
    def requested(self) -> bool:
        return self.signum is not None


def use_fastdds_profile() -> None:
    """Point Fast DDS at :data:`FASTDDS_PROFILE` unless ``FASTRTPS_DEFAULT_PROFILES_FILE``
    already names a profile file of the user's; call it before ``rclpy.init``."""
    os.environ.setdefault(FASTDDS_PROFILE_ENV, str(FASTDDS_PROFILE))


def run(factory: Callable[[], OrbitNode], args: list[str] | None = None) -> int:
    """Create the node, spin it until a signal or ``node.done``, shut down; the exit code."""
    use_fastdds_profile()
    rclpy.init(args=sys.argv if args is None else args,
               signal_handler_options=SignalHandlerOptions.NO)
    stop = _StopFlag()
    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    node: OrbitNode | None = None
    executor: Executor | None = None
    code = 0
    try:
        node = factory()
        node.stop_flag = stop
        node.warn_unknown_parameters()
        executor = make_executor()
        executor.add_node(node)
        gc.freeze()
        while not (stop.requested or node.done) and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
        code = node.exit_code
    except NodeStartError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    except ExternalShutdownException:
        pass
    except Exception:
        traceback.print_exc()
        code = 1
    finally:
        if node is not None:
            try:
                node.on_shutdown()
            except Exception:
                traceback.print_exc()
                code = code or 1
            node.destroy_node()
        if executor is not None:
            executor.shutdown()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code

"""``orbit bench failsafe``: how soon zero velocity reaches the flight stack when images stop.

The ``fly-mavros`` graph (sim with MAVROS input, realtime; policy with random weights; bridge
with output ``mavros``) runs as separate processes. An observer node in this process records
the arrival (monotonic clock) of each camera image, each bridge setpoint on
``/mavros/setpoint_velocity/cmd_vel`` and each policy command on ``/cmd_vel``. A trial waits
until the drone flies (images arrive and the bridge streams a held, non-zero command), then
stops the sim process (SIGSTOP: no more images, nor anything else of the sim) and measures
from the last image to the first zero setpoint (``last_image_to_zero_s``, the issue's target
<= 0.5 s) and to the policy node's own failsafe zero on /cmd_vel (``policy_failsafe_s``),
then resumes the sim (SIGCONT) for the next trial. ``orbit bench failsafe --steps N`` runs N
trials (default 5).

The sim's and the bridge's timers keep their phase through the pause, so the trials of one
run see about the same phase of the stream ticks against the images. Whatever the phase, the
bridge's zero goes out no later than ``command_timeout`` after the last fresh command, which
follows the last image by the policy's answer time (``last_image_to_answer_s``); ``bound_s``
is the largest answer time plus ``command_timeout``, and ``meets_target`` asks that both the
measured delays and that bound are within the target.
"""

from __future__ import annotations

import os
import signal
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from orbit_cli.bench_graph import random_checkpoint
from orbit_cli.launch import (
    Graph,
    apply_overrides,
    complete_params,
    load_profile,
    reserve_domain_id,
)
from orbit_policy.bridge import OUTPUT_TOPICS, BridgeConfig

TARGET_S = 0.5
START_TIMEOUT_S = 120.0
TRIAL_TIMEOUT_S = 20.0
PAUSE_S = 2.0
"""How long the sim stays stopped: past the policy's own failsafe (1.2 s by default)."""
IMAGES_BEFORE_STOP = 3


class Observer:
    """Arrival times of images, bridge setpoints (with whether they are zero) and commands."""

    def __init__(self, domain_id: int, setpoint_topic: str) -> None:
        import rclpy
        from geometry_msgs.msg import Twist, TwistStamped
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import Image

        from orbit_msgs_py.contract import RELIABLE_QOS, TOPICS
        from orbit_msgs_py.runtime import make_executor

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("orbit_bench_failsafe", context=self.context)
        self.images: list[float] = []
        self.setpoints: list[tuple[float, bool]] = []
        self.commands: list[tuple[float, bool]] = []
        self.node.create_subscription(Image, TOPICS["image"].name,
                                      lambda _: self.images.append(time.monotonic()),
                                      TOPICS["image"].qos)
        self.node.create_subscription(
            TwistStamped, setpoint_topic,
            lambda m: self.setpoints.append((time.monotonic(), _zero(m.twist))), RELIABLE_QOS)
        self.node.create_subscription(
            Twist, TOPICS["cmd_vel"].name,
            lambda m: self.commands.append((time.monotonic(), _zero(m))), TOPICS["cmd_vel"].qos)
        self.executor = make_executor(self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate: Any, timeout_s: float, what: str) -> None:
        """Spin until ``predicate()``; RuntimeError naming ``what`` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise RuntimeError(f"bench failsafe: timed out waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.node.destroy_node()
        self.executor.shutdown()
        self._rclpy.try_shutdown(context=self.context)


def _zero(twist: Any) -> bool:
    return not any((twist.linear.x, twist.linear.y, twist.linear.z,
                    twist.angular.x, twist.angular.y, twist.angular.z))


def _first_zero_after(events: list[tuple[float, bool]], t: float) -> float | None:
    return next((te for te, zero in events if zero and te > t), None)


def run_trial(obs: Observer, sim_pid: int) -> dict[str, float]:
    """Stop the sim once the drone flies; the delays from its last image to the zeros."""
    n = len(obs.images)
    obs.spin_until(lambda: len(obs.images) >= n + IMAGES_BEFORE_STOP and obs.setpoints
                   and not obs.setpoints[-1][1], TRIAL_TIMEOUT_S, "the drone to fly")
    os.kill(sim_pid, signal.SIGSTOP)
    try:
        stopped = time.monotonic()
        obs.spin_until(lambda: time.monotonic() - stopped >= PAUSE_S, PAUSE_S + 1.0, "the pause")
        last_image = obs.images[-1]
        bridge_zero = _first_zero_after(obs.setpoints, last_image)
        policy_zero = _first_zero_after(obs.commands, last_image)
    finally:
        os.kill(sim_pid, signal.SIGCONT)
    if bridge_zero is None:
        raise RuntimeError(f"bench failsafe: no zero setpoint within {PAUSE_S} s of the last "
                           "image")
    # The last fresh command before the zero: the answer to the last image (it may reach this
    # observer a fraction of a millisecond before the image does).
    answer = max(te for te, zero in obs.commands if not zero and te < bridge_zero)
    return {"bridge": bridge_zero - last_image, "answer": answer - last_image,
            "policy": np.nan if policy_zero is None else policy_zero - last_image}


def _stats(values: list[float]) -> dict[str, Any]:
    a = np.asarray(values, float)
    return {"p50": float(np.median(a)), "max": float(a.max()), "min": float(a.min()),
            "values": [round(float(v), 4) for v in a]}


def bench_failsafe(scene: str = "paper", trials: int = 5) -> dict[str, Any]:
    """Last image -> first zero on the MAVROS topic through the fly-mavros graph; a dict."""
    domain, lock = reserve_domain_id()
    with lock, tempfile.TemporaryDirectory(prefix="orbit-bench-failsafe-") as tmp:
        ckpt = random_checkpoint(Path(tmp) / "random.safetensors")
        profile = load_profile("fly-mavros")
        apply_overrides(profile, [f"sim.scene={scene}", f"policy.checkpoint={ckpt}"])
        complete_params(profile)
        bridge = profile.node("bridge").params
        obs = Observer(domain, OUTPUT_TOPICS["mavros"])
        graph = Graph(profile, domain)
        results = []
        try:
            graph.start()
            obs.spin_until(lambda: len(obs.images) > 0, START_TIMEOUT_S, "the first image")
            for _ in range(trials):
                results.append(run_trial(obs, graph.procs["sim"].pid))
                if graph.exited() is not None:
                    raise RuntimeError(f"bench failsafe: node exited: {graph.exited()}")
        finally:
            codes = graph.stop()
            obs.close()
    if any(codes.values()):
        raise RuntimeError(f"bench failsafe: unclean exit codes {codes}")
    bridge_s = [r["bridge"] for r in results]
    answer_s = [r["answer"] for r in results]
    timeout = float(bridge.get("command_timeout", BridgeConfig().command_timeout))
    bound = max(answer_s) + timeout
    return {
        "scene": scene, "trials": trials,
        "rate_hz": float(bridge.get("rate_hz", BridgeConfig().rate_hz)),
        "command_timeout_s": timeout,
        "last_image_to_zero_s": _stats(bridge_s),
        "last_image_to_answer_s": _stats(answer_s),
        "policy_failsafe_s": _stats([r["policy"] for r in results]),
        "bound_s": bound, "target_s": TARGET_S,
        "meets_target": bool(max(bridge_s) <= TARGET_S and bound <= TARGET_S),
    }

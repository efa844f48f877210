"""``orbit shot``: command the shot of a running graph (the latched ``/orbit/shot``).

Publishes one :class:`~orbit_policy.shot.ShotCommand` on ``orbit/shot`` in ``--namespace``
(transient local, so a node that starts later still gets it while this process lives), waits
up to ``--wait`` seconds for a subscriber, then up to ``ACK_TIMEOUT_S`` until the reliable
subscribers acknowledged it, and exits: 0 when every subscriber took it, 1 when none appeared
or one did not acknowledge it in time. Like the nodes (:func:`orbit_msgs_py.runtime.run`) it
loads the orbit Fast DDS profile (heartbeats every 100 ms; Fast DDS's default is 3 s, after
the acknowledgement wait) unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` names one's own. The sim, a
policy with the ``shot`` input and (through the sim's reference path) the teacher follow it;
see docs/generalisation.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import TYPE_CHECKING

from orbit_cli.bag import _graph_options
from orbit_cli.launch import MAX_DOMAIN_ID, namespace_arg

if TYPE_CHECKING:
    from orbit_policy.shot import ShotCommand

WAIT_S = 3.0
"""How long ``orbit shot`` waits for a subscriber by default (s)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``orbit shot`` beside the shot's (``add_shot_arguments`` of main)."""
    parser.add_argument("--wait", type=float, default=WAIT_S,
                        help="seconds to wait for a subscriber")
    parser.add_argument("--namespace", default="/", type=namespace_arg,
                        help="the graph's namespace (orbit launch --namespace), e.g. /drone1")
    _graph_options(parser)


def command_of(args: argparse.Namespace) -> ShotCommand:
    """The ShotCommand of the arguments (ValueError names what is missing or wrong)."""
    from orbit_policy.shot import ShotCommand
    from orbit_sim.shots import SHOTS

    if (args.shot or "orbit") not in SHOTS:
        raise ValueError(f"--shot: must be one of {sorted(SHOTS)}, got {args.shot[:40]!r}")
    missing = [f"--{k}" for k in ("radius", "altitude", "speed") if getattr(args, k) is None]
    if missing:
        raise ValueError(f"{', '.join(missing)} required")
    radius = args.radius
    if args.direction is not None:
        radius = abs(radius) if args.direction == "cw" else -abs(radius)
    return ShotCommand(radius, args.altitude, args.speed, args.shot or "orbit",
                       tuple(args.shot_param or ()))


def outcome(subscribers: int, acked: bool) -> tuple[int, str | None]:
    """The exit code and, unless 0, why: 0 only when a subscriber matched and every reliable
    one acknowledged the command."""
    if not subscribers:
        return 1, "no subscriber"
    if not acked:
        return 1, f"{subscribers} subscriber(s) matched but did not acknowledge the command"
    return 0, None


def run(args: argparse.Namespace) -> int:
    """Publish the command; the exit code."""
    if not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        print(f"orbit shot: error: --domain-id {args.domain_id}: must be within "
              f"0..{MAX_DOMAIN_ID}", file=sys.stderr)
        return 2
    try:
        cmd = command_of(args)
    except ValueError as exc:
        print(f"orbit shot: error: {exc}", file=sys.stderr)
        return 2
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from orbit_msgs_py import codecs
    from orbit_msgs_py.contract import TOPICS
    from orbit_msgs_py.runtime import (
        ACK_TIMEOUT_S,
        make_executor,
        use_fastdds_profile,
        wait_for_acks,
    )

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = args.discovery
    use_fastdds_profile()
    spec = TOPICS["shot_command"]
    rclpy.init(domain_id=args.domain_id, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node("orbit_shot", namespace=args.namespace)
        pub = node.create_publisher(spec.msg_type, spec.name, spec.qos)
        topic = pub.topic_name
        executor = make_executor()
        executor.add_node(node)
        pub.publish(codecs.encode_shot_command(cmd, time.time_ns()))
        deadline = time.monotonic() + args.wait
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        subscribers = pub.get_subscription_count()
        acked = wait_for_acks([pub]) if subscribers else False
        node.destroy_node()
        executor.shutdown()
    finally:
        rclpy.try_shutdown()
    print(json.dumps({"topic": topic, "shot": cmd.shot, "radius": cmd.radius,
                      "altitude": cmd.altitude, "speed": cmd.speed, "params": dict(cmd.params),
                      "subscribers": subscribers, "acknowledged": acked}))
    code, why = outcome(subscribers, acked)
    if why is not None:
        print(f"orbit shot: {why} on {topic} within {args.wait:g} s "
              f"(+ {ACK_TIMEOUT_S:g} s for acknowledgements)", file=sys.stderr)
    return code

"""The bridge node: the (shielded) base_link command in, the flight stack's setpoint stream out.

The chain is policy -> ``/policy/cmd_vel`` -> shield -> ``/cmd_vel`` -> bridge -> the flight
stack (or, without a shield, policy -> ``/cmd_vel`` -> bridge). The node subscribes the
command (Twist, base_link; parameter ``cmd_vel_topic``, default ``/cmd_vel``) and, for the
``mavros`` and ``ardupilot`` outputs, ``/odom`` (the camera heading), and streams the
output of :class:`orbit_policy.bridge.Bridge` on a steady (wall-clock) timer at ``rate_hz``:
the last command, held, or zero velocity from ``command_timeout`` after the last fresh one
on (so also when the policy node or its images die); for ``mavros`` and ``ardupilot`` also
from ``command_timeout`` after the last odometry on (a throttled warning says so). Parameter
``output`` picks the message and frame (see :mod:`orbit_policy.bridge`), ``output_topic``
the topic ('' = the output's default, :data:`orbit_policy.bridge.OUTPUT_TOPICS`:
``flight/cmd_vel`` for ``twist``, so it never collides with its input; relative names resolve
in the node's namespace). Parameter
``yaw_source`` says where the yaw rate (angular z) comes from: ``odom`` (default) the rate of
the odometry heading, ``tracker`` the tracker node's ``tracker/cmd_yaw_rate`` (TwistStamped,
its angular z), zero from ``command_timeout`` after the last one on (counted in
``stale_yaw``, with a throttled warning) while the velocity goes on; a yaw rate whose image
stamp is already older than ``command_timeout`` by the node's clock is not taken
(``late_yaw``). TwistStamped setpoints are stamped with the node's clock (sim time under
``use_sim_time``). Malformed commands, odometry and yaw rates are logged (throttled,
truncated) and dropped;
``bridge/stats`` (every second) counts what was sent and dropped: ``sent``, ``zeros``,
``commands``, ``bad_msgs``, ``stale``, the zeros sent for a stale heading, and ``stale_yaw``,
the setpoints sent with yaw rate 0 for a stale tracker (the growth of either makes the node's
``/diagnostics`` WARN). On shutdown the node sends a final zero setpoint.

Onboard: imports rclpy, the message packages, orbit_msgs_py, orbit_policy and numpy.
"""

from __future__ import annotations

import time

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry

from orbit_msgs_py import codecs
from orbit_msgs_py.contract import BASE_FRAME, RELIABLE_QOS
from orbit_msgs_py.runtime import (
    WARN_THROTTLE_S,
    NodeStartError,
    OrbitNode,
    publish_final_zero,
    run,
    stats_message,
    wait_for_acks,
)
from orbit_msgs_py.validate import MessageError
from orbit_policy.bridge import (
    OUTPUT_TOPICS,
    OUTPUTS,
    YAW_SOURCES,
    Bridge,
    BridgeConfig,
    Setpoint,
)

STATS_TOPIC = "bridge/stats"
STATS_PERIOD_S = 1.0


class BridgeNode(OrbitNode):
    """Streams the held command to the flight stack; zero once it is stale."""

    def __init__(self) -> None:
        super().__init__("orbit_bridge")
        d = BridgeConfig()
        try:
            cfg = BridgeConfig(
                output=self.param("output", d.output, f"one of {OUTPUTS}"),
                rate_hz=self.param("rate_hz", d.rate_hz, "setpoint stream rate (Hz)"),
                command_timeout=self.param("command_timeout", d.command_timeout,
                                           "zero velocity this long after the last fresh "
                                           "command or odometry (s)"),
                yaw_source=self.param("yaw_source", d.yaw_source,
                                      f"where the yaw rate comes from, one of {YAW_SOURCES}"))
        except ValueError as exc:
            raise NodeStartError(str(exc)) from None
        self.bridge = Bridge(cfg)
        topic = self.param("output_topic", "", "output topic ('' = the output's default)")
        self.stamped = cfg.output != "twist"
        self.out_pub = self.create_publisher(TwistStamped if self.stamped else Twist,
                                             topic or OUTPUT_TOPICS[cfg.output], RELIABLE_QOS)
        self.stats_pub = self.stats_publisher(STATS_TOPIC)
        self.contract_subscription("cmd_vel", self.on_cmd)
        if self.stamped:
            self.contract_subscription("odom", self.on_odom)
        if cfg.yaw_source == "tracker":
            self.contract_subscription("tracker_yaw_rate", self.on_yaw_rate)
        self.steady_timer(cfg.period, self.on_tick)
        self.steady_timer(STATS_PERIOD_S, self.on_stats)
        self.counts = {"sent": 0, "zeros": 0, "commands": 0, "stale": 0, "stale_yaw": 0,
                       "late_yaw": 0}
        self.get_logger().info(f"bridge {cfg} -> {self.out_pub.topic_name}")

    def on_cmd(self, msg: Twist) -> None:
        """Hold a fresh command."""
        try:
            self.bridge.on_command(codecs.decode_twist(msg), time.monotonic())
        except (MessageError, ValueError) as exc:
            self.reject("command", exc)
            return
        self.counts["commands"] += 1

    def on_odom(self, msg: Odometry) -> None:
        """Take the camera heading."""
        try:
            yaw = codecs.decode_odom(msg).yaw
            self.bridge.on_heading(yaw, codecs.ns_to_sec(codecs.stamp_ns(msg)), time.monotonic())
        except (MessageError, ValueError) as exc:
            self.reject("odometry", exc)

    def on_yaw_rate(self, msg: TwistStamped) -> None:
        """Take the tracker's yaw rate."""
        try:
            codecs.decode_twist_stamped(msg, BASE_FRAME)
            age = codecs.ns_to_sec(self.get_clock().now().nanoseconds - codecs.stamp_ns(msg))
            if not self.bridge.on_yaw_rate(codecs.decode_yaw_rate(msg), time.monotonic(), age):
                self.counts["late_yaw"] += 1
        except (MessageError, ValueError) as exc:
            self.reject("yaw rate", exc)

    def on_tick(self) -> None:
        """Send the stream's setpoint of this tick."""
        sp = self.bridge.tick(time.monotonic())
        if sp is None:
            return
        self.out_pub.publish(self.encode(sp))
        self.counts["sent"] += 1
        self.counts["zeros"] += not sp.held
        if sp.reason == "stale heading":
            self.counts["stale"] += 1
            self.get_logger().warn("no odometry for command_timeout: sending zero velocity",
                                   throttle_duration_sec=WARN_THROTTLE_S)
        if sp.stale_yaw:
            self.counts["stale_yaw"] += 1
            self.get_logger().warn("no tracker yaw rate for command_timeout: sending yaw rate 0",
                                   throttle_duration_sec=WARN_THROTTLE_S)

    def encode(self, sp: Setpoint) -> Twist | TwistStamped:
        """The output message of a setpoint."""
        if not self.stamped:
            return codecs.encode_twist(sp.linear, sp.yaw_rate)
        return codecs.encode_twist_stamped(sp.linear, self.get_clock().now().nanoseconds,
                                           sp.yaw_rate, sp.frame_id)

    def on_stats(self) -> None:
        self.stats_pub.publish(stats_message("orbit/bridge", self.get_clock().now().nanoseconds,
                                             {**self.counts, "bad_msgs": self.bad_msgs}))

    def on_shutdown(self) -> None:
        """Leave a zero setpoint behind."""
        if not self.stamped:
            publish_final_zero(self.out_pub)
            return
        self.out_pub.publish(self.encode(self.bridge.zero()))
        wait_for_acks([self.out_pub])


def main(args: list[str] | None = None) -> int:
    """Console script ``orbit-bridge``."""
    return run(BridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

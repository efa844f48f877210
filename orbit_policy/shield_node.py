"""The shield node: the policy's command in, the command limited by the LiDAR shield out.

Subscribes ``/policy/cmd_vel`` (Twist, base_link), ``/scan`` (LaserScan, sensor QoS) and
``/odom`` (its z is the altitude); publishes ``/cmd_vel`` (Twist). Each policy command is
limited by :class:`orbit_policy.shield.Shield` from the latest scan and altitude and published
at once (angular velocity passed through). A scan's or odometry's age is the longer of its
stamp age (the node clock's now minus its header stamp: sim time under ``use_sim_time``, as in
the fly profiles; wall time on a drone) and its receipt age (steady clock since it arrived,
:class:`orbit_policy.shield.Received`): a source that dies makes it stale whatever the clocks
do, also when the node clock stops (before the first ``/clock``, a stalled sim). A lockstep sim,
whose clock stops while it waits for a slow policy, must re-publish the waiting step (its
``lockstep_resend``) more often than ``scan_timeout``. A scan or odometry stamped more than
``future_tolerance`` ahead of the node clock is dropped as malformed (and counted in
``future_stamps``). The node's watchdog (a steady timer) publishes a zero Twist every
``period`` while the scan (or the odometry) is older than ``scan_timeout``, with a throttled
warning. Parameters: the :class:`~orbit_policy.shield.ShieldConfig` fields (same defaults;
``enabled: false`` passes commands through) and the topic names. Statistics on
``shield/stats`` (relative: each namespaced graph has its own) for each command:
``active_steps``, ``steps``, ``speed_removed`` (sum, m/s), ``removed`` (this command's, m/s),
``reason``, ``bad_msgs``, ``stale_zeros``, ``future_stamps``. Malformed messages (wrong beam
count, NaN, bad frame, a future stamp...) are logged (throttled, text clipped) and dropped.
Each scan is remembered with the odometry of the same stamp
(:class:`orbit_policy.shield.ShieldInputs`, :class:`orbit_policy.shield.ReturnMemory`), so
that returns which dropped below the LiDAR plane still count.

Start-up: the node advertises ``/cmd_vel`` only once each of its inputs (policy command, scan,
odometry) has a publisher. A sim that waits for a /cmd_vel publisher before its step 0 (the
launcher's start barrier) then also waits for the policy's command link to the shield, which is
discovered separately: otherwise the first commands went nowhere and the drone hovered for
them, which put it a few steps behind its moving reference for the whole shot.

Onboard: imports rclpy, the message packages, orbit_msgs_py, orbit_policy.shield and numpy.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.publisher import Publisher
from sensor_msgs.msg import LaserScan

from orbit_msgs_py import codecs
from orbit_msgs_py.contract import TOPICS
from orbit_msgs_py.runtime import (
    WARN_THROTTLE_S,
    NodeStartError,
    OrbitNode,
    publish_final_zero,
    run,
    stats_message,
)
from orbit_msgs_py.validate import MessageError
from orbit_policy.shield import Shield, ShieldConfig, ShieldInputs

STATS_TOPIC = "shield/stats"


class ShieldNode(OrbitNode):
    """Limits every policy command by the latest scan and altitude."""

    def __init__(self) -> None:
        super().__init__("orbit_shield")
        fields = {f.name: self.param(f.name, f.default, f"ShieldConfig.{f.name} "
                                     "(orbit_policy/shield.py)")
                  for f in dataclasses.fields(ShieldConfig)}
        try:
            self.shield = Shield(ShieldConfig(**fields))
        except ValueError as exc:
            raise NodeStartError(str(exc)) from None
        self.cfg = self.shield.cfg
        self.received = ShieldInputs(self.shield)
        self.steps = self.active = self.stale_zeros = 0
        self.removed = 0.0
        self.last_zero_t = -np.inf
        self.inputs = [self.contract_subscription("scan", self.on_scan),
                       self.contract_subscription("odom", self.on_odom),
                       self.contract_subscription("policy_cmd_vel", self.on_command)]
        self.stats_pub = self.stats_publisher(STATS_TOPIC)
        self.cmd_topic = self.topic("cmd_vel")
        self.cmd_pub: Publisher | None = None
        self.steady_timer(self.cfg.period / 4, self.on_watchdog)
        self.get_logger().info(f"shield {self.cfg}")

    def output(self) -> Publisher | None:
        """The /cmd_vel publisher, created once every input has a publisher (None before)."""
        if self.cmd_pub is None and all(sub.get_publisher_count() > 0 for sub in self.inputs):
            spec = TOPICS["cmd_vel"]
            self.cmd_pub = self.create_publisher(spec.msg_type, self.cmd_topic, spec.qos)
            self.get_logger().info(f"inputs connected: publishing {self.cmd_topic}")
        return self.cmd_pub

    def clocks(self) -> tuple[int, float]:
        """The node clock's now (ns) and the steady clock's (s)."""
        return self.get_clock().now().nanoseconds, time.monotonic()

    def on_scan(self, msg: LaserScan) -> None:
        try:
            scan = codecs.decode_scan(msg, self.cfg.beams)
            self.received.add_scan(scan.ranges, scan.angle_min, scan.angle_increment,
                                scan.range_max, codecs.stamp_ns(msg), *self.clocks())
        except (MessageError, ValueError) as exc:
            self.reject("scan", exc)

    def on_odom(self, msg: Odometry) -> None:
        try:
            odom = codecs.decode_odom(msg)
            x, y, z = (float(v) for v in odom.position)
            self.received.add_odom((x, y, float(odom.yaw)), z, codecs.stamp_ns(msg),
                                   *self.clocks())
        except (MessageError, ValueError) as exc:
            self.reject("odom", exc)

    def on_command(self, msg: Twist) -> None:
        """Limit one policy command and publish it."""
        try:
            command, yaw_rate = codecs.decode_twist(msg), codecs.decode_yaw_rate(msg)
        except MessageError as exc:
            self.reject("policy command", exc)
            return
        pub = self.output()
        if pub is None:
            return
        result = self.received.limit(command, *self.clocks())
        pub.publish(codecs.encode_twist(result.velocity, yaw_rate))
        self.steps += 1
        self.active += int(result.changed)
        self.removed += result.removed
        self.stats_pub.publish(stats_message("orbit/shield", self.get_clock().now().nanoseconds, {
            "steps": self.steps, "active_steps": self.active, "speed_removed": self.removed,
            "removed": result.removed, "reason": result.reason, "bad_msgs": self.bad_msgs,
            "stale_zeros": self.stale_zeros, "future_stamps": self.received.future_stamps}))

    def on_watchdog(self) -> None:
        """Hover while the scan (or the altitude) is stale, once a scan has been seen."""
        pub = self.output()
        if pub is None or not self.cfg.enabled:
            return
        now_ns, now = self.clocks()
        age = self.received.age(now_ns, now)
        if age is None or age <= self.cfg.scan_timeout or now - self.last_zero_t < self.cfg.period:
            return
        pub.publish(Twist())
        self.last_zero_t = now
        self.stale_zeros += 1
        self.get_logger().warn(f"scan or odometry {age:.1f} s old: commanding zero velocity",
                               throttle_duration_sec=WARN_THROTTLE_S)

    def on_shutdown(self) -> None:
        """Leave a zero command behind."""
        if self.cmd_pub is not None:
            publish_final_zero(self.cmd_pub)


def main(args: list[str] | None = None) -> int:
    """Console script ``orbit-shield``."""
    return run(ShieldNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

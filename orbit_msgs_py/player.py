"""The player node: republishes a recording in log-time order at the recorded pace.

Each recorded topic (parameter ``topics``, comma-separated; '' = all) gets a publisher of
its recorded type with the first recorded offered QoS profile (the contract's, or reliable
keep-last 10, if the bag has none), and the stored CDR bytes are published raw, so nothing
is re-serialised. Message ``i`` goes out ``(log_i - log_0) / rate`` seconds of wall time
after the first one; ``rate`` 0 publishes as fast as possible. With ``clock`` the node
publishes ``/clock`` from the log times (once per new log time, before its messages) and does
not replay a recorded ``/clock``.

Playback starts once every publisher has a subscriber, or after ``wait_timeout`` seconds
(plus ``settle`` seconds for the subscribers' own discovery); the node exits 0 after the
last message, once its reliable subscribers acknowledged it (up to ``ACK_TIMEOUT_S``). A
missing, foreign or truncated bag fails at start with a clear error; a chunk found corrupt
during playback ends it with that error and exit code 1.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

from rclpy.publisher import Publisher

from orbit_msgs_py import codecs
from orbit_msgs_py.bag import BagError, BagMessage, BagReader, qos_profiles_from_yaml
from orbit_msgs_py.contract import RELIABLE_QOS, TOPICS, msg_class, spec_for_topic
from orbit_msgs_py.runtime import NodeStartError, OrbitNode, run, wait_for_acks
from orbit_msgs_py.validate import clip_text

TICK_S = 0.005
"""Period of the playback timer (wall time)."""
BATCH = 200
"""Most messages one tick publishes (bounds a tick when playing as fast as possible)."""


class PlayerNode(OrbitNode):
    """Publishes the messages of one bag on their recorded topics."""

    def __init__(self) -> None:
        super().__init__("orbit_player")
        path = self.param("path", "", "the bag to play: a rosbag2 directory or a .mcap file")
        topics = self.param("topics", "", "comma-separated topics to play ('' = all)")
        self.rate = self.param("rate", 1.0, "pace factor (0 = as fast as possible)")
        self.clock = self.param("clock", False, "publish /clock from the log times")
        self.wait_timeout = self.param("wait_timeout", 5.0, "wait this long for subscribers (s)")
        self.settle = self.param("settle", 0.5, "then wait this long before playing (s)")
        if not path:
            raise NodeStartError("parameter path: the bag to play (a rosbag2 directory or a "
                                 ".mcap file) is required")
        if self.rate < 0:
            raise NodeStartError(f"parameter rate: {self.rate} must be >= 0")
        try:
            self.reader = BagReader(path)
        except BagError as exc:
            raise NodeStartError(str(exc)) from None
        wanted = [t.strip() for t in topics.split(",") if t.strip()]
        unknown = sorted(set(wanted) - set(self.reader.topics))
        if unknown:
            raise NodeStartError(f"{path} has no topic {', '.join(unknown)} "
                                 f"(it has {', '.join(sorted(self.reader.topics))})")
        clock_topic = TOPICS["clock"].name
        names = [t for t in (wanted or sorted(self.reader.topics))
                 if not (self.clock and t == clock_topic)]
        if not names:
            raise NodeStartError(f"{path}: no topic to play")

        self.pubs = {name: self.publisher_for(name) for name in names}
        self.clock_pub = self.contract_publisher("clock") if self.clock else None
        self.steady_timer(TICK_S, self.on_tick)

        self.messages: Iterator[BagMessage] = self.reader.messages(topics=names, decode="raw")
        self.pending: BagMessage | None = None
        self.first_log_ns: int | None = None
        self.start_t: float | None = None
        self.created_t = time.monotonic()
        self.last_clock_ns = -1
        self.published = 0
        self.get_logger().info(f"playing {len(names)} topics of {path} at rate {self.rate}")

    def publisher_for(self, topic: str) -> Publisher:
        """A publisher of ``topic`` with its recorded type and QoS."""
        channel = next(c for c in self.reader.channels.values() if c.topic == topic)
        type_name = self.reader.topics[topic]
        try:
            cls = msg_class(type_name)
        except ValueError as exc:
            raise NodeStartError(f"topic {topic}: {exc}") from None
        profiles = qos_profiles_from_yaml(channel.metadata.get("offered_qos_profiles", ""))
        spec = spec_for_topic(topic)
        qos = profiles[0] if profiles else spec.qos if spec else RELIABLE_QOS
        return self.create_publisher(cls, topic, qos)

    def ready(self) -> bool:
        """Whether playback may start: subscribers are there (or waited long enough)."""
        waited = time.monotonic() - self.created_t
        if waited < self.wait_timeout and any(p.get_subscription_count() == 0
                                              for p in self.pubs.values()):
            return False
        if self.start_t is None:
            self.start_t = time.monotonic() + self.settle
        return time.monotonic() >= self.start_t

    def on_tick(self) -> None:
        """Publish every message that is due."""
        if self.done or not self.ready():
            return
        for _ in range(BATCH):
            try:
                msg = self.pending or next(self.messages, None)
            except BagError as exc:
                self.get_logger().error(f"stopped after {self.published} messages: "
                                        f"{clip_text(exc)}")
                self.done, self.exit_code = True, 1
                return
            if msg is None:
                self.get_logger().info(f"played {self.published} messages")
                self.done = True
                return
            if self.first_log_ns is None:
                self.first_log_ns = msg.log_time_ns
            due = self.start_t + (msg.log_time_ns - self.first_log_ns) / 1e9 / (self.rate or 1)
            if self.rate and time.monotonic() < due:
                self.pending = msg
                return
            self.pending = None
            self.publish(msg)

    def publish(self, msg: BagMessage) -> None:
        """``/clock`` first when the log time moved on, then the stored bytes."""
        if self.clock_pub is not None and msg.log_time_ns > self.last_clock_ns:
            self.clock_pub.publish(codecs.encode_clock(msg.log_time_ns))
            self.last_clock_ns = msg.log_time_ns
        self.pubs[msg.topic].publish(bytes(msg.message))
        self.published += 1

    def on_shutdown(self) -> None:
        """Wait until reliable subscribers acknowledged the last messages; release the bag."""
        wait_for_acks(list(self.pubs.values()))
        self.reader.close()


def main(args: list[str] | None = None) -> int:
    """Console script ``orbit-player``."""
    return run(PlayerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

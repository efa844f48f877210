"""The recorder node: topics in, one rosbag2 bag (a directory, or a bare ``.mcap``) out.

``path`` names a rosbag2 directory (``metadata.yaml`` + ``<name>_0.mcap``, as
``ros2 bag record -s mcap`` writes) or, ending in ``.mcap``, a bare file. Every chosen topic
(parameter ``topics``, comma-separated names or contract roles; default: every topic of the
contract) is subscribed raw, so the CDR bytes go to :class:`orbit_msgs_py.bag.BagWriter`
untouched. A contract role or name is subscribed at once with its contract type and offered
QoS (so the reliable sensor streams are recorded reliably, and ``/tf_static`` is received
however late the recorder starts); any other topic name (e.g. ``/rosout``) is looked up in the
graph every ``DISCOVERY_PERIOD_S`` until a publisher offers it, then subscribed with its
discovered type and a QoS that matches every publisher (:func:`adapted_qos`), and its offered
profiles go into the bag. The bag holds the names resolved in the recorder's namespace
(``/drone1/camera/image_raw`` under ``-r __ns:=/drone1``). The image is subscribed last: the
sim's start-up barrier (``wait_for_subscribers``) counts image subscriptions, and the other
subscriptions, announced before it, are matched by then, so the bag starts at step 0 of the
run (and the sim's lazy publishing does not skip a topic of step 0). The log time of a
message is its receive time on the node clock (sim time under ``use_sim_time``); the
publish time is the message's own stamp (``header.stamp``, or ``clock`` of ``/clock``) read
straight from the CDR bytes, else the log time.

Chunks are zstd-compressed and hold at most ``chunk_size`` uncompressed bytes. Every
``flush_period`` seconds of wall time the open chunk is closed and everything written is
handed to the OS, so a crash (even ``kill -9``) loses at most the messages since the last
flush: never more than one chunk or ``flush_period`` seconds; :func:`orbit_msgs_py.bag.salvage`
recovers the rest. On SIGINT/SIGTERM the file is closed with its summary and rosbag2
metadata, and the run's totals (messages, bytes, write time per message, CPU) are logged.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from orbit_msgs_py.bag import DEFAULT_CHUNK_SIZE, BagError, BagWriter
from orbit_msgs_py.contract import TOPICS, TopicSpec, msg_class, resolve_topics, spec_for_topic
from orbit_msgs_py.runtime import NodeStartError, OrbitNode, run

DISCOVERY_PERIOD_S = 0.2
"""How often the recorder looks for the publishers of the topics outside the contract."""
STAMPED_FIRST_FIELDS = ("std_msgs/Header", "builtin_interfaces/Time")
"""A message whose first field has one of these types starts with its stamp."""
_CDR_LE = 0x01


def has_leading_stamp(msg_type: type) -> bool:
    """Whether the serialized message starts with a ``builtin_interfaces/Time``."""
    fields = list(msg_type.get_fields_and_field_types().values())
    return bool(fields) and fields[0] in STAMPED_FIRST_FIELDS


def split_topics(text: str) -> tuple[list[TopicSpec], list[str]]:
    """The contract specs and the other topic names of a comma-separated ``topics``
    parameter ('' = every contract topic). A name with a ``/`` outside the contract is a
    graph topic; a bare word must be a contract role (ValueError naming it otherwise)."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        return resolve_topics(""), []
    specs: list[TopicSpec] = []
    others: list[str] = []
    for name in names:
        if "/" in name and spec_for_topic(name) is None:
            if name not in others:
                others.append(name)
        else:
            specs.extend(s for s in resolve_topics(name) if s not in specs)
    return specs, others


RECORD_DEPTH = 1000
"""History depth of every recording subscription. The node takes messages one by one in
Python, slower than a lockstep sim publishes a whole step; with the publishers' shallow
keep-last depth (5 for the sensors) a recorder falling a few steps behind would lose the
oldest. A deep reader history lets DDS acknowledge at once and the node catch up (1000
images of 84x84 are 21 MB)."""


def recording_qos(qos: QoSProfile) -> QoSProfile:
    """``qos`` as the recorder subscribes it: the same reliability and durability, keep-last
    at least :data:`RECORD_DEPTH` deep."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(int(qos.depth), RECORD_DEPTH),
                      reliability=qos.reliability, durability=qos.durability)


def adapted_qos(offered: list[QoSProfile]) -> QoSProfile:
    """A subscription QoS that matches every offered profile, as ``ros2 bag record`` adapts
    it: reliable only if every publisher is, transient-local only if every one is, keep-last
    as deep as the deepest publisher (at least 10)."""
    reliable = bool(offered) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max([10, *(int(q.depth) for q in offered)]),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def cdr_stamp_ns(data: bytes) -> int | None:
    """The leading ``builtin_interfaces/Time`` of a CDR message in ns, None if unreadable."""
    if len(data) < 12:
        return None
    order = "<" if data[1] == _CDR_LE else ">"
    sec, nanosec = struct.unpack_from(f"{order}iI", data, 4)
    ns = sec * 1_000_000_000 + nanosec
    return ns if ns >= 0 else None


class RecorderNode(OrbitNode):
    """Writes every message of the chosen topics to one bag."""

    def __init__(self) -> None:
        super().__init__("orbit_recorder")
        path = self.param("path", "", "output bag directory, or .mcap file")
        topics = self.param("topics", "", "comma-separated topic names or roles ('' = all "
                            "contract topics; other names are discovered in the graph)")
        chunk_size = self.param("chunk_size", DEFAULT_CHUNK_SIZE, "uncompressed chunk bytes")
        compression = self.param("compression", "zstd", "zstd | lz4 | none")
        flush_period = self.param("flush_period", 1.0, "close the open chunk this often (s)")
        overwrite = self.param("overwrite", False, "replace an existing file")
        if not path:
            raise NodeStartError("parameter path: the output bag is required")
        try:
            specs, others = split_topics(topics)
            self.writer = BagWriter(path, chunk_size=chunk_size, compression=compression,
                                    overwrite=overwrite)
            for spec in specs:
                self.writer.add_topic(self.resolve_topic_name(spec.name), spec.type_name,
                                      spec.qos)
        except (BagError, ValueError) as exc:
            raise NodeStartError(str(exc)) from None

        for spec in sorted(specs, key=lambda s: s is TOPICS["image"]):  # the image last
            self.create_subscription(spec.msg_type, spec.name, self.writer_for(spec),
                                     recording_qos(spec.qos), raw=True)
        self.pending = {self.resolve_topic_name(name) for name in others}
        """Graph topics not subscribed yet: their publishers are not discovered."""
        if self.pending:
            self.discovery_timer = self.steady_timer(DISCOVERY_PERIOD_S, self.on_discover)
        if flush_period > 0:
            self.steady_timer(flush_period, self.on_flush)

        self.bytes = 0
        self.write_s = 0.0
        self.cpu0 = time.process_time()
        self.get_logger().info(f"recording {len(specs)} topics to {path}"
                               + (f", waiting for {', '.join(sorted(self.pending))}"
                                  if self.pending else ""))

    def on_discover(self) -> None:
        """Subscribe to every pending graph topic that a publisher now offers."""
        types = dict(self.get_topic_names_and_types())
        for topic in sorted(self.pending & types.keys()):
            offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
            if not offered:
                continue
            self.pending.discard(topic)
            type_name = types[topic][0]
            try:
                spec = TopicSpec(topic, msg_class(type_name), adapted_qos(offered))
                self.writer.add_topic(topic, type_name, offered)
            except (BagError, ValueError) as exc:
                self.get_logger().error(f"not recording {topic}: {exc}")
                continue
            self.create_subscription(spec.msg_type, topic, self.writer_for(spec),
                                     recording_qos(spec.qos), raw=True)
            self.get_logger().info(f"recording {topic} ({type_name})")
        if not self.pending:
            self.discovery_timer.cancel()

    def writer_for(self, spec: TopicSpec) -> Callable[[bytes], None]:
        """The raw callback of one topic."""
        stamped = has_leading_stamp(spec.msg_type)
        topic, type_name = self.resolve_topic_name(spec.name), spec.type_name

        def on_message(data: bytes) -> None:
            t0 = time.perf_counter()
            log_ns = self.get_clock().now().nanoseconds
            stamp = cdr_stamp_ns(data) if stamped else None
            self.writer.write(topic, type_name, data, log_ns, log_ns if stamp is None else stamp)
            self.bytes += len(data)
            self.write_s += time.perf_counter() - t0

        return on_message

    def on_flush(self) -> None:
        """Close the open chunk, so a crash loses at most this period's messages."""
        self.writer.flush()

    def on_shutdown(self) -> None:
        """Close the bag (summary, rosbag2 metadata) and log the totals."""
        count = self.writer.message_count
        self.writer.close()
        per_msg_us = 1e6 * self.write_s / count if count else 0.0
        where = self.writer.directory or self.writer.path
        self.get_logger().info(
            f"wrote {count} messages ({self.bytes / 1e6:.2f} MB of CDR) to {where}; "
            f"{per_msg_us:.1f} us per message, {time.process_time() - self.cpu0:.2f} s CPU"
            + (f"; never published: {', '.join(sorted(self.pending))}" if self.pending else ""))


def main(args: list[str] | None = None) -> int:
    """Console script ``orbit-recorder``."""
    return run(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

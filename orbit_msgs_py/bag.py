"""MCAP recordings in rosbag2's layout, readable by ``ros2 bag``, Foxglove and the mcap CLI.

A bag is either a rosbag2 directory, as ``ros2 bag record -s mcap`` writes it (``DIR/`` with
``metadata.yaml`` and the one file ``DIR/<name>_0.mcap``), or a bare ``.mcap`` file; a path
that does not end in ``.mcap`` is a directory. Every reader here accepts both
(:func:`bag_file`). The writer of a directory writes ``metadata.yaml`` when it opens the
bag, refreshes it on every :meth:`BagWriter.flush` and writes it for good on close, so a
killed recorder leaves a directory that lists its topics (salvage rebuilds the counts).

What a file holds (as rosbag2's mcap storage plugin writes it, Jazzy):

* header profile ``ros2``; one schema per type, named ``pkg/msg/Type``, encoding ``ros2msg``,
  data = the ``.msg`` text followed, for every dependency (depth first, each once), by a line
  of 80 ``=``, a line ``MSG: pkg/Type`` and that type's ``.msg`` text;
* one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (a YAML
  list of QoS profiles, rosbag2 metadata version 9 spelling) and ``topic_type_hash`` (the
  RIHS01 hash from the installed ``share/<pkg>/msg/<Type>.json``);
* zstd-compressed chunks with message indexes and a summary section;
* on close, a metadata record ``rosbag2`` whose ``serialized_metadata`` is the YAML of
  rosbag2's BagMetadata (version 9, ``ros_distro: jazzy``); the record also carries
  ``ros_distro``.

Only message classes and ``rclpy.serialization`` are used from ROS; no context is needed.
Every failure of the mcap library on bad input surfaces as :class:`BagError`. The reading side
(:class:`BagReader`, :func:`bag_file`, ...) is in the ROS-free :mod:`orbit_msgs_py.bag_reader`
and re-exported here.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import sys
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml
from mcap.exceptions import McapError
from mcap.records import (
    Attachment,
    Message,
    Metadata,
)
from mcap.writer import LIBRARY_IDENTIFIER as MCAP_LIBRARY
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import serialize_message

from orbit_msgs_py.bag_reader import (  # noqa: F401 - the ROS-free reading side, re-exported
    MCAP_MAGIC,
    METADATA_FILE,
    METADATA_KEY,
    BagError,
    BagMessage,
    BagReader,
    DecodeMode,
    RecordScan,
    bag_file,
    check_chunks,
    check_magic,
    chunk_messages,
    is_directory_path,
    read_metadata_file,
)
from orbit_msgs_py.contract import RELIABLE_QOS, TOPICS, msg_type_name, spec_for_topic

ROS_DISTRO = "jazzy"
METADATA_VERSION = 9
MIN_CHUNK_SIZE = 1024
MAX_CHUNK_SIZE = 64 * 1024 * 1024
DEFAULT_CHUNK_SIZE = 1024 * 1024
DELIMITER = "=" * 80
LIBRARY = f"orbit_msgs_py; {MCAP_LIBRARY}"
_PRIMITIVES = frozenset(
    (
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
        "wstring",
    )
)
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


# --- message definitions ----------------------------------------------------------------------


def _split_type(type_name: str) -> tuple[str, str]:
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise BagError(f"not a message type name: {type_name!r} (expected pkg/msg/Type)")


def normalize_type_name(type_name: str) -> str:
    """``pkg/msg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``."""
    pkg, name = _split_type(type_name)
    return f"{pkg}/msg/{name}"


@functools.cache
def find_share_dir(package: str) -> Path:
    """``share/<package>`` of an installed interface package.

    Looks in ``$AMENT_PREFIX_PATH``, the interpreter prefix, and above the package's Python
    module (a pip-installed ROS lives under the venv's ``share/``).
    """
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    spec = importlib.util.find_spec(package)
    if spec is not None and spec.origin:
        prefixes.extend(str(p) for p in Path(spec.origin).parents)
    for prefix in prefixes:
        candidate = Path(prefix) / "share" / package
        if candidate.is_dir():
            return candidate
    raise BagError(f"package {package!r} is not installed (no share/{package} found)")


def _msg_text(pkg: str, name: str) -> str:
    path = find_share_dir(pkg) / "msg" / f"{name}.msg"
    try:
        return path.read_text()
    except OSError as exc:
        raise BagError(f"no message definition for {pkg}/msg/{name} ({path})") from exc


def _dependencies(text: str, package: str) -> list[str]:
    deps: set[str] = set()
    for line in text.splitlines():
        fields = line.split("#", 1)[0].split()
        if len(fields) < 2:
            continue
        base = fields[0].split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        if base == "Header":
            deps.add("std_msgs/Header")
        elif "/" in base:
            pkg, name = _split_type(base)
            deps.add(f"{pkg}/{name}")
        else:
            deps.add(f"{package}/{base}")
    return sorted(deps)


@functools.cache
def message_definition(type_name: str) -> str:
    """The full ``ros2msg`` text of a type with its dependency closure, as rosbag2 writes it."""
    pkg, name = _split_type(type_name)
    seen: set[str] = set()

    def expand(pkg: str, name: str, depth: int) -> str:
        if depth > 50:
            raise BagError(f"message definition of {type_name} nests too deeply")
        text = _msg_text(pkg, name)
        out = [text]
        for dep in _dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            dpkg, dname = dep.split("/")
            out.append(f"\n{DELIMITER}\nMSG: {dep}\n")
            out.append(expand(dpkg, dname, depth + 1))
        return "".join(out)

    return expand(pkg, name, 0)


@functools.cache
def type_description_hash(type_name: str) -> str:
    """The RIHS01 type hash of an installed type, or ``""`` if its .json is not installed."""
    pkg, name = _split_type(type_name)
    try:
        path = find_share_dir(pkg) / "msg" / f"{name}.json"
        entries = json.loads(path.read_text()).get("type_hashes", [])
    except (BagError, OSError, ValueError):
        return ""
    full = f"{pkg}/msg/{name}"
    return next((e["hash_string"] for e in entries if e.get("type_name") == full), "")


# --- QoS as rosbag2 serializes it -------------------------------------------------------------


def _duration_dict(d: Duration) -> dict[str, int]:
    sec, nsec = divmod(d.nanoseconds, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def qos_to_dict(qos: QoSProfile) -> dict[str, Any]:
    """One QoS profile in rosbag2's (metadata version 9) YAML form."""
    return {
        "history": HistoryPolicy(qos.history).short_key,
        "depth": int(qos.depth),
        "reliability": ReliabilityPolicy(qos.reliability).short_key,
        "durability": DurabilityPolicy(qos.durability).short_key,
        "deadline": _duration_dict(qos.deadline),
        "lifespan": _duration_dict(qos.lifespan),
        "liveliness": LivelinessPolicy(qos.liveliness).short_key,
        "liveliness_lease_duration": _duration_dict(qos.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def qos_profiles_to_yaml(profiles: Iterable[QoSProfile]) -> str:
    """The ``offered_qos_profiles`` channel metadata string for these profiles."""
    return yaml.safe_dump([qos_to_dict(q) for q in profiles], sort_keys=False)


def _policy(cls: Any, value: Any, default: Any) -> Any:
    try:
        return cls(int(value)) if isinstance(value, int) else cls[str(value).upper()]
    except (KeyError, ValueError):
        return default


def _duration(d: Any) -> Duration:
    d = d or {}
    return Duration(seconds=int(d.get("sec", 0)), nanoseconds=int(d.get("nsec", 0)))


def qos_profiles_from_yaml(text: str) -> list[QoSProfile]:
    """Parse ``offered_qos_profiles`` (version 9 strings or older integer enums).

    An ``unknown`` history (what rosbag2 records from a live graph) becomes keep-last.
    """
    try:
        items = yaml.safe_load(text) if text else []
    except yaml.YAMLError as exc:
        raise BagError(f"offered_qos_profiles is not YAML: {exc}") from exc
    profiles = []
    for item in items or []:
        history = _policy(HistoryPolicy, item.get("history"), HistoryPolicy.KEEP_LAST)
        if history in (HistoryPolicy.UNKNOWN, HistoryPolicy.SYSTEM_DEFAULT):
            history = HistoryPolicy.KEEP_LAST
        depth = int(item.get("depth", 0)) or 10
        profiles.append(
            QoSProfile(
                history=history,
                depth=depth,
                reliability=_policy(
                    ReliabilityPolicy, item.get("reliability"), ReliabilityPolicy.RELIABLE
                ),
                durability=_policy(
                    DurabilityPolicy, item.get("durability"), DurabilityPolicy.VOLATILE
                ),
                deadline=_duration(item.get("deadline")),
                lifespan=_duration(item.get("lifespan")),
                liveliness=_policy(
                    LivelinessPolicy, item.get("liveliness"), LivelinessPolicy.SYSTEM_DEFAULT
                ),
                liveliness_lease_duration=_duration(item.get("liveliness_lease_duration")),
                avoid_ros_namespace_conventions=bool(
                    item.get("avoid_ros_namespace_conventions", False)
                ),
            )
        )
    return profiles


# --- writer -----------------------------------------------------------------------------------


class _Topic:
    __slots__ = ("channel_id", "count", "encoding", "qos_yaml", "seq", "type_hash", "type_name")

    def __init__(self, channel_id: int, type_name: str, encoding: str, metadata: dict) -> None:
        self.channel_id = channel_id
        self.type_name = type_name
        self.encoding = encoding
        self.qos_yaml = metadata.get("offered_qos_profiles", "")
        self.type_hash = metadata.get("topic_type_hash", "")
        self.count = 0
        self.seq = 0


def _yaml_list(text: str) -> list[Any]:
    try:
        value = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []


class BagWriter:
    """Writes one ``.mcap`` file in rosbag2's layout, or a rosbag2 directory around it.

    ``path`` ending in ``.mcap`` is the file; any other path is a bag directory (created; an
    existing one must be empty unless ``overwrite``) holding ``metadata.yaml`` and
    ``<name>_0.mcap``, as ``ros2 bag record -s mcap`` writes it. ``chunk_size`` (bytes,
    1 KiB..64 MiB) bounds the uncompressed chunk; ``compression`` is ``"zstd"``, ``"lz4"`` or
    ``"none"``. ``custom_data`` lands in the rosbag2 metadata.
    Thread-safe; use as a context manager or call :meth:`close` (idempotent).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        custom_data: dict[str, str] | None = None,
        overwrite: bool = False,
    ) -> None:
        if not MIN_CHUNK_SIZE <= int(chunk_size) <= MAX_CHUNK_SIZE:
            raise ValueError(
                f"chunk_size must be in [{MIN_CHUNK_SIZE}, {MAX_CHUNK_SIZE}], got {chunk_size}"
            )
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}")
        self.directory = Path(path) if is_directory_path(path) else None
        """The bag directory, or None for a bare ``.mcap`` file."""
        if self.directory is not None:
            self.path = self.directory / f"{self.directory.name}_0.mcap"
            if self.directory.is_file() or (self.directory.is_dir() and not overwrite
                                            and any(self.directory.iterdir())):
                raise BagError(f"{self.directory} exists and is not an empty directory "
                               "(pass overwrite=True to replace its bag)")
            try:
                self.directory.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise BagError(f"cannot create {self.directory}: {exc}") from exc
        else:
            self.path = Path(path)
            if self.path.exists() and not overwrite:
                raise BagError(f"{self.path} exists (pass overwrite=True to replace it)")
        self._custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._lock = threading.Lock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._closed = False
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - owned until close()
        except OSError as exc:
            raise BagError(f"cannot create {self.path}: {exc}") from exc
        try:
            self._writer = McapWriter(
                self._file,
                chunk_size=int(chunk_size),
                compression=_COMPRESSION[compression],
                index_types=IndexType.ALL,
            )
            self._writer.start(profile="ros2", library=LIBRARY)
            self._write_metadata_file()
        except (McapError, BagError) as exc:
            self._file.close()
            raise BagError(f"cannot write {self.path}: {exc}") from exc

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(t.count for t in self._topics.values())

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_topic(
        self,
        topic: str,
        type_name: str,
        qos: QoSProfile | Iterable[QoSProfile] | None = None,
    ) -> None:
        """Register ``topic`` with its type and offered QoS profiles.

        Without ``qos`` the contract's profile for that topic name is used (or reliable
        keep-last 10). A recorder passes the profiles the publishers actually offer.
        """
        type_name = normalize_type_name(type_name)
        if isinstance(qos, QoSProfile):
            qos = [qos]
        if qos is None:
            spec = spec_for_topic(topic)
            qos = [spec.qos if spec and spec.type_name == type_name else RELIABLE_QOS]
        metadata = {
            "offered_qos_profiles": qos_profiles_to_yaml(qos),
            "topic_type_hash": type_description_hash(type_name),
        }
        with self._lock:
            self._check_open()
            if topic in self._topics:
                self._check_type(topic, type_name)
                return
            text = message_definition(type_name)
            self._add_channel(topic, type_name, "ros2msg", text.encode(), "cdr", metadata)

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.path} is closed")

    def _check_type(self, topic: str, type_name: str) -> None:
        known = self._topics[topic].type_name
        if known != type_name:
            raise BagError(f"topic {topic} is recorded as {known}, not {type_name}")

    def _add_channel(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
        metadata: dict[str, str],
    ) -> _Topic:
        try:
            schema_id = self._schemas.get(schema_name) if schema_name else 0
            if schema_id is None:
                schema_id = self._writer.register_schema(schema_name, schema_encoding, schema_data)
                self._schemas[schema_name] = schema_id
            channel_id = self._writer.register_channel(
                topic, message_encoding, schema_id, dict(metadata)
            )
        except (McapError, OSError) as exc:
            raise BagError(f"cannot register {topic} in {self.path}: {exc}") from exc
        entry = _Topic(channel_id, schema_name, message_encoding, metadata)
        self._topics[topic] = entry
        return entry

    def write(
        self,
        topic: str,
        type_name: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Write one already-serialized CDR message (what a recorder receives raw)."""
        type_name = normalize_type_name(type_name)
        if topic not in self._topics:
            self.add_topic(topic, type_name)
        with self._lock:
            self._check_open()
            self._check_type(topic, type_name)
            self._write_locked(self._topics[topic], data, log_time_ns, publish_time_ns)

    def _write_locked(
        self, entry: _Topic, data: bytes, log_time_ns: int, publish_time_ns: int | None
    ) -> None:
        log_time_ns = int(log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or publish_time_ns < 0:
            raise BagError(f"negative timestamp ({log_time_ns}, {publish_time_ns})")
        try:
            self._writer.add_message(
                entry.channel_id, log_time_ns, bytes(data), publish_time_ns, entry.seq
            )
        except (McapError, OSError) as exc:
            raise BagError(f"cannot write to {self.path}: {exc}") from exc
        entry.seq = (entry.seq + 1) & 0xFFFFFFFF
        entry.count += 1
        self._start_ns = log_time_ns if self._start_ns is None else min(self._start_ns, log_time_ns)
        self._end_ns = max(self._end_ns, log_time_ns)

    def write_msg(
        self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Serialize an rclpy message and write it."""
        self.write(topic, msg_type_name(msg), serialize_message(msg), log_time_ns, publish_time_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write an extra MCAP metadata record (the ``rosbag2`` one is written on close)."""
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def flush(self) -> None:
        """Close the current chunk and push it to the OS, so a crash loses nothing before it."""
        with self._lock:
            self._check_open()
            try:
                self._writer.flush()
                self._file.flush()
            except (McapError, OSError) as exc:
                raise BagError(f"cannot flush {self.path}: {exc}") from exc
            self._write_metadata_file()

    def _write_metadata_file(self) -> None:
        """(Re)write ``metadata.yaml`` of a bag directory, atomically; nothing for a file."""
        if self.directory is None:
            return
        path = self.directory / METADATA_FILE
        tmp = path.with_name(f".{METADATA_FILE}.tmp")
        try:
            tmp.write_text(yaml.safe_dump({METADATA_KEY: self.rosbag2_metadata()},
                                          sort_keys=False))
            os.replace(tmp, path)
        except OSError as exc:
            raise BagError(f"cannot write {path}: {exc}") from exc

    def rosbag2_metadata(self) -> dict[str, Any]:
        """rosbag2's BagMetadata (version 9) for what was written so far."""
        start = self._start_ns or 0
        duration = self._end_ns - start if self._start_ns is not None else 0
        name = self.path.name
        count = self.message_count
        topics = [
            {
                "topic_metadata": {
                    "name": topic,
                    "type": t.type_name,
                    "serialization_format": t.encoding,
                    "offered_qos_profiles": _yaml_list(t.qos_yaml),
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.count,
            }
            for topic, t in self._topics.items()
        ]
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [name],
            "files": [
                {
                    "path": name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": dict(self._custom_data),
            "ros_distro": ROS_DISTRO,
        }

    def close(self) -> None:
        """Write the rosbag2 metadata record, the summary and the footer; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                serialized = yaml.safe_dump(self.rosbag2_metadata(), sort_keys=False)
                self._writer.add_metadata(
                    "rosbag2", {"serialized_metadata": serialized, "ros_distro": ROS_DISTRO}
                )
                self._writer.finish()
            except (McapError, OSError) as exc:
                raise BagError(f"cannot finish {self.path}: {exc}") from exc
            finally:
                self._file.close()
            self._write_metadata_file()


# --- info -------------------------------------------------------------------------------------


def _episodes(reader: BagReader, topic: str) -> dict[str, Any]:
    from orbit_msgs_py.codecs import decode_step_info
    from orbit_msgs_py.validate import MessageError

    steps: dict[int, int] = {}
    invalid = 0
    for m in reader.messages(topics=topic, decode="rclpy"):
        try:
            episode = int(decode_step_info(m.message)["episode"])
        except MessageError:
            invalid += 1
            continue
        steps[episode] = steps.get(episode, 0) + 1
    return {"count": len(steps), "steps": dict(sorted(steps.items())), "invalid": invalid}


def info(path: str | os.PathLike, info_topic: str | None = None) -> dict[str, Any]:
    """Summary of a recording: topics, types, counts, time span, episodes (from step info:
    ``info_topic``, by default the first topic named ``.../orbit/step_info``, so a graph
    recorded in a namespace has its episodes too).

    Raises :class:`BagError` for a missing, foreign or truncated file (salvage the latter) and
    for a corrupt chunk (named by :func:`check_chunks`).
    """
    with BagReader(path) as reader:
        check_chunks(reader)
        summary = reader.summary
        counts: dict[int, int] = {}
        start = end = 0
        stats = summary.statistics if summary is not None else None
        if stats is not None:
            counts = dict(stats.channel_message_counts)
            start, end = stats.message_start_time, stats.message_end_time
        else:
            times = []
            for _, channel, message in reader._raw(None, False):
                counts[channel.id] = counts.get(channel.id, 0) + 1
                times.append(message.log_time)
            start, end = (min(times), max(times)) if times else (0, 0)
        meta = reader.metadata
        topics = {
            c.topic: {
                "type": reader._type_of(c),
                "count": counts.get(c.id, 0),
                "type_hash": c.metadata.get("topic_type_hash", ""),
            }
            for c in reader.channels.values()
        }
        episodes = None
        if info_topic is None:
            info_topic = next((t for t in sorted(topics)
                               if t.endswith(TOPICS["step_info"].absolute)), "")
        if info_topic in topics and topics[info_topic]["count"]:
            episodes = _episodes(reader, info_topic)
        chunk_indexes = summary.chunk_indexes if summary is not None else []
        total = sum(counts.values())
        return {
            "path": str(reader.path),
            "directory": str(path) if Path(path).is_dir() else None,
            "size_bytes": reader.path.stat().st_size,
            "profile": reader.header.profile if reader.header else "",
            "library": reader.header.library if reader.header else "",
            "ros_distro": meta.get("ros_distro", ""),
            "messages": total,
            "start_ns": start if total else 0,
            "end_ns": end if total else 0,
            "duration_ns": end - start if total else 0,
            "duration_s": (end - start) / 1e9 if total else 0.0,
            "chunks": len(chunk_indexes),
            "compression": sorted({ci.compression or "none" for ci in chunk_indexes}),
            "topics": topics,
            "episodes": episodes,
        }


# --- salvage ----------------------------------------------------------------------------------


def salvage(
    in_path: str | os.PathLike,
    out_path: str | os.PathLike,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Copy every complete chunk and message of a damaged recording into a valid, indexed bag.

    ``in_path`` and ``out_path`` are bag directories or ``.mcap`` files (either way round);
    the input is only read, and a salvaged directory gets a fresh ``metadata.yaml``.

    Reads records sequentially (no seeking, so a missing summary or footer does not matter)
    and stops at the first incomplete record; a complete chunk with a bad CRC is skipped
    (its messages are lost; later messages survive if their channel is known, from an
    earlier chunk or from a still-readable summary section).
    Schemas, channel metadata (QoS, type hash), other metadata records and attachments are
    kept; a fresh rosbag2 metadata record is written. Returns ``{"messages", "channels",
    "truncated", "error", "chunks", "skipped_chunks", "skipped_messages", "bytes_read",
    "bytes_total"}``.
    """
    src = bag_file(in_path)
    if not src.is_file():
        raise BagError(f"no such bag file: {src}")
    check_magic(src)
    out = Path(out_path)
    if out.resolve() in (src.resolve(), src.parent.resolve()):
        raise BagError(f"salvage {src} into a new bag, not into itself")
    scan = RecordScan(src)
    scan.seed_from_summary()
    channel_map: dict[int, _Topic] = {}
    messages = skipped = 0
    custom: dict[str, str] = {}
    with BagWriter(out_path, chunk_size=chunk_size, overwrite=overwrite) as out:
        for record in scan.records():
            if isinstance(record, Message):
                entry = channel_map.get(record.channel_id)
                if entry is None:
                    entry = _salvage_channel(out, scan, record.channel_id)
                    if entry is None:
                        skipped += 1
                        continue
                    channel_map[record.channel_id] = entry
                out._write_locked(entry, record.data, record.log_time, record.publish_time)
                messages += 1
            elif isinstance(record, Metadata):
                if record.name == "rosbag2":
                    custom = _custom_data(record)
                else:
                    out.add_metadata(record.name, record.metadata)
            elif isinstance(record, Attachment):
                out._writer.add_attachment(
                    record.create_time, record.log_time, record.name, record.media_type, record.data
                )
        out._custom_data.update(custom)
    return {
        "messages": messages,
        "channels": len(channel_map),
        "truncated": scan.truncated,
        "error": scan.error,
        "chunks": scan.chunks,
        "skipped_chunks": scan.skipped_chunks,
        "skipped_messages": skipped,
        "bytes_read": scan.offset,
        "bytes_total": scan.size,
    }


def _salvage_channel(out: BagWriter, scan: RecordScan, channel_id: int) -> _Topic | None:
    channel = scan.channels.get(channel_id)
    if channel is None:
        return None
    schema = scan.schemas.get(channel.schema_id)
    if channel.schema_id != 0 and schema is None:
        return None
    if channel.topic in out._topics:
        return out._topics[channel.topic]
    return out._add_channel(
        channel.topic,
        schema.name if schema else "",
        schema.encoding if schema else "",
        schema.data if schema else b"",
        channel.message_encoding,
        dict(channel.metadata),
    )


def _custom_data(record: Metadata) -> dict[str, str]:
    try:
        meta = yaml.safe_load(record.metadata.get("serialized_metadata", "")) or {}
    except yaml.YAMLError:
        return {}
    custom = meta.get("custom_data") or {}
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}

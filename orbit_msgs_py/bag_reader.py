"""Reading recordings (rosbag2 directories or bare ``.mcap`` files) without ROS.

:class:`BagReader` reads a bag's topics, metadata and messages, as CDR bytes (``raw``),
decoded from the schemas in the file (``mcap``, with ``mcap_ros2``) or, only when asked
(``rclpy``), into the installed rclpy classes; the last mode imports rclpy when it is used,
nothing else here does, so :mod:`orbit_trainer.from_bag` replays a bag where ROS is not
installed. The layout, the writer, ``info`` and ``salvage`` are in :mod:`orbit_msgs_py.bag`,
which re-exports everything here.
"""

from __future__ import annotations

import functools
import io
import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path, PurePath
from typing import Any, Literal, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream
from mcap_ros2.decoder import DecoderFactory

MCAP_MAGIC = b"\x89MCAP0\r\n"

METADATA_FILE = "metadata.yaml"
"""The rosbag2 metadata file of a bag directory."""

METADATA_KEY = "rosbag2_bagfile_information"
"""The top-level key of ``metadata.yaml``."""


class BagError(Exception):
    """A recording cannot be written or read; the text says which file and why."""


# --- bag directories --------------------------------------------------------------------------


def is_directory_path(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a rosbag2 directory (an existing one, or anything not ``.mcap``)."""
    p = Path(path)
    return p.is_dir() or p.suffix != ".mcap"


def read_metadata_file(directory: str | os.PathLike) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` of a bag directory's ``metadata.yaml``."""
    path = Path(directory) / METADATA_FILE
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"cannot read {path}: {exc}") from None
    info = data.get(METADATA_KEY) if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{path} has no {METADATA_KEY} mapping: not a rosbag2 metadata file")
    return info


def bag_file(path: str | os.PathLike) -> Path:
    """The ``.mcap`` file of a bag: ``path`` itself, or the one file a bag directory's
    ``metadata.yaml`` lists (without a metadata file, the directory's only ``.mcap``).

    BagError for another storage (sqlite3), a split bag (several files) or a directory
    without a recording."""
    p = Path(path)
    if not p.is_dir():
        return p
    if (p / METADATA_FILE).is_file():
        info = read_metadata_file(p)
        storage = info.get("storage_identifier")
        if storage != "mcap":
            raise BagError(f"{p}: storage {storage!r}; only mcap bags are read here")
        files = info.get("relative_file_paths") or []
        if not isinstance(files, list) or len(files) != 1:
            raise BagError(f"{p}: metadata lists {len(files) if isinstance(files, list) else 0}"
                           " files; only a bag of one file is read here")
        return p / PurePath(str(files[0])).name
    mcaps = sorted(p.glob("*.mcap"))
    if len(mcaps) != 1:
        raise BagError(f"{p} is not a bag: no {METADATA_FILE} and {len(mcaps)} .mcap files")
    return mcaps[0]


# --- low-level record scan (for truncated files) ----------------------------------------------


def check_magic(path: Path) -> None:
    """BagError unless ``path`` is a file that starts with the MCAP magic."""
    if not path.is_file():
        raise BagError(f"no such bag file: {path}")
    try:
        with open(path, "rb") as f:
            magic = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc}") from exc
    if magic != MCAP_MAGIC:
        raise BagError(f"{path} is not an MCAP file (bad magic)")


class RecordScan:
    """Reads the records of a file one by one, stopping cleanly at the first incomplete or
    broken one."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.size = path.stat().st_size
        self.header: Header | None = None
        self.footer = False
        self.truncated = False
        self.error = ""
        self.offset = 0
        self.chunks = 0
        self.skipped_chunks = 0
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}

    def seed_from_summary(self) -> None:
        """Learn schemas and channels from the summary section, if the file still has one.

        The mcap writer puts schema and channel records inside chunks; with the summary's
        copies, messages after a corrupt chunk that defined their channel stay recoverable.
        """
        try:
            with open(self.path, "rb") as f:
                summary = SeekingReader(f).get_summary()
        except Exception:  # no usable summary: a truncated file, the common case
            return
        if summary is not None:
            self.schemas.update(summary.schemas)
            self.channels.update(summary.channels)

    def _stop(self, error: str) -> None:
        self.truncated = True
        self.error = error

    def records(self) -> Iterator[Any]:
        """Yield Schema, Channel, Message, Metadata and Attachment records in file order."""
        with open(self.path, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise BagError(f"{self.path} is not an MCAP file (bad magic)")
            self.offset = len(MCAP_MAGIC)
            while not self.footer:
                head = f.read(9)
                if len(head) < 9:
                    self._stop(f"file ends at byte {self.size} before the footer")
                    return
                opcode, length = struct.unpack("<BQ", head)
                if self.offset + 9 + length > self.size:
                    self._stop(
                        f"record (opcode 0x{opcode:02x}) at byte {self.offset} needs "
                        f"{9 + length} bytes, file ends at byte {self.size}"
                    )
                    return
                raw = head + f.read(length)
                try:
                    record = next(
                        StreamReader(io.BytesIO(raw), skip_magic=True, emit_chunks=True).records
                    )
                except Exception as exc:  # a corrupt record: nothing after it can be trusted
                    self._stop(f"unreadable record at byte {self.offset}: {exc!r}")
                    return
                self.offset += len(raw)
                yield from self._expand(record)
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                self._stop("footer is not followed by the closing magic")

    def _expand(self, record: Any) -> Iterator[Any]:
        if isinstance(record, Header):
            self.header = record
        elif isinstance(record, Footer):
            self.footer = True
        elif isinstance(record, Chunk):
            try:
                inner = breakup_chunk(record, validate_crc=True)
            except Exception:  # complete but corrupt chunk: skip it, keep going
                self.skipped_chunks += 1
                return
            self.chunks += 1
            for r in inner:
                yield from self._expand(r)
        elif isinstance(record, Schema):
            self.schemas[record.id] = record
            yield record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
            yield record
        elif isinstance(record, (Message, Metadata, Attachment)):
            yield record
        elif isinstance(record, DataEnd):
            return


# --- reader -----------------------------------------------------------------------------------


_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")


def chunk_messages(chunk: Chunk, channel_ids: set[int] | None = None) -> Iterator[Message]:
    """The Message records of a chunk on ``channel_ids`` (None: every channel), in order.

    The chunk is decompressed by the mcap library; its records are then walked by their
    lengths, and only wanted messages are built (the library's ``breakup_chunk`` parses all).
    """
    stream, size = get_chunk_data_stream(chunk)
    data = stream.read(size)
    offset = 0
    while offset < size:
        start = offset
        if start + _RECORD_HEAD.size > size:
            raise McapError(f"chunk record header at byte {start} overruns the chunk ({size})")
        opcode, length = _RECORD_HEAD.unpack_from(data, start)
        body = start + _RECORD_HEAD.size
        offset = body + length
        if offset > size:
            raise McapError(f"chunk record at byte {start} overruns the chunk ({size})")
        if opcode != Opcode.MESSAGE:
            continue
        if length < _MESSAGE_HEAD.size:
            raise McapError(f"message record at byte {start} is too short ({length} bytes)")
        channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
        if channel_ids is None or channel_id in channel_ids:
            yield Message(channel_id=channel_id, log_time=log_time,
                          data=data[body + _MESSAGE_HEAD.size:offset],
                          publish_time=publish_time, sequence=sequence)


class BagMessage(NamedTuple):
    """One message read back from a bag."""

    topic: str
    type_name: str
    message: Any
    log_time_ns: int
    publish_time_ns: int


DecodeMode = Literal["mcap", "rclpy", "raw"]


class BagReader:
    """Reads a recording: a bag directory or a ``.mcap`` file (see :func:`bag_file`).

    A file that was not closed cleanly (no footer) raises :class:`BagError` unless
    ``allow_truncated``; then messages are read in file order up to the first incomplete
    record, and :attr:`truncated` / :attr:`error` say what was skipped.
    """

    def __init__(self, path: str | os.PathLike, allow_truncated: bool = False) -> None:
        self.path = bag_file(path)
        """The ``.mcap`` file read."""
        check_magic(self.path)
        self.truncated = False
        self.error = ""
        self._file = open(self.path, "rb")  # noqa: SIM115 - owned until close()
        self._reader: SeekingReader | None = SeekingReader(self._file)
        try:
            self.header = self._reader.get_header()
            self.summary = self._reader.get_summary()
            if self.summary is None:
                raise McapError("file has no summary section")
            self.schemas = dict(self.summary.schemas)
            self.channels = dict(self.summary.channels)
        except Exception as exc:  # anything the library raises on a damaged file
            self._file.close()
            self._reader = None
            if not allow_truncated:
                raise BagError(
                    f"{self.path} is truncated or was not closed cleanly ({exc!r}); "
                    "recover it with salvage() or open it with allow_truncated=True"
                ) from exc
            self._scan_only()

    def _scan_only(self) -> None:
        scan = RecordScan(self.path)
        for _ in scan.records():
            pass
        self.header = scan.header
        self.summary = None
        self.schemas = scan.schemas
        self.channels = scan.channels
        self.truncated = scan.truncated
        self.error = scan.error

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the file."""
        self._file.close()

    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> type name."""
        return {c.topic: self._type_of(c) for c in self.channels.values()}

    def _type_of(self, channel: Channel) -> str:
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""

    @property
    def metadata(self) -> dict[str, Any]:
        """The rosbag2 BagMetadata of the file, or {} if it has none."""
        for record in self.metadata_records():
            if record.name == "rosbag2" and "serialized_metadata" in record.metadata:
                try:
                    return yaml.safe_load(record.metadata["serialized_metadata"]) or {}
                except yaml.YAMLError as exc:
                    raise BagError(f"{self.path}: bad rosbag2 metadata: {exc}") from exc
        return {}

    def metadata_records(self) -> list[Metadata]:
        """Every MCAP metadata record."""
        if self._reader is None:
            return [r for r in RecordScan(self.path).records() if isinstance(r, Metadata)]
        try:
            return list(self._reader.iter_metadata())
        except Exception as exc:
            raise BagError(f"{self.path}: cannot read metadata: {exc!r}") from exc

    def __iter__(self) -> Iterator[BagMessage]:
        return self.messages()

    def _raw(
        self, topics: list[str] | None, log_time_order: bool
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        if self._reader is not None:
            try:
                if log_time_order or not self.summary.chunk_indexes:
                    yield from self._reader.iter_messages(topics=topics,
                                                          log_time_order=log_time_order)
                else:
                    yield from self._chunked_in_file_order(topics)
            except Exception as exc:
                raise BagError(f"{self.path}: cannot read messages: {exc!r}") from exc
            return
        scan = RecordScan(self.path)
        for record in scan.records():
            if not isinstance(record, Message) or record.channel_id not in scan.channels:
                continue
            channel = scan.channels[record.channel_id]
            if topics is None or channel.topic in topics:
                yield scan.schemas.get(channel.schema_id), channel, record

    def _chunked_in_file_order(
        self, topics: list[str] | None
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """The messages of an indexed file in chunk-index order, as the mcap reader yields
        them with ``log_time_order=False``, but parsing only the records of ``topics``.

        Only chunks that index a wanted channel (or index none) are read; inside a chunk a
        message on another channel is skipped by its record length, unparsed.
        """
        channels = self.channels
        wanted = {cid for cid, c in channels.items() if topics is None or c.topic in topics}
        for index in self.summary.chunk_indexes:
            if index.message_index_offsets and wanted.isdisjoint(index.message_index_offsets):
                continue
            self._file.seek(index.chunk_start_offset + 1 + 8)
            chunk = Chunk.read(ReadDataStream(self._file))
            for message in chunk_messages(chunk, wanted):
                channel = channels[message.channel_id]
                yield self.schemas.get(channel.schema_id), channel, message

    def messages(
        self,
        topics: str | Iterable[str] | None = None,
        decode: DecodeMode = "mcap",
        log_time_order: bool = True,
    ) -> Iterator[BagMessage]:
        """Iterate messages, optionally of some topics only.

        ``decode``: ``"mcap"`` decodes with ``mcap_ros2``'s DecoderFactory from the schema
        text in the file (no installed types needed), ``"rclpy"`` deserializes into the
        installed rclpy class, ``"raw"`` yields the CDR bytes. In file order
        (``log_time_order=False``) an indexed file is read chunk by chunk with
        :func:`chunk_messages`, so other topics cost nothing but their decompression.
        """
        if decode not in ("mcap", "rclpy", "raw"):
            raise ValueError(f"decode must be 'mcap', 'rclpy' or 'raw', not {decode!r}")
        wanted = [topics] if isinstance(topics, str) else None if topics is None else list(topics)
        decoders: dict[int, Any] = {}
        factory = DecoderFactory()
        for schema, channel, message in self._raw(wanted, log_time_order):
            type_name = schema.name if schema is not None else ""
            if decode == "raw":
                payload: Any = message.data
            else:
                fn = decoders.get(channel.id)
                if fn is None:
                    fn = self._decoder(decode, factory, schema, channel)
                    decoders[channel.id] = fn
                try:
                    payload = fn(message.data)
                except Exception as exc:
                    raise BagError(
                        f"{self.path}: cannot decode a {type_name} message on {channel.topic} "
                        f"at {message.log_time} ns: {exc!r}"
                    ) from exc
            yield BagMessage(
                channel.topic, type_name, payload, message.log_time, message.publish_time
            )

    def _decoder(
        self, mode: str, factory: DecoderFactory, schema: Schema | None, channel: Channel
    ) -> Any:
        where = f"{self.path}: topic {channel.topic}"
        if schema is None:
            raise BagError(f"{where} has no schema, only raw reading is possible")
        if mode == "rclpy":
            from rclpy.serialization import deserialize_message

            from orbit_msgs_py.contract import msg_class

            try:
                cls = msg_class(schema.name)
            except ValueError as exc:
                raise BagError(f"{where}: {exc}") from exc
            return functools.partial(deserialize_message, message_type=cls)
        try:
            fn = factory.decoder_for(channel.message_encoding, schema)
        except Exception as exc:
            raise BagError(f"{where}: cannot parse schema {schema.name!r}: {exc!r}") from exc
        if fn is None:
            raise BagError(
                f"{where}: no ROS 2 decoder for encoding {channel.message_encoding!r} / "
                f"schema encoding {schema.encoding!r}"
            )
        return fn


def check_chunks(reader: BagReader) -> None:
    """Read, decompress and CRC-check every chunk a summary indexes; BagError naming the first
    corrupt one (its index, byte offset and topics)."""
    if reader.summary is None:
        return
    for i, ci in enumerate(reader.summary.chunk_indexes):
        try:
            reader._file.seek(ci.chunk_start_offset)
            head = reader._file.read(_RECORD_HEAD.size)
            opcode, length = _RECORD_HEAD.unpack(head)
            if opcode != Opcode.CHUNK or length != ci.chunk_length - _RECORD_HEAD.size:
                raise McapError(f"no chunk record of {ci.chunk_length} bytes there")
            chunk = Chunk.read(ReadDataStream(reader._file))
            for _ in breakup_chunk(chunk, validate_crc=True):
                pass
        except Exception as exc:  # struct, zstd, lz4 and mcap errors alike
            topics = sorted(reader.channels[c].topic if c in reader.channels else f"#{c}"
                            for c in ci.message_index_offsets)
            raise BagError(
                f"{reader.path}: chunk {i} of {len(reader.summary.chunk_indexes)} at byte "
                f"{ci.chunk_start_offset} (topics {', '.join(topics) or '-'}) is corrupt "
                f"({type(exc).__name__}: {str(exc)[:120]})") from None

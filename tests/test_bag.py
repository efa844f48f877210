"""rosbag2-layout MCAP bags: write, read back, schema format, info, salvage, bad input."""

from __future__ import annotations

import array
import json
import math
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped, Vector3
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import HistoryPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray

from orbit_msgs_py import codecs as c
from orbit_msgs_py.bag import (
    DELIMITER,
    BagError,
    BagReader,
    BagWriter,
    find_share_dir,
    info,
    message_definition,
    qos_profiles_from_yaml,
    qos_profiles_to_yaml,
    salvage,
    type_description_hash,
)
from orbit_msgs_py.contract import (
    REWARD_TERMS,
    STEP_NS,
    TOPICS,
    msg_class,
    msg_type_name,
    spec_for_topic,
    step_stamp_ns,
)
from orbit_policy.observation import odometry_keys
from orbit_trainer.from_bag import bag_transitions, step_period_ns

REPO = Path(__file__).resolve().parents[1]
RNG = np.random.default_rng(1)


def step_messages(k: int, episode: int, steps_per_episode: int,
                  step_ns: int = STEP_NS) -> list[tuple[str, object]]:
    """One sim step's worth of messages on the contract's topics (step period ``step_ns``)."""
    ns = step_stamp_ns(k, step_ns=step_ns)
    rgb = RNG.integers(0, 256, (84, 84, 3), dtype=np.uint8)
    terms = dict(zip(REWARD_TERMS, RNG.normal(size=len(REWARD_TERMS)).tolist(), strict=True))
    step = k % steps_per_episode
    return [
        (TOPICS["clock"].absolute, c.encode_clock(ns)),
        (TOPICS["image"].absolute, c.encode_image(rgb, ns)),
        (TOPICS["scan"].absolute, c.encode_scan(RNG.uniform(0.2, 8.0, 360), ns, 8.0)),
        (TOPICS["odom"].absolute, c.encode_odom(RNG.normal(size=3), 0.4, RNG.normal(size=3), ns)),
        (TOPICS["cmd_vel"].absolute, c.encode_twist(RNG.normal(size=3))),
        (TOPICS["teacher_cmd_vel"].absolute, c.encode_twist_stamped(RNG.normal(size=3), ns)),
        (
            TOPICS["obstacles"].absolute,
            c.encode_obstacles(RNG.uniform(0.5, 2, (3, 7)), RNG.uniform(0.5, 2, (3, 4)), ns),
        ),
        (TOPICS["reference_path"].absolute,
         c.encode_reference_path(RNG.normal(size=(10, 3)), ns, step_ns=step_ns)),
        (TOPICS["reward"].absolute, c.encode_reward(terms, ns)),
        (
            TOPICS["step_info"].absolute,
            c.encode_step_info(
                {"step": step, "episode": episode, "collision": False, "S_actual": 0.5}, ns
            ),
        ),
        ("/debug/q_values",  # a topic outside the contract
         Float32MultiArray(data=array.array("f", RNG.normal(size=4).astype(np.float32)))),
    ]


def write_bag(path: Path, steps: int = 30, steps_per_episode: int = 12, step_ns: int = STEP_NS,
              **kw):
    """Write ``steps`` steps; returns the list of (topic, msg, log_time_ns) in write order."""
    written = []
    with BagWriter(path, **kw) as bag:
        for k in range(steps):
            ns = step_stamp_ns(k, step_ns=step_ns)
            for topic, msg in step_messages(k, k // steps_per_episode, steps_per_episode,
                                            step_ns):
                log_ns = ns + 1000
                bag.write_msg(topic, msg, log_ns, ns)
                written.append((topic, msg, log_ns))
    return written


def _byte(v) -> int:
    return v[0] if isinstance(v, bytes) else int(v)


def assert_fields_equal(expected, actual, path: str = "msg") -> None:
    """Compare an rclpy message field by field with a decoded (mcap_ros2 or rclpy) one."""
    for name, ftype in expected.get_fields_and_field_types().items():
        a, b = getattr(expected, name), getattr(actual, name)
        where = f"{path}.{name}"
        if hasattr(a, "get_fields_and_field_types"):
            assert_fields_equal(a, b, where)
        elif ftype == "octet":
            assert _byte(a) == _byte(b), where
        elif ftype in ("sequence<uint8>", "sequence<octet>"):
            assert bytes(a) == bytes(b), where
        elif ftype == "float":
            assert np.float32(a) == np.float32(b), where
        elif ftype == "sequence<float>":
            np.testing.assert_array_equal(np.asarray(a, np.float32), np.asarray(b, np.float32))
        elif ftype.startswith("sequence<") or ftype.endswith("]"):
            assert len(a) == len(b), where
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                if hasattr(x, "get_fields_and_field_types"):
                    assert_fields_equal(x, y, f"{where}[{i}]")
                else:
                    assert x == y, f"{where}[{i}]"
        else:
            assert a == b, where


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "good.mcap"
    return path, write_bag(path)


# --- round trip -------------------------------------------------------------------------------


def test_read_back_with_mcap_ros2_decoder_compares_fields(good_bag):
    path, written = good_bag
    with BagReader(path) as bag:
        got = list(bag.messages(log_time_order=False))
    assert len(got) == len(written)
    for (topic, msg, log_ns), m in zip(written, got, strict=True):
        assert (m.topic, m.log_time_ns, m.type_name) == (topic, log_ns, msg_type_name(msg))
        assert m.publish_time_ns == log_ns - 1000
        assert_fields_equal(msg, m.message)


def test_read_back_with_the_official_reader_and_rclpy_mode(good_bag):
    path, written = good_bag
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages(log_time_order=False))
    assert len(decoded) == len(written)
    image_topic = TOPICS["image"].absolute
    with BagReader(path) as bag:
        first = next(bag.messages(topics=image_topic, decode="rclpy"))
        raw = next(bag.messages(topics=[image_topic], decode="raw"))
        n_images = sum(1 for _ in bag.messages(topics=image_topic, decode="raw"))
    expected = next(msg for topic, msg, _ in written if topic == image_topic)
    assert isinstance(first.message, Image) and first.message == expected
    assert isinstance(raw.message, bytes)  # CDR padding is not zeroed: compare decoded fields
    assert deserialize_message(raw.message, Image) == expected
    assert n_images == 30
    np.testing.assert_array_equal(c.decode_image(first.message), c.decode_image(expected))


def test_codecs_decode_mcap_ros2_messages_like_rclpy_ones(good_bag):
    path, _ = good_bag
    decoders = {
        TOPICS["clock"].absolute: c.decode_clock,
        TOPICS["image"].absolute: c.decode_image,
        TOPICS["scan"].absolute: lambda m: c.decode_scan(m).ranges,
        TOPICS["odom"].absolute: lambda m: c.decode_odom(m).velocity,
        TOPICS["cmd_vel"].absolute: c.decode_twist,
        TOPICS["teacher_cmd_vel"].absolute: c.decode_twist_stamped,
        TOPICS["obstacles"].absolute: lambda m: np.concatenate(c.decode_obstacles(m), axis=None),
        TOPICS["reference_path"].absolute: lambda m: c.decode_reference_path(m).positions,
        TOPICS["reward"].absolute: c.decode_reward,
        TOPICS["step_info"].absolute: c.decode_step_info,
        "/debug/q_values": lambda m: np.asarray(m.data, dtype=np.float32),
    }
    with BagReader(path) as bag:
        dynamic = list(bag.messages(log_time_order=False))
        typed = list(bag.messages(decode="rclpy", log_time_order=False))
    for a, b in zip(dynamic, typed, strict=True):
        x, y = decoders[a.topic](a.message), decoders[b.topic](b.message)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y


# --- file layout ------------------------------------------------------------------------------


def test_layout_profile_encodings_channels_and_chunks(good_bag):
    path, _ = good_bag
    with open(path, "rb") as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    assert summary.chunk_indexes and {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "cdr"
        assert schema.encoding == "ros2msg"
        assert re.fullmatch(r"\w+/msg/\w+", schema.name)
        assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert ch.metadata["topic_type_hash"] == type_description_hash(schema.name)
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        profiles = yaml.safe_load(ch.metadata["offered_qos_profiles"])
        assert isinstance(profiles, list) and len(profiles) == 1
        spec = spec_for_topic(ch.topic)
        expected = spec.qos.reliability.short_key if spec else "reliable"
        assert profiles[0]["reliability"] == expected
        assert profiles[0]["history"] == "keep_last"
    assert set(metadata) == {"rosbag2"}
    assert metadata["rosbag2"]["ros_distro"] == "jazzy"
    meta = yaml.safe_load(metadata["rosbag2"]["serialized_metadata"])
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["ros_distro"] == "jazzy" and meta["relative_file_paths"] == ["good.mcap"]
    assert meta["message_count"] == 30 * 11
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]
    }
    assert counts == dict.fromkeys(counts, 30) and len(counts) == 11
    image = next(
        t["topic_metadata"]
        for t in meta["topics_with_message_count"]
        if t["topic_metadata"]["name"] == "/camera/image_raw"
    )
    assert image["type"] == "sensor_msgs/msg/Image" and image["serialization_format"] == "cdr"
    assert image["offered_qos_profiles"][0]["reliability"] == "reliable"  # REP-2003
    assert meta["starting_time"]["nanoseconds_since_epoch"] == 1000
    assert meta["duration"]["nanoseconds"] == 29 * STEP_NS


def test_type_hash_comes_from_the_installed_type_description():
    share = find_share_dir("sensor_msgs")
    entries = json.loads((share / "msg" / "Image.json").read_text())["type_hashes"]
    assert type_description_hash("sensor_msgs/msg/Image") == entries[0]["hash_string"]
    assert entries[0]["type_name"] == "sensor_msgs/msg/Image"


def _non_primitive_field_types(text: str, package: str) -> set[str]:
    primitives = {"bool", "byte", "char", "string", "wstring", "float32", "float64"}
    primitives |= {f"{s}int{n}" for s in ("", "u") for n in (8, 16, 32, 64)}
    found = set()
    for line in text.splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        base = re.split(r"[\[<]", line.split()[0])[0]
        if base not in primitives:
            found.add(base if "/" in base else f"{package}/{base}")
    return found


def test_schema_text_has_complete_closure_in_rosbag2_spelling():
    text = message_definition("visualization_msgs/msg/MarkerArray")
    sections = text.split(f"\n{DELIMITER}\n")
    assert all(len(line) == 80 for line in text.splitlines() if set(line) == {"="})
    assert sections[0] == (find_share_dir("visualization_msgs") / "msg/MarkerArray.msg").read_text()
    names = []
    for section in sections[1:]:
        first, body = section.split("\n", 1)
        assert re.fullmatch(r"MSG: \w+/\w+", first), first
        pkg, name = first[5:].split("/")
        assert body == (find_share_dir(pkg) / "msg" / f"{name}.msg").read_text()
        names.append(first[5:])
    assert "/msg/" not in "".join(line for line in text.splitlines() if line.startswith("MSG:"))
    assert len(names) == len(set(names))
    expected = {
        "visualization_msgs/Marker",
        "visualization_msgs/MeshFile",
        "visualization_msgs/UVCoordinate",
        "std_msgs/Header",
        "std_msgs/ColorRGBA",
        "builtin_interfaces/Time",
        "builtin_interfaces/Duration",
        "geometry_msgs/Pose",
        "geometry_msgs/Point",
        "geometry_msgs/Quaternion",
        "geometry_msgs/Vector3",
        "sensor_msgs/CompressedImage",
    }
    assert set(names) == expected
    referenced = _non_primitive_field_types(sections[0], "visualization_msgs")
    for section in sections[1:]:
        first, body = section.split("\n", 1)
        referenced |= _non_primitive_field_types(body, first[5:].split("/")[0])
    assert referenced <= set(names)


def test_qos_yaml_roundtrip_and_jazzy_recorded_form():
    qos = TOPICS["image"].qos
    back = qos_profiles_from_yaml(qos_profiles_to_yaml([qos, TOPICS["cmd_vel"].qos]))
    assert back == [qos, TOPICS["cmd_vel"].qos]
    recorded = textwrap.dedent(
        """\
        - history: unknown
          depth: 10
          reliability: reliable
          durability: volatile
          deadline: {sec: 9223372036, nsec: 854775807}
          lifespan: {sec: 9223372036, nsec: 854775807}
          liveliness: automatic
          liveliness_lease_duration: {sec: 9223372036, nsec: 854775807}
          avoid_ros_namespace_conventions: false
        """
    )
    (p,) = qos_profiles_from_yaml(recorded)
    assert (p.history, p.depth, p.reliability) == (
        HistoryPolicy.KEEP_LAST,
        10,
        ReliabilityPolicy.RELIABLE,
    )
    assert p.deadline.nanoseconds == 2**63 - 1


# --- info -------------------------------------------------------------------------------------


def test_info_on_a_good_bag(good_bag):
    path, _ = good_bag
    summary = info(path)
    assert summary["messages"] == 330 and summary["profile"] == "ros2"
    assert summary["ros_distro"] == "jazzy" and summary["compression"] == ["zstd"]
    assert summary["start_ns"] == 1000 and summary["duration_ns"] == 29 * STEP_NS
    assert summary["topics"]["/camera/image_raw"] == {
        "type": "sensor_msgs/msg/Image",
        "count": 30,
        "type_hash": type_description_hash("sensor_msgs/msg/Image"),
    }
    assert summary["episodes"] == {"count": 3, "steps": {0: 12, 1: 12, 2: 6}, "invalid": 0}
    json.dumps(summary)


def test_bad_inputs_raise_bag_error(tmp_path, chunked_bag):
    with pytest.raises(BagError, match="no such bag file"):
        info(tmp_path / "missing.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("hello, not a bag\n")
    for fn in (info, BagReader, lambda p: salvage(p, tmp_path / "out.mcap")):
        with pytest.raises(BagError, match="not an MCAP file"):
            fn(text)
    path, order, chunks, _ = chunked_bag
    cut = tmp_path / "cut.mcap"
    offset = chunks[len(chunks) // 2][0] + 100
    cut.write_bytes(path.read_bytes()[:offset])
    with pytest.raises(BagError, match="truncated"):
        info(cut)
    with BagReader(cut, allow_truncated=True) as partial:
        got = [(m.topic, m.log_time_ns, m.message) for m in partial.messages(decode="raw")]
        assert partial.truncated and f"file ends at byte {offset}" in partial.error
        assert set(partial.topics) == {t for t, _, _ in got}
    assert got == order[: expected_after_cut(chunks, offset)] and got


def test_writer_guards(tmp_path):
    path = tmp_path / "w.mcap"
    with pytest.raises(ValueError):
        BagWriter(path, chunk_size=10)
    with pytest.raises(ValueError):
        BagWriter(path, compression="bz2")
    bag = BagWriter(path)
    with pytest.raises(BagError, match=r"no message definition|not installed"):
        bag.write("/x", "foo_msgs/msg/Bar", b"\0\1\0\0", 0)
    with pytest.raises(BagError, match="not a message type name"):
        bag.write("/x", "Bar", b"", 0)
    bag.write_msg("/cmd_vel", c.encode_twist([1.0, 0.0, 0.0]), 5)
    with pytest.raises(BagError, match="recorded as geometry_msgs/msg/Twist"):
        bag.write_msg("/cmd_vel", c.encode_twist_stamped([1.0, 0.0, 0.0], 0), 6)
    with pytest.raises(BagError, match="negative"):
        bag.write_msg("/cmd_vel", c.encode_twist([1.0, 0.0, 0.0]), -1)
    bag.close()
    bag.close()
    with pytest.raises(BagError, match="closed"):
        bag.write_msg("/cmd_vel", c.encode_twist([1.0, 0.0, 0.0]), 7)
    with pytest.raises(BagError, match="exists"):
        BagWriter(path)
    assert info(path)["messages"] == 1


def test_undecodable_schema_is_a_bag_error(tmp_path):
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2")
        sid = w.register_schema("foo_msgs/msg/Bar", "ros2msg", b"this is not ] a msg [ file")
        cid = w.register_channel("/bar", "cdr", sid)
        w.add_message(cid, 1, b"\0\1\0\0\1\2\3\4", 1)
        w.finish()
    with BagReader(path) as bag:
        assert bag.topics == {"/bar": "foo_msgs/msg/Bar"}
        assert [m.message for m in bag.messages(decode="raw")] == [b"\0\1\0\0\1\2\3\4"]
        with pytest.raises(BagError, match="foo_msgs/msg/Bar"):
            list(bag.messages(decode="mcap"))
        with pytest.raises(BagError, match="not installed"):
            list(bag.messages(decode="rclpy"))
    assert info(path)["topics"]["/bar"]["count"] == 1


# --- salvage ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def chunked_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("chunked") / "rec.mcap"
    write_bag(path, steps=20, chunk_size=8 * 1024)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        order = [
            (ch.topic, m.log_time, m.data)
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]
        chunks = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            n = sum(1 for r in breakup_chunk(chunk) if isinstance(r, Message))
            chunks.append((ci.chunk_start_offset + ci.chunk_length, n))
    data_end = max(end for end, _ in chunks)
    return path, order, chunks, data_end


def expected_after_cut(chunks, offset: int) -> int:
    return sum(n for end, n in chunks if end <= offset)


def test_salvage_recovers_every_complete_chunk(tmp_path, chunked_bag):
    path, order, chunks, data_end = chunked_bag
    data = path.read_bytes()
    assert len(chunks) >= 20
    ends = [end for end, _ in chunks]
    offsets = {
        9,
        40,
        ends[0] - 1,
        ends[0],
        ends[3] + 5,
        ends[len(ends) // 2],
        ends[len(ends) // 2] + 1000,
        ends[-1] - 1,
        data_end + 40,
        len(data) - 30,
        len(data) - 1,
    }
    for offset in sorted(offsets):
        cut = tmp_path / f"cut_{offset}.mcap"
        cut.write_bytes(data[:offset])
        with pytest.raises(BagError):
            BagReader(cut)
        out = tmp_path / f"fixed_{offset}.mcap"
        report = salvage(cut, out)
        expected = expected_after_cut(chunks, offset)
        assert report["messages"] == expected, offset
        assert report["truncated"] and report["error"]
        assert report["skipped_chunks"] == 0
        with BagReader(out) as fixed:
            got = [
                (m.topic, m.log_time_ns, m.message)
                for m in fixed.messages(decode="raw", log_time_order=False)
            ]
            assert fixed.metadata["message_count"] == expected
        assert got == order[:expected]
        if expected:
            assert report["channels"] == len({t for t, _, _ in got})
            assert info(out)["messages"] == expected


def test_salvage_of_an_intact_bag_is_a_faithful_copy(tmp_path, chunked_bag):
    path, order, _, _ = chunked_bag
    report = salvage(path, tmp_path / "copy.mcap")
    assert report["truncated"] is False and report["error"] == ""
    assert report["messages"] == len(order) and report["channels"] == 11
    with BagReader(path) as a, BagReader(tmp_path / "copy.mcap") as b:
        assert a.topics == b.topics
        meta_a = {c.topic: c.metadata for c in a.channels.values()}
        meta_b = {c.topic: c.metadata for c in b.channels.values()}
        assert meta_a == meta_b
        schemas_a = {s.name: s.data for s in a.schemas.values()}
        assert schemas_a == {s.name: s.data for s in b.schemas.values()}


def test_salvage_skips_a_corrupt_chunk_and_keeps_going(tmp_path, chunked_bag):
    path, order, chunks, _ = chunked_bag
    data = bytearray(path.read_bytes())
    end_of_third = chunks[2][0]
    data[end_of_third - 20] ^= 0xFF  # inside chunk 3's compressed payload
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    report = salvage(bad, tmp_path / "fixed.mcap")
    assert report["skipped_chunks"] == 1 and not report["truncated"]
    assert report["messages"] == len(order) - chunks[2][1]
    with BagReader(bad) as reader, pytest.raises(BagError, match="cannot"):
        list(reader.messages())


def test_salvage_after_kill_9_mid_write(tmp_path):
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(
        f"""
        import sys
        import numpy as np
        from orbit_msgs_py import codecs as c
        from orbit_msgs_py.bag import BagWriter
        bag = BagWriter({str(path)!r}, chunk_size=4096)
        k = 0
        while True:
            ns = k * {STEP_NS}
            image = c.encode_image(np.zeros((84, 84, 3), np.uint8), ns)
            bag.write_msg("/camera/image_raw", image, ns)
            bag.write_msg("/cmd_vel", c.encode_twist([0.1, 0.0, 0.0]), ns)
            k += 1
            if k % 10 == 0:
                bag.flush()
                print(2 * k, flush=True)
        """
    )
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        flushed = 0
        while flushed < 200:
            line = proc.stdout.readline()
            assert line, "writer exited early"
            flushed = int(line)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    with pytest.raises(BagError, match="truncated"):
        info(path)
    report = salvage(path, tmp_path / "recovered.mcap")
    assert report["messages"] >= flushed and report["channels"] == 2
    summary = info(tmp_path / "recovered.mcap")
    assert summary["messages"] == report["messages"]
    assert summary["topics"]["/camera/image_raw"]["count"] >= flushed // 2


def test_salvage_refuses_to_clobber(tmp_path, chunked_bag):
    path = chunked_bag[0]
    out = tmp_path / "out.mcap"
    shutil.copy(path, out)
    with pytest.raises(BagError, match="exists"):
        salvage(path, out)
    assert salvage(path, out, overwrite=True)["messages"] > 0


# --- CDR fast path and bag transitions ---------------------------------------------------------


def cdr_samples() -> list[object]:
    """Messages of every type CDR_READERS handles, with odd sizes, strings and values."""
    rgb = RNG.integers(0, 256, (84, 84, 3), dtype=np.uint8)
    odd = Image(height=1, width=2, encoding="bgr8", is_bigendian=1, step=6,
                data=array.array("B", range(6)))
    odd.header.frame_id = "kamera-é"
    multi = c.encode_step_info({"step": 3, "episode": 1, "collision": True, "note": "ünï"}, 7)
    multi.status.append(DiagnosticStatus(level=DiagnosticStatus.ERROR, name="", message="m",
                                         hardware_id="h" * 9))
    out: list[object] = [c.encode_image(rgb, 123_456_789_012), odd, Image(), multi,
                         c.encode_reward(dict.fromkeys(REWARD_TERMS, -1.25), 5), DiagnosticArray(),
                         Twist(linear=Vector3(x=1e300, y=-0.0, z=5e-324),
                               angular=Vector3(z=-math.inf)), Twist()]
    for n in range(9):  # every frame id length: the twist's alignment after it moves
        msg = c.encode_twist_stamped(RNG.normal(size=3), 2**31 * 10**9 - 1, yaw_rate=0.5)
        msg.header.frame_id = "f" * n
        out.append(msg)
        odom = c.encode_odom(RNG.normal(size=3), RNG.uniform(-3, 3), RNG.normal(size=3), 9,
                             yaw_rate=-0.25, child_frame_id="c" * n)
        odom.pose.covariance = RNG.normal(size=36)
        odom.twist.covariance[n] = -7.5
        out.append(odom)
    return out


def test_cdr_readers_match_rclpy_field_by_field(good_bag):
    samples = [(serialize_message(m), type(m)) for m in cdr_samples()]
    path, _ = good_bag
    with BagReader(path) as bag:
        samples += [(m.message, msg_class(m.type_name)) for m in bag.messages(decode="raw")
                    if m.type_name in c.CDR_READERS]
    assert {msg_type_name(t) for _, t in samples} == set(c.CDR_READERS)
    for data, cls in samples:
        assert_fields_equal(deserialize_message(data, cls),
                            c.CDR_READERS[msg_type_name(cls)](data), cls.__name__)


def test_cdr_strings_read_like_rclpy():
    base = serialize_message(DiagnosticArray(status=[DiagnosticStatus(
        name="s", values=[KeyValue(key="abc", value="xyz"), KeyValue(key="k", value="v")])]))
    at = base.index(b"abc\0")
    for patch in (b"a\0c\0", b"abcd", b"\xffb\xe2\0", b"ab\xe2\x82"):  # NUL inside, none, bad
        data = base[:at] + patch + base[at + 4:]
        assert_fields_equal(deserialize_message(data, DiagnosticArray),
                            c.diagnostic_array_from_cdr(data))


def test_cdr_big_endian_payloads_read_like_rclpy():
    values = (1.5, -2.0, 3.25, 0.0, -0.0, 7.0)
    twist = b"\0\0\0\0" + struct.pack(">6d", *values)
    stamped = (b"\0\0\0\0" + struct.pack(">iII", 5, 7, 3) + b"ab\0" + b"\0"
               + struct.pack(">6d", *values))
    for data, cls in ((twist, Twist), (stamped, TwistStamped)):
        assert_fields_equal(deserialize_message(data, cls),
                            c.CDR_READERS[msg_type_name(cls)](data))


def test_cdr_readers_reject_truncated_and_corrupt_payloads():
    small = [(c.encode_image(np.zeros((1, 2, 3), np.uint8), 9), partial(c.decode_image,
                                                                         height=1, width=2)),
             (c.encode_step_info({"step": 0, "episode": 0}, 9), c.decode_step_info),
             (c.encode_twist(np.ones(3)), c.decode_twist),
             (c.encode_twist_stamped(np.ones(3), 9), c.decode_twist_stamped),
             (c.encode_odom(np.ones(3), 0.5, np.ones(3), 9), c.decode_odom)]
    for msg, decode in small:
        data, read = serialize_message(msg), c.CDR_READERS[msg_type_name(type(msg))]
        decode(read(data))
        for cut in range(len(data)):
            with pytest.raises(c.MessageError, match=r"CDR|XCDR1"):
                read(data[:cut])
            with pytest.raises((RuntimeError, c.MessageError)):  # rclpy: one or the other
                decode(deserialize_message(data[:cut], type(msg)))
    info = serialize_message(c.encode_step_info({"step": 0, "episode": 0}, 9))
    huge = struct.pack("<I", 2**31)
    frame_length, status_count = 12, 20  # offsets after the stamp and the empty frame id
    for data, reason in [
        (b"\x00\x06\x00\x00" + info[4:], "not an XCDR1 payload"),
        (info[:frame_length] + huge + info[frame_length + 4:], "ends inside"),
        (info[:status_count] + huge + info[status_count + 4:], "claims 2147483648 items"),
    ]:
        with pytest.raises(c.MessageError, match=reason):
            c.diagnostic_array_from_cdr(data)


def test_file_order_reading_skips_other_channels_like_the_mcap_reader(chunked_bag):
    path, order, _, _ = chunked_bag
    wanted = [TOPICS["image"].absolute, TOPICS["cmd_vel"].absolute]
    with BagReader(path) as bag:
        got = [(m.topic, m.log_time_ns, m.message)
               for m in bag.messages(decode="raw", log_time_order=False)]
        some = [(m.topic, m.log_time_ns, m.message)
                for m in bag.messages(topics=wanted, decode="raw", log_time_order=False)]
    assert got == order
    assert some == [o for o in order if o[0] in wanted] and some


def assert_transitions_equal(expected: list, actual: list) -> None:
    assert len(expected) == len(actual)
    for a, b in zip(expected, actual, strict=True):
        for name in a.__dataclass_fields__:
            x, y = getattr(a, name), getattr(b, name)
            if isinstance(x, dict):  # an observation
                assert x.keys() == y.keys(), name
                for k in x:
                    assert x[k].dtype == y[k].dtype and np.array_equal(x[k], y[k]), (name, k)
            elif isinstance(x, np.ndarray):
                assert x.dtype == y.dtype and np.array_equal(x, y), name
            else:
                assert type(x) is type(y) and x == y, name


def test_bag_transitions_equal_the_bag_fields_with_either_decoder(good_bag):
    path, written = good_bag
    fast, dropped = bag_transitions([str(path)])
    slow, slow_dropped = bag_transitions([str(path)], decoder="rclpy")
    assert_transitions_equal(slow, fast)
    assert dropped == slow_dropped == {"episode cut": 2, "no next info": 1}
    assert_transitions_match(fast, written, STEP_NS)
    with pytest.raises(ValueError, match="decoder"):
        bag_transitions([str(path)], decoder="mcap")


def test_bag_transitions_take_the_odometry_keys_from_odom(good_bag, tmp_path):
    path, written = good_bag
    fast, dropped = bag_transitions([str(path)], odometry=True)
    slow, _ = bag_transitions([str(path)], decoder="rclpy", odometry=True)
    assert_transitions_equal(slow, fast)
    assert dropped == {"episode cut": 2, "no next info": 1}  # as without
    assert_transitions_match(fast, written, STEP_NS)
    odom = {log_ns - 1000: c.decode_odom(msg) for topic, msg, log_ns in written
            if topic == TOPICS["odom"].absolute}
    for t in fast:
        for obs, ns in ((t.obs, t.ns), (t.next_obs, t.ns + STEP_NS)):
            o = odom[ns]
            want = odometry_keys(o.position[2], o.velocity, o.yaw)
            assert set(want) <= set(obs)
            for k, v in want.items():
                np.testing.assert_array_equal(obs[k], v, k)
    no_odom = tmp_path / "no_odom.mcap"
    with BagWriter(no_odom) as bag:
        for topic, msg, log_ns in written:
            if topic != TOPICS["odom"].absolute:
                bag.write_msg(topic, msg, log_ns, log_ns - 1000)
    assert len(bag_transitions([str(no_odom)])[0]) == len(fast)
    with pytest.raises(BagError, match="no /odom"):
        bag_transitions([str(no_odom)], odometry=True)


def assert_transitions_match(transitions: list, written: list, step_ns: int) -> None:
    """The transitions of write_bag's 30 steps (episodes of 12) equal the written fields."""
    by_stamp = {(topic, log_ns - 1000): msg for topic, msg, log_ns in written}  # see write_bag
    assert len(transitions) == 11 + 11 + 5 and sum(t.first for t in transitions) == 3
    for t in transitions:
        assert t.ns == step_stamp_ns(12 * t.episode + t.step, step_ns=step_ns)
        nxt = t.ns + step_ns
        np.testing.assert_array_equal(t.obs["image"],
                                      c.decode_image(by_stamp["/camera/image_raw", t.ns]))
        np.testing.assert_array_equal(t.next_obs["image"],
                                      c.decode_image(by_stamp["/camera/image_raw", nxt]))
        np.testing.assert_array_equal(t.action, c.decode_twist(by_stamp["/cmd_vel", t.ns]))
        np.testing.assert_array_equal(
            t.mpc_action, c.decode_twist_stamped(by_stamp["/teacher/cmd_vel", t.ns]))
        assert t.reward == c.decode_reward(by_stamp["/orbit/reward", nxt])["total"]


def test_bag_transitions_join_at_the_step_period_the_bag_records(tmp_path):
    """A scene with dt = 0.25 s: the bag's stamps give the period (a fixed 0.4 s joins none)."""
    path, step_ns = tmp_path / "dt_0_25.mcap", 250_000_000
    written = write_bag(path, step_ns=step_ns)
    with BagReader(path) as reader:
        assert step_period_ns(reader, c.CDR_READERS[TOPICS["step_info"].type_name]) == step_ns
    transitions, dropped = bag_transitions([str(path)])
    assert dropped == {"episode cut": 2, "no next info": 1}  # as at 0.4 s
    assert_transitions_match(transitions, written, step_ns)


def test_the_step_period_needs_two_steps_of_an_episode_whole_steps_apart(tmp_path):
    read = c.CDR_READERS[TOPICS["step_info"].type_name]
    topic = TOPICS["step_info"].absolute
    cases = {"one_step_each": [(0, 0, 0), (0, 1, 400), (0, 2, 800)],  # (step, episode, ms)
             "resent": [(3, 0, 1200), (3, 0, 1200), (5, 0, 2000)],
             "uneven": [(0, 0, 0), (3, 0, 1000)]}
    periods = {}
    for name, steps in cases.items():
        path = tmp_path / f"{name}.mcap"
        with BagWriter(path) as bag:
            for step, episode, ms in steps:
                ns = ms * 1_000_000
                bag.write_msg(topic, c.encode_step_info({"step": step, "episode": episode}, ns),
                              ns)
        with BagReader(path) as reader:
            try:
                periods[name] = step_period_ns(reader, read)
            except BagError as exc:
                periods[name] = str(exc)
    assert periods["one_step_each"] is None
    assert periods["resent"] == 400_000_000  # a repeated step is skipped
    assert "not whole steps of one period apart" in periods["uneven"]


def test_bag_transitions_count_malformed_messages_and_reject_bad_bags(tmp_path):
    path = tmp_path / "damaged.mcap"
    image, info = TOPICS["image"], TOPICS["step_info"]
    with BagWriter(path) as bag:
        for k in range(6):
            ns = step_stamp_ns(k)
            for topic, msg in step_messages(k, 0, 100):
                if topic == image.absolute and k == 2:
                    data = serialize_message(msg)
                    bag.write(topic, image.type_name, data[:len(data) // 2], ns, ns)
                elif topic == info.absolute and k == 4:
                    bag.write(topic, info.type_name, b"\x00\x01\x00\x00junk", ns, ns)
                else:
                    bag.write_msg(topic, msg, ns, ns)
    results = [bag_transitions([str(path)], decoder=d) for d in ("cdr", "rclpy")]
    assert_transitions_equal(results[1][0], results[0][0])
    transitions, dropped = results[0]
    assert dropped == results[1][1] == {
        "malformed /camera/image_raw": 1, "malformed /orbit/step_info": 1,
        "no next image": 1, "no image": 1, "no next info": 2, "no info": 1}  # steps 1..5
    assert [t.step for t in transitions] == [0]

    no_teacher = tmp_path / "no_teacher.mcap"
    wrong_type = tmp_path / "wrong_type.mcap"
    with BagWriter(no_teacher) as bag, BagWriter(wrong_type) as wrong:
        for k in range(4):
            for topic, msg in step_messages(k, 0, 100):
                if topic != TOPICS["teacher_cmd_vel"].absolute:
                    bag.write_msg(topic, msg, step_stamp_ns(k))
            wrong.write_msg(image.absolute, c.encode_twist(np.zeros(3)), step_stamp_ns(k))
    assert bag_transitions([str(no_teacher)]) == ([], {"no teacher action": 4})
    assert len(bag_transitions([str(no_teacher)], require_mpc=False)[0]) == 3
    with pytest.raises(BagError, match="has type geometry_msgs/msg/Twist, expected sensor_msgs"):
        bag_transitions([str(wrong_type)])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(BagError, match="truncated"):
        bag_transitions([str(cut)])

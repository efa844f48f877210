"""Validators that reject malformed messages with a reason.

Each ``validate_*`` raises :class:`MessageError` (a ``ValueError``) naming what is wrong and
returns None otherwise. The codecs' decode functions call them, so a node can catch
``MessageError``, log it and drop the message. Validators use attribute access only, so they
accept rclpy messages and the dynamic messages that ``mcap_ros2`` decodes alike.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from orbit_msgs_py.frames import frame_matches
from orbit_msgs_py.names import (
    BASE_FRAME,
    BOXES_NS,
    CAMERA_OPTICAL_FRAME,
    IMAGE_ENCODING,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    LIDAR_FRAME,
    NS_PER_S,
    ODOM_FRAME,
    SCAN_BEAMS,
    SPHERES_NS,
)

INT32_MAX = 2**31 - 1
QUATERNION_TOLERANCE = 1e-3
LOG_TEXT_LIMIT = 200
"""Most characters of attacker-controlled text that go into an error or a log line."""
MAX_PATH_POSES = 1000
"""Most poses a Path may hold (checked before any pose is looked at)."""
MAX_MARKERS = 1000
"""Most markers a MarkerArray may hold (checked before any marker is looked at)."""
MAX_DIAGNOSTIC_VALUES = 256
"""Most key/value pairs a DiagnosticStatus may hold."""
MAX_VALUE_CHARS = 64
"""Longest DiagnosticStatus value read as a number or flag: a ``repr`` float needs 24."""
MARKER_CUBE = 1
MARKER_SPHERE = 2
MARKER_ADD = 0
MARKER_DELETEALL = 3


def clip_text(text: object, limit: int = LOG_TEXT_LIMIT) -> str:
    """``str(text)`` cut to ``limit`` characters, saying how long it was: for any text a
    message sender controls that goes into an error or a log line."""
    s = str(text)
    if len(s) <= limit:
        return s
    return f"{s[:limit]}... ({len(s)} characters)"


class MessageError(ValueError):
    """A message that breaks the topic contract; the text says why (clipped, see
    :func:`clip_text`)."""

    def __init__(self, text: str) -> None:
        super().__init__(clip_text(text))


def _finite(what: str, values: Iterable[float]) -> None:
    for v in values:
        if not math.isfinite(v):
            raise MessageError(f"{what} contains a non-finite value ({v})")


def _finite_array(what: str, buf: Any, dtype: type) -> None:
    arr = np.frombuffer(buf, dtype=dtype) if len(buf) else np.zeros(0, dtype)
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise MessageError(f"{what}[{bad}] is not finite ({arr[bad]})")


def _as_buffer(seq: Any, typecode: str) -> Any:
    if isinstance(seq, (bytes, bytearray, memoryview)):
        return seq
    if hasattr(seq, "typecode") and seq.typecode == typecode:
        return seq
    return np.asarray(seq, dtype=np.float32 if typecode == "f" else np.float64)


def validate_stamp(stamp: Any, what: str = "header.stamp") -> None:
    """A builtin_interfaces/Time with ``0 <= nanosec < 1e9`` and non-negative seconds."""
    if stamp.sec < 0:
        raise MessageError(f"{what}.sec is negative ({stamp.sec})")
    if not 0 <= stamp.nanosec < NS_PER_S:
        raise MessageError(f"{what}.nanosec out of range ({stamp.nanosec})")


def validate_header(header: Any, frame_id: str | None, what: str = "header",
                    exact: bool = False) -> None:
    """Stamp in range and, unless ``frame_id`` is None, the expected frame: ``frame_id``
    itself or, unless ``exact``, under a frame prefix (:func:`~orbit_msgs_py.frames.frame_matches`:
    ``drone1/odom`` is an ``odom``)."""
    validate_stamp(header.stamp, f"{what}.stamp")
    if frame_id is not None and not (header.frame_id == frame_id if exact
                                     else frame_matches(header.frame_id, frame_id)):
        raise MessageError(f"{what}.frame_id is {header.frame_id!r}, expected {frame_id!r}")


def _vec3(v: Any) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)


def _quat(q: Any, what: str) -> None:
    values = (q.x, q.y, q.z, q.w)
    _finite(what, values)
    norm = math.sqrt(sum(c * c for c in values))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise MessageError(f"{what} is not a unit quaternion (norm {norm:.6g})")


def _pose(pose: Any, what: str) -> None:
    _finite(f"{what}.position", _vec3(pose.position))
    _quat(pose.orientation, f"{what}.orientation")


def validate_image(
    msg: Any,
    height: int | None = IMAGE_HEIGHT,
    width: int | None = IMAGE_WIDTH,
    frame_id: str | None = CAMERA_OPTICAL_FRAME,
) -> None:
    """An rgb8 image, ``step == 3 * width``, ``height * step == len(data)``, expected size."""
    validate_header(msg.header, frame_id)
    if msg.encoding != IMAGE_ENCODING:
        raise MessageError(f"image encoding is {msg.encoding!r}, expected {IMAGE_ENCODING!r}")
    if msg.step != msg.width * 3:
        raise MessageError(f"image step {msg.step} != width * 3 = {msg.width * 3}")
    if msg.height * msg.step != len(msg.data):
        raise MessageError(
            f"image height * step = {msg.height * msg.step} != len(data) = {len(msg.data)}"
        )
    if height is not None and width is not None and (msg.height, msg.width) != (height, width):
        raise MessageError(f"image is {msg.height}x{msg.width}, expected {height}x{width}")


def validate_scan(
    msg: Any, beams: int | None = SCAN_BEAMS, frame_id: str | None = LIDAR_FRAME
) -> None:
    """Ranges that are finite or +inf (REP-117: no return; NaN and -inf are refused),
    consistent angles."""
    validate_header(msg.header, frame_id)
    n = len(msg.ranges)
    if beams is not None and n != beams:
        raise MessageError(f"scan has {n} beams, expected {beams}")
    _finite(
        "scan parameters",
        (msg.angle_min, msg.angle_max, msg.angle_increment, msg.range_min, msg.range_max),
    )
    if msg.angle_increment == 0.0:
        raise MessageError("scan angle_increment is zero")
    if not 0.0 <= msg.range_min < msg.range_max:
        raise MessageError(f"scan range limits invalid ({msg.range_min}, {msg.range_max})")
    if n:
        last = msg.angle_min + (n - 1) * msg.angle_increment
        if abs(last - msg.angle_max) > 1e-4:
            raise MessageError(
                f"scan angle_max {msg.angle_max} != angle_min + (n-1) * increment = {last}"
            )
    ranges = np.frombuffer(_as_buffer(msg.ranges, "f"), dtype=np.float32) if n else np.zeros(0)
    bad = np.flatnonzero(~np.isfinite(ranges) & (ranges != np.inf))
    if bad.size:
        raise MessageError(f"scan ranges[{int(bad[0])}] is neither finite nor +inf "
                           f"({ranges[bad[0]]})")
    if len(msg.intensities) not in (0, n):
        raise MessageError(f"scan has {len(msg.intensities)} intensities for {n} ranges")


def validate_twist(msg: Any) -> None:
    """A Twist with six finite components."""
    _finite("twist.linear", _vec3(msg.linear))
    _finite("twist.angular", _vec3(msg.angular))


def validate_twist_stamped(msg: Any, frame_id: str | None = BASE_FRAME) -> None:
    """A TwistStamped in ``frame_id`` with a finite twist."""
    validate_header(msg.header, frame_id)
    validate_twist(msg.twist)


def validate_odom(
    msg: Any, frame_id: str | None = ODOM_FRAME, child_frame_id: str | None = BASE_FRAME
) -> None:
    """Odometry ``odom -> base_link`` with a finite pose, unit quaternion and finite twist."""
    validate_header(msg.header, frame_id)
    if child_frame_id is not None and not frame_matches(msg.child_frame_id, child_frame_id):
        raise MessageError(
            f"odometry child_frame_id is {msg.child_frame_id!r}, expected {child_frame_id!r}"
        )
    _pose(msg.pose.pose, "odometry pose")
    validate_twist(msg.twist.twist)
    _finite("odometry pose covariance", msg.pose.covariance)
    _finite("odometry twist covariance", msg.twist.covariance)


def validate_pose_stamped(msg: Any, frame_id: str | None = ODOM_FRAME) -> None:
    """A PoseStamped in ``frame_id`` with a finite position and unit quaternion."""
    validate_header(msg.header, frame_id)
    _pose(msg.pose, "pose")


def validate_path(msg: Any, frame_id: str | None = ODOM_FRAME, min_poses: int = 0,
                  max_poses: int = MAX_PATH_POSES) -> None:
    """A Path of ``min_poses..max_poses`` poses that share its frame and have stamps
    increasing after the header's."""
    n = len(msg.poses)
    if not min_poses <= n <= max_poses:
        raise MessageError(f"path has {n} poses, expected {min_poses}..{max_poses}")
    validate_header(msg.header, frame_id)
    prev = msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec
    for i, ps in enumerate(msg.poses):
        validate_header(ps.header, msg.header.frame_id, f"poses[{i}].header", exact=True)
        _pose(ps.pose, f"poses[{i}].pose")
        t = ps.header.stamp.sec * NS_PER_S + ps.header.stamp.nanosec
        if t <= prev:
            raise MessageError(f"poses[{i}] stamp {t} does not increase (previous {prev})")
        prev = t


def validate_marker_array(msg: Any, frame_id: str | None = ODOM_FRAME,
                          max_spheres: int | None = None) -> None:
    """Obstacle markers: CUBEs in ns "boxes", SPHEREs in ns "spheres" (at most
    ``max_spheres`` unless None), positive sizes, at most :data:`MAX_MARKERS` in all."""
    if len(msg.markers) > MAX_MARKERS:
        raise MessageError(f"{len(msg.markers)} markers, more than {MAX_MARKERS}")
    seen: set[tuple[str, int]] = set()
    for i, m in enumerate(msg.markers):
        what = f"markers[{i}]"
        if m.action == MARKER_DELETEALL:
            continue
        if m.action != MARKER_ADD:
            raise MessageError(f"{what} action {m.action} is neither ADD nor DELETEALL")
        validate_header(m.header, frame_id, f"{what}.header")
        expected = {BOXES_NS: MARKER_CUBE, SPHERES_NS: MARKER_SPHERE}.get(m.ns)
        if expected is None:
            raise MessageError(f"{what} namespace {m.ns!r} is not {BOXES_NS!r}/{SPHERES_NS!r}")
        if m.type != expected:
            raise MessageError(f"{what} in ns {m.ns!r} has type {m.type}, expected {expected}")
        if (m.ns, m.id) in seen:
            raise MessageError(f"{what} repeats id {m.id} in ns {m.ns!r}")
        seen.add((m.ns, m.id))
        _pose(m.pose, f"{what}.pose")
        scale = _vec3(m.scale)
        _finite(f"{what}.scale", scale)
        if min(scale) <= 0.0:
            raise MessageError(f"{what}.scale must be positive, got {scale}")
        if m.ns == SPHERES_NS and max(scale) - min(scale) > 1e-9 * max(scale):
            raise MessageError(f"{what} is not a sphere (scale {scale})")
    spheres = sum(ns == SPHERES_NS for ns, _ in seen)
    if max_spheres is not None and spheres > max_spheres:
        raise MessageError(f"{spheres} obstacle spheres, more than the {max_spheres} expected")


def find_status(msg: Any, name: str) -> Any:
    """The DiagnosticStatus called ``name`` in a DiagnosticArray."""
    matches = [s for s in msg.status if s.name == name]
    if len(matches) != 1:
        raise MessageError(f"expected one status named {name!r}, found {len(matches)}")
    return matches[0]


def validate_diagnostic(
    msg: Any, status_name: str, required: Iterable[str] = (), numeric: bool = False
) -> None:
    """A stamped DiagnosticArray with one status ``status_name`` holding ``required`` keys.

    With ``numeric`` every value must parse as a finite float. At most
    :data:`MAX_DIAGNOSTIC_VALUES` values.
    """
    validate_header(msg.header, None)
    status = find_status(msg, status_name)
    if len(status.values) > MAX_DIAGNOSTIC_VALUES:
        raise MessageError(f"status {status_name!r} has {len(status.values)} values, more than"
                           f" {MAX_DIAGNOSTIC_VALUES}")
    keys = [kv.key for kv in status.values]
    if len(set(keys)) != len(keys):
        raise MessageError(f"status {status_name!r} repeats a key: {keys}")
    missing = [k for k in required if k not in keys]
    if missing:
        raise MessageError(f"status {status_name!r} lacks keys {missing}")
    if numeric:
        for kv in status.values:
            if len(kv.value) > MAX_VALUE_CHARS:
                raise MessageError(f"{kv.key} has a value of {len(kv.value)} characters")
            try:
                v = float(kv.value)
            except ValueError:
                raise MessageError(f"{kv.key} = {kv.value!r} is not a number") from None
            if not math.isfinite(v):
                raise MessageError(f"{kv.key} = {kv.value!r} is not finite")


def validate_clock(msg: Any) -> None:
    """A rosgraph_msgs/Clock with a valid stamp."""
    validate_stamp(msg.clock, "clock")

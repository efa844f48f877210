"""Reading the messages a replay transition is made of, without ROS.

Image, Twist, TwistStamped, Odometry and the reward and step-info DiagnosticArrays: their decoders
(which validate by attribute access only, so they take rclpy messages, ``mcap_ros2``'s
decoded ones and the readers' objects alike) and :data:`CDR_READERS`, which read them straight
from their CDR bytes. Nothing here imports rclpy or a message package, so
:mod:`orbit_trainer.from_bag` replays a recording where ROS is not installed;
:mod:`orbit_msgs_py.codecs` re-exports all of it beside the encoders.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from orbit_msgs_py.names import (
    BASE_FRAME,
    CAMERA_OPTICAL_FRAME,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    NS_PER_S,
    REWARD_STATUS,
    REWARD_TERMS,
    STEP_INFO_REQUIRED,
    STEP_INFO_STATUS,
)
from orbit_msgs_py.validate import (
    INT32_MAX,
    MAX_VALUE_CHARS,
    MessageError,
    find_status,
    validate_diagnostic,
    validate_image,
    validate_odom,
    validate_twist,
    validate_twist_stamped,
)

# --- stamps -----------------------------------------------------------------------------------


def time_to_ns(stamp: Any) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time: the exact join key."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def stamp_ns(msg: Any) -> int:
    """The join key of a stamped message: ``header.stamp`` in integer nanoseconds."""
    return time_to_ns(msg.header.stamp)


def readonly_view(buf: Any, dtype: type) -> np.ndarray:
    """A read-only numpy view of a buffer, or an array copy of a plain sequence."""
    try:
        arr = np.frombuffer(buf, dtype=dtype)
    except TypeError:
        arr = np.asarray(buf, dtype=dtype)
    arr.flags.writeable = False
    return arr


# --- images and velocities --------------------------------------------------------------------


def decode_image(
    msg: Any,
    height: int | None = IMAGE_HEIGHT,
    width: int | None = IMAGE_WIDTH,
    frame_id: str | None = CAMERA_OPTICAL_FRAME,
) -> np.ndarray:
    """A read-only ``(H, W, 3)`` uint8 view of ``msg.data`` (zero copy, see
    :mod:`orbit_msgs_py.codecs`)."""
    validate_image(msg, height, width, frame_id)
    return readonly_view(msg.data, np.uint8).reshape(msg.height, msg.width, 3)


def decode_twist(msg: Any) -> np.ndarray:
    """The linear velocity ``(3,)`` of a Twist (see :func:`decode_yaw_rate` for angular.z)."""
    validate_twist(msg)
    return np.array([msg.linear.x, msg.linear.y, msg.linear.z], dtype=np.float64)


def decode_yaw_rate(msg: Any) -> float:
    """``angular.z`` of a Twist or TwistStamped."""
    twist = getattr(msg, "twist", msg)
    validate_twist(twist)
    return float(twist.angular.z)


def decode_twist_stamped(msg: Any, frame_id: str | None = BASE_FRAME) -> np.ndarray:
    """The linear velocity ``(3,)`` of a TwistStamped in ``frame_id``."""
    validate_twist_stamped(msg, frame_id)
    return decode_twist(msg.twist)


# --- odometry ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class OdomState:
    """A decoded Odometry: position and velocity in ``odom``, yaw and yaw rate about +z."""

    position: np.ndarray
    yaw: float
    velocity: np.ndarray
    yaw_rate: float


def quaternion_to_yaw(q: Any) -> float:
    """Yaw (rotation about +z, in (-pi, pi]) of a quaternion."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def point_array(point: Any) -> np.ndarray:
    """``(x, y, z)`` of a geometry_msgs/Point as a float64 array."""
    return np.array([point.x, point.y, point.z], dtype=np.float64)


def rotate_z(v: np.ndarray, angle: float) -> np.ndarray:
    """The 3-vector ``v`` rotated by ``angle`` (rad) about +z."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]], dtype=np.float64)


def decode_odom(msg: Any) -> OdomState:
    """Validate an Odometry and return position, yaw, world-frame velocity and yaw rate (the
    message's twist is in base_link, as nav_msgs prescribes)."""
    validate_odom(msg)
    yaw = quaternion_to_yaw(msg.pose.pose.orientation)
    t = msg.twist.twist
    v_body = np.array([t.linear.x, t.linear.y, t.linear.z], dtype=np.float64)
    return OdomState(position=point_array(msg.pose.pose.position), yaw=yaw,
                     velocity=rotate_z(v_body, yaw), yaw_rate=float(t.angular.z))


# --- reward and step info ---------------------------------------------------------------------


def parse_value(text: str) -> bool | int | float | str:
    """A step-info or shot value read back by its literal form: ``true``/``false``, a
    decimal integer, a float, else the text itself."""
    if len(text) > MAX_VALUE_CHARS:  # no number or flag is this long: keep the text
        return text
    if text in ("true", "false"):
        return text == "true"
    if (text[1:] if text[:1] in ("+", "-") else text).isdecimal():  # [+-]?\d+ in full
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def decode_reward(msg: Any) -> dict[str, float]:
    """The reward terms of an "orbit/reward" DiagnosticArray, in message order."""
    validate_diagnostic(msg, REWARD_STATUS, REWARD_TERMS, numeric=True)
    return {kv.key: float(kv.value) for kv in find_status(msg, REWARD_STATUS).values}


def decode_step_info(msg: Any) -> dict[str, bool | int | float | str]:
    """The info dict of an "orbit/step_info" DiagnosticArray; "step" and "episode" must be
    integers in ``0..2**31 - 1``."""
    validate_diagnostic(msg, STEP_INFO_STATUS, STEP_INFO_REQUIRED)
    out = {kv.key: parse_value(kv.value) for kv in find_status(msg, STEP_INFO_STATUS).values}
    for key in STEP_INFO_REQUIRED:
        if not isinstance(out[key], int) or isinstance(out[key], bool):
            raise MessageError(f"step info {key} = {out[key]!r} is not an integer")
        if not 0 <= out[key] <= INT32_MAX:
            raise MessageError(f"step info {key} = {out[key]} is out of range 0..{INT32_MAX}")
    return out


# --- CDR (serialized messages) ----------------------------------------------------------------

_CDR_ENCAPSULATION_SIZE = 4
_CDR_STRUCTS = {
    encapsulation: (struct.Struct(order + "I"), struct.Struct(order + "iI"),
                    struct.Struct(order + "3d"), np.dtype(order + "f8"))
    for encapsulation, order in ((b"\x00\x01", "<"), (b"\x00\x00", ">"))
}
"""uint32, Time, Vector3 and float64 layouts by XCDR1 encapsulation identifier (CDR_LE,
CDR_BE)."""


class CdrReader:
    """Reads the fields of a serialized message in order, each aligned to its size (XCDR1).

    Every read is bounds-checked; a payload that ends early or holds an impossible value
    raises :class:`MessageError` naming the field and byte offsets.
    """

    __slots__ = ("_data", "_end", "_f64", "_f64x3", "_pos", "_time", "_u32")

    def __init__(self, data: bytes | memoryview) -> None:
        data = data if isinstance(data, bytes) else bytes(data)
        structs = _CDR_STRUCTS.get(data[:2])
        if structs is None or len(data) < _CDR_ENCAPSULATION_SIZE:
            raise MessageError(f"not an XCDR1 payload (starts {data[:4].hex() or 'empty'})")
        self._u32, self._time, self._f64x3, self._f64 = structs
        self._data = data
        self._end = len(data)
        self._pos = _CDR_ENCAPSULATION_SIZE

    def _take(self, size: int, align: int, what: str) -> int:
        """Offset of the next ``size`` bytes after aligning to ``align``; advances past them."""
        start = self._pos + (-(self._pos - _CDR_ENCAPSULATION_SIZE) % align)
        end = start + size
        if end > self._end:
            raise MessageError(f"CDR payload of {self._end} bytes ends inside {what} "
                               f"(bytes {start}..{end})")
        self._pos = end
        return start

    def uint8(self, what: str = "uint8") -> int:
        """A uint8 / byte / bool field."""
        return self._data[self._take(1, 1, what)]

    def uint32(self, what: str = "uint32") -> int:
        """A uint32 field (also a sequence or string length)."""
        return self._u32.unpack_from(self._data, self._take(4, 4, what))[0]

    def time(self) -> SimpleNamespace:
        """A builtin_interfaces/Time."""
        sec, nanosec = self._time.unpack_from(self._data, self._take(8, 4, "a stamp"))
        return SimpleNamespace(sec=sec, nanosec=nanosec)

    def vector3(self) -> SimpleNamespace:
        """A geometry_msgs/Vector3."""
        x, y, z = self._f64x3.unpack_from(self._data, self._take(24, 8, "a Vector3"))
        return SimpleNamespace(x=x, y=y, z=z)

    def float64s(self, count: int, what: str) -> np.ndarray:
        """A ``float64[count]`` (a fixed-size array, or ``count`` consecutive float64 fields)
        as a read-only view of the payload."""
        start = self._take(8 * count, 8, what)
        return np.frombuffer(self._data, self._f64, count, start)

    def string(self, what: str = "a string") -> str:
        """A string field; see :meth:`strings`."""
        return self.strings(1, what)[0]

    def strings(self, count: int, what: str = "a string") -> list[str]:
        """``count`` consecutive string fields, read as rclpy does: the bytes up to the first
        NUL (Fast CDR counts the terminating NUL in the length), decoded as UTF-8 with
        invalid bytes replaced."""
        data, pos, end = self._data, self._pos, self._end
        length = self._u32.unpack_from
        out = []
        for _ in range(count):
            pos += -(pos - _CDR_ENCAPSULATION_SIZE) % 4
            if pos + 4 > end:
                raise MessageError(f"CDR payload of {end} bytes ends inside the length of {what}"
                                   f" (byte {pos})")
            stop = pos + 4 + length(data, pos)[0]
            if stop > end:
                raise MessageError(f"CDR payload of {end} bytes ends inside {what} "
                                   f"(bytes {pos + 4}..{stop})")
            out.append(data[pos + 4:stop].partition(b"\0")[0].decode("utf-8", "replace"))
            pos = stop
        self._pos = pos
        return out

    def uint8_sequence(self, what: str = "a uint8[]") -> memoryview:
        """A ``uint8[]`` as a zero-copy view of the payload."""
        n = self.uint32(what)
        start = self._take(n, 1, what)
        return memoryview(self._data)[start:start + n]

    def sequence_length(self, what: str, min_item_size: int) -> int:
        """The length of a sequence whose items take at least ``min_item_size`` bytes each."""
        n = self.uint32(what)
        if n * min_item_size > self._end - self._pos:
            raise MessageError(f"CDR payload: {what} claims {n} items, only "
                               f"{self._end - self._pos} bytes are left")
        return n


def _cdr_header(r: CdrReader) -> SimpleNamespace:
    return SimpleNamespace(stamp=r.time(), frame_id=r.string("header.frame_id"))


def _cdr_twist(r: CdrReader) -> SimpleNamespace:
    return SimpleNamespace(linear=r.vector3(), angular=r.vector3())


def image_from_cdr(data: bytes | memoryview) -> SimpleNamespace:
    """The fields of a serialized sensor_msgs/Image (``data`` zero copy)."""
    r = CdrReader(data)
    return SimpleNamespace(header=_cdr_header(r), height=r.uint32("height"),
                           width=r.uint32("width"), encoding=r.string("encoding"),
                           is_bigendian=r.uint8("is_bigendian"), step=r.uint32("step"),
                           data=r.uint8_sequence("data"))


def twist_from_cdr(data: bytes | memoryview) -> SimpleNamespace:
    """The fields of a serialized geometry_msgs/Twist."""
    return _cdr_twist(CdrReader(data))


def twist_stamped_from_cdr(data: bytes | memoryview) -> SimpleNamespace:
    """The fields of a serialized geometry_msgs/TwistStamped."""
    r = CdrReader(data)
    return SimpleNamespace(header=_cdr_header(r), twist=_cdr_twist(r))


def diagnostic_array_from_cdr(data: bytes | memoryview) -> SimpleNamespace:
    """The fields of a serialized diagnostic_msgs/DiagnosticArray (``level`` as 1 byte)."""
    r = CdrReader(data)
    header = _cdr_header(r)
    status = []
    for _ in range(r.sequence_length("status", 17)):
        level = bytes((r.uint8("level"),))
        name, message, hardware_id = r.strings(3, "a status name, message or hardware_id")
        pairs = r.strings(2 * r.sequence_length("values", 8), "a key or value")
        values = [SimpleNamespace(key=k, value=v) for k, v in zip(pairs[::2], pairs[1::2],
                                                                   strict=True)]
        status.append(SimpleNamespace(level=level, name=name, message=message,
                                      hardware_id=hardware_id, values=values))
    return SimpleNamespace(header=header, status=status)


def odometry_from_cdr(data: bytes | memoryview) -> SimpleNamespace:
    """The fields of a serialized nav_msgs/Odometry (covariances as read-only views)."""
    r = CdrReader(data)
    header, child_frame_id = _cdr_header(r), r.string("child_frame_id")
    position = r.vector3()
    x, y, z, w = r.float64s(4, "a Quaternion")
    pose = SimpleNamespace(position=position, orientation=SimpleNamespace(x=x, y=y, z=z, w=w))
    pose_covariance = r.float64s(36, "the pose covariance")
    twist = _cdr_twist(r)
    return SimpleNamespace(
        header=header, child_frame_id=child_frame_id,
        pose=SimpleNamespace(pose=pose, covariance=pose_covariance),
        twist=SimpleNamespace(twist=twist, covariance=r.float64s(36, "the twist covariance")))


CDR_READERS: dict[str, Callable[[bytes | memoryview], SimpleNamespace]] = {
    "sensor_msgs/msg/Image": image_from_cdr,
    "diagnostic_msgs/msg/DiagnosticArray": diagnostic_array_from_cdr,
    "geometry_msgs/msg/Twist": twist_from_cdr,
    "geometry_msgs/msg/TwistStamped": twist_stamped_from_cdr,
    "nav_msgs/msg/Odometry": odometry_from_cdr,
}
"""Type name -> reader of its serialized form, for the types replay transitions need."""

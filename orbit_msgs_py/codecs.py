"""numpy <-> message codecs for every topic of the contract.

Conventions: positions are ``(3,)`` float64 arrays in metres (ENU, frame ``odom``), yaw is a
float in radians about +z, velocities are ``(3,)`` arrays in m/s, stamps are integer
nanoseconds (the join key, see :mod:`orbit_msgs_py.contract`). ``decode_*`` functions validate
first and raise :class:`~orbit_msgs_py.validate.MessageError` on a malformed message; read a
stamp with :func:`stamp_ns`.

Zero copy: rclpy hands a deserialized ``uint8[]`` field as ``array.array('B')`` and a
``float32[]`` field as ``array.array('f')``. :func:`decode_image` and :func:`decode_scan`
wrap that buffer with ``np.frombuffer`` (no copy) and mark the view
read-only; it stays valid as long as the message is alive (the view keeps a reference), and
the message's array cannot be resized while the view exists. Call ``.copy()`` to keep or
modify the data. Encoders build the ``array.array`` directly from the numpy bytes, which is
rclpy's fast path (assigning ``bytes`` would check every element in Python).

Serialized messages: :data:`CDR_READERS` reads the types that replay transitions are made of
(Image, DiagnosticArray, Twist, TwistStamped, and Odometry for a policy with odometry
inputs) straight from their CDR bytes (XCDR1, the
encoding ROS 2 publishes and rosbag2 stores) into plain attribute objects with the fields of
the rclpy message, which every ``decode_*`` function accepts; it is several times faster than
``rclpy.serialization.deserialize_message``. A short or malformed payload raises
:class:`~orbit_msgs_py.validate.MessageError`. An image's ``data`` is a zero-copy
``memoryview`` of the payload. The readers, the decoders of those types and the stamp keys
live in the ROS-free :mod:`orbit_msgs_py.cdr` and are re-exported here.
"""

from __future__ import annotations

import array
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseStamped, Quaternion, TransformStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, LaserScan
from std_msgs.msg import ColorRGBA
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from orbit_msgs_py.cdr import (  # noqa: F401 - the ROS-free decoders, re-exported
    CDR_READERS,
    CdrReader,
    OdomState,
    decode_image,
    decode_odom,
    decode_reward,
    decode_step_info,
    decode_twist,
    decode_twist_stamped,
    decode_yaw_rate,
    diagnostic_array_from_cdr,
    image_from_cdr,
    odometry_from_cdr,
    parse_value,
    point_array,
    quaternion_to_yaw,
    readonly_view,
    rotate_z,
    stamp_ns,
    time_to_ns,
    twist_from_cdr,
    twist_stamped_from_cdr,
)
from orbit_msgs_py.contract import (
    BASE_FRAME,
    BOXES_NS,
    CAMERA_OPTICAL_FRAME,
    IMAGE_ENCODING,
    LIDAR_FRAME,
    ODOM_FRAME,
    REWARD_STATUS,
    REWARD_TERMS,
    SCAN_BEAMS,
    SHOT_KEYS,
    SHOT_STATUS,
    SPHERES_NS,
    STEP_INFO_REQUIRED,
    STEP_INFO_STATUS,
    STEP_NS,
)
from orbit_msgs_py.frames import DISTORTION_MODEL, PinholeCamera, Transform
from orbit_msgs_py.names import NS_PER_S, sec_to_ns  # noqa: F401 - sec_to_ns re-exported
from orbit_msgs_py.validate import (
    INT32_MAX,
    MessageError,
    find_status,
    validate_clock,
    validate_diagnostic,
    validate_marker_array,
    validate_path,
    validate_pose_stamped,
    validate_scan,
)
from orbit_policy.shot import ShotCommand

_BOX_COLOR = (0.55, 0.55, 0.55, 1.0)
_SPHERE_COLOR = (0.2, 0.6, 1.0, 0.25)

# --- time -------------------------------------------------------------------------------------


def ns_to_sec(ns: int) -> float:
    """Integer nanoseconds to float seconds (for display and arithmetic, not as a key)."""
    return ns / NS_PER_S


def time_from_ns(ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds."""
    ns = int(ns)
    if ns < 0 or ns // NS_PER_S > INT32_MAX:
        raise ValueError(f"stamp {ns} ns does not fit builtin_interfaces/Time")
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def encode_clock(ns: int) -> Clock:
    """rosgraph_msgs/Clock at ``ns``."""
    return Clock(clock=time_from_ns(ns))


def decode_clock(msg: Any) -> int:
    """Sim time of a Clock message in integer nanoseconds."""
    validate_clock(msg)
    return time_to_ns(msg.clock)


def _header(msg: Any, ns: int, frame_id: str) -> None:
    msg.header.stamp = time_from_ns(ns)
    msg.header.frame_id = frame_id


# --- geometry helpers -------------------------------------------------------------------------


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """Unit quaternion of a rotation by ``yaw`` about +z."""
    half = 0.5 * float(yaw)
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def _vec(values: Any, n: int, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what} must be finite, got {arr}")
    return arr


def _pose(position: Any, yaw: float) -> Pose:
    p = _vec(position, 3, "position")
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(c) for c in p)
    pose.orientation = yaw_to_quaternion(yaw)
    return pose


# --- image ------------------------------------------------------------------------------------


def encode_image(rgb: np.ndarray, ns: int, frame_id: str = CAMERA_OPTICAL_FRAME) -> Image:
    """sensor_msgs/Image rgb8 from an ``(H, W, 3)`` uint8 array."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) uint8 array, got {rgb.shape} {rgb.dtype}")
    msg = Image()
    _header(msg, ns, frame_id)
    msg.height, msg.width = int(rgb.shape[0]), int(rgb.shape[1])
    msg.encoding = IMAGE_ENCODING
    msg.is_bigendian = 0
    msg.step = 3 * msg.width
    msg.data = array.array("B", np.ascontiguousarray(rgb).tobytes())
    return msg


# --- laser scan -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScanData:
    """A decoded LaserScan; ``ranges`` is a read-only float32 view of the message."""

    ranges: np.ndarray
    angle_min: float
    angle_max: float
    angle_increment: float
    range_min: float
    range_max: float


def encode_scan(
    ranges: np.ndarray,
    ns: int,
    range_max: float,
    range_min: float = 0.0,
    angle_min: float = -math.pi,
    frame_id: str = LIDAR_FRAME,
) -> LaserScan:
    """sensor_msgs/LaserScan of ``n`` beams evenly covering 360 degrees from ``angle_min``.

    ``angle_max`` is the angle of the last beam (``angle_min + (n - 1) * increment``), as the
    message definition prescribes. A beam at or beyond ``range_max`` had no return and goes
    out as +inf (REP-117).
    """
    r = np.array(ranges, dtype=np.float32)
    if r.ndim != 1 or r.size == 0:
        raise ValueError(f"ranges must be a non-empty 1-D array, got shape {r.shape}")
    r[r >= np.float32(range_max)] = np.inf
    msg = LaserScan()
    _header(msg, ns, frame_id)
    inc = 2.0 * math.pi / r.size
    msg.angle_min = float(angle_min)
    msg.angle_increment = inc
    msg.angle_max = float(angle_min + (r.size - 1) * inc)
    msg.range_min = float(range_min)
    msg.range_max = float(range_max)
    msg.ranges = array.array("f", r.tobytes())
    return msg


def decode_scan(
    msg: Any, beams: int | None = SCAN_BEAMS, frame_id: str | None = LIDAR_FRAME
) -> ScanData:
    """Validate and wrap a LaserScan (ranges zero copy)."""
    validate_scan(msg, beams, frame_id)
    return ScanData(
        ranges=readonly_view(msg.ranges, np.float32),
        angle_min=msg.angle_min,
        angle_max=msg.angle_max,
        angle_increment=msg.angle_increment,
        range_min=msg.range_min,
        range_max=msg.range_max,
    )


# --- camera info and transforms --------------------------------------------------------------


def encode_camera_info(camera: PinholeCamera, ns: int,
                       frame_id: str = CAMERA_OPTICAL_FRAME) -> CameraInfo:
    """sensor_msgs/CameraInfo of an ideal pinhole camera: K, P = [K | 0], R = I,
    ``plumb_bob`` with zero distortion; stamp and frame as the image's."""
    msg = CameraInfo()
    _header(msg, ns, frame_id)
    msg.height, msg.width = int(camera.height), int(camera.width)
    msg.distortion_model = DISTORTION_MODEL
    msg.d = [0.0] * 5
    msg.k = camera.k.reshape(-1).tolist()
    msg.r = np.eye(3).reshape(-1).tolist()
    msg.p = camera.p.reshape(-1).tolist()
    return msg


def encode_transforms(transforms: list[Transform], ns: int) -> TFMessage:
    """tf2_msgs/TFMessage of ``transforms``, every one stamped ``ns``."""
    msg = TFMessage()
    for t in transforms:
        ts = TransformStamped()
        _header(ts, ns, t.parent)
        ts.child_frame_id = t.child
        tr, rot = ts.transform.translation, ts.transform.rotation
        tr.x, tr.y, tr.z = (float(c) for c in t.translation)
        rot.x, rot.y, rot.z, rot.w = (float(c) for c in t.rotation)
        msg.transforms.append(ts)
    return msg


def decode_transforms(msg: Any) -> list[Transform]:
    """The :class:`Transform` list of a TFMessage (rclpy's or a bag's decoded one)."""
    out = []
    for ts in msg.transforms:
        tr, rot = ts.transform.translation, ts.transform.rotation
        out.append(Transform(ts.header.frame_id, ts.child_frame_id, (tr.x, tr.y, tr.z),
                             (rot.x, rot.y, rot.z, rot.w)))
    return out


# --- odometry and poses -----------------------------------------------------------------------


def encode_odom(
    position: np.ndarray,
    yaw: float,
    velocity: np.ndarray,
    ns: int,
    yaw_rate: float = 0.0,
    frame_id: str = ODOM_FRAME,
    child_frame_id: str = BASE_FRAME,
) -> Odometry:
    """nav_msgs/Odometry ``odom -> base_link`` (``frame_id -> child_frame_id``); ``velocity``
    is given in ``odom``.

    As nav_msgs prescribes, the message's twist is expressed in the child frame (base_link),
    so the velocity is rotated by ``-yaw`` on the wire; :func:`decode_odom` rotates it back.
    """
    msg = Odometry()
    _header(msg, ns, frame_id)
    msg.child_frame_id = child_frame_id
    msg.pose.pose = _pose(position, yaw)
    v_body = rotate_z(_vec(velocity, 3, "velocity"), -float(yaw))
    msg.twist.twist = encode_twist(v_body, yaw_rate)
    return msg


def encode_pose_stamped(
    position: np.ndarray, yaw: float, ns: int, frame_id: str = ODOM_FRAME
) -> PoseStamped:
    """geometry_msgs/PoseStamped at ``position`` rotated by ``yaw`` about +z."""
    msg = PoseStamped()
    _header(msg, ns, frame_id)
    msg.pose = _pose(position, yaw)
    return msg


def decode_pose_stamped(msg: Any, frame_id: str | None = ODOM_FRAME) -> tuple[np.ndarray, float]:
    """``(position, yaw)`` of a PoseStamped."""
    validate_pose_stamped(msg, frame_id)
    return point_array(msg.pose.position), quaternion_to_yaw(msg.pose.orientation)


# --- velocity commands ------------------------------------------------------------------------


def encode_twist(velocity: np.ndarray, yaw_rate: float = 0.0) -> Twist:
    """geometry_msgs/Twist with linear = ``velocity`` and angular = (0, 0, ``yaw_rate``)."""
    v = _vec(velocity, 3, "velocity")
    if not math.isfinite(yaw_rate):
        raise ValueError(f"yaw_rate must be finite, got {yaw_rate}")
    msg = Twist()
    msg.linear.x, msg.linear.y, msg.linear.z = (float(c) for c in v)
    msg.angular.z = float(yaw_rate)
    return msg


def encode_twist_stamped(
    velocity: np.ndarray, ns: int, yaw_rate: float = 0.0, frame_id: str = BASE_FRAME
) -> TwistStamped:
    """geometry_msgs/TwistStamped for the step stamped ``ns`` (the teacher's action)."""
    msg = TwistStamped()
    _header(msg, ns, frame_id)
    msg.twist = encode_twist(velocity, yaw_rate)
    return msg


# --- obstacles --------------------------------------------------------------------------------


def _marker(ns_name: str, idx: int, mtype: int, stamp: int, frame_id: str) -> Marker:
    m = Marker()
    _header(m, stamp, frame_id)
    m.ns = ns_name
    m.id = idx
    m.type = mtype
    m.action = Marker.ADD
    return m


def encode_obstacles(
    boxes: np.ndarray, spheres: np.ndarray, ns: int, frame_id: str = ODOM_FRAME
) -> MarkerArray:
    """visualization_msgs/MarkerArray of the obstacles.

    ``boxes`` is ``(n, 7)``: centre x, y, z, half extents x, y, z, yaw; they become CUBE
    markers in namespace "boxes" (scale = full extents). ``spheres`` is ``(m, 4)``: centre
    x, y, z, radius (the MPC's bounding spheres); they become SPHERE markers in namespace
    "spheres" (scale = diameter). A leading DELETEALL marker makes rviz drop the obstacles of
    the previous episode.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    s = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
    if not (np.isfinite(b).all() and np.isfinite(s).all()):
        raise ValueError("obstacle parameters must be finite")
    if (b[:, 3:6] <= 0).any() or (s[:, 3] <= 0).any():
        raise ValueError("box half extents and sphere radii must be positive")
    out = MarkerArray()
    clear = Marker()
    _header(clear, ns, frame_id)
    clear.action = Marker.DELETEALL
    out.markers.append(clear)
    for i, row in enumerate(b):
        m = _marker(BOXES_NS, i, Marker.CUBE, ns, frame_id)
        m.pose = _pose(row[:3], row[6])
        m.scale.x, m.scale.y, m.scale.z = (float(2.0 * c) for c in row[3:6])
        m.color = ColorRGBA(r=_BOX_COLOR[0], g=_BOX_COLOR[1], b=_BOX_COLOR[2], a=_BOX_COLOR[3])
        out.markers.append(m)
    for i, row in enumerate(s):
        m = _marker(SPHERES_NS, i, Marker.SPHERE, ns, frame_id)
        m.pose = _pose(row[:3], 0.0)
        d = float(2.0 * row[3])
        m.scale.x = m.scale.y = m.scale.z = d
        c = _SPHERE_COLOR
        m.color = ColorRGBA(r=c[0], g=c[1], b=c[2], a=c[3])
        out.markers.append(m)
    return out


def decode_obstacles(msg: Any, frame_id: str | None = ODOM_FRAME,
                     max_spheres: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(boxes (n, 7), spheres (m, 4))`` of a MarkerArray, each ordered by marker id;
    more than ``max_spheres`` spheres (unless None) is a MessageError."""
    validate_marker_array(msg, frame_id, max_spheres)
    boxes, spheres = [], []
    for m in msg.markers:
        if m.action != Marker.ADD:
            continue
        p = point_array(m.pose.position)
        if m.ns == BOXES_NS:
            half = 0.5 * np.array([m.scale.x, m.scale.y, m.scale.z])
            yaw = quaternion_to_yaw(m.pose.orientation)
            boxes.append((m.id, np.concatenate([p, half, [yaw]])))
        else:
            spheres.append((m.id, np.concatenate([p, [0.5 * m.scale.x]])))
    b = np.array([r for _, r in sorted(boxes, key=lambda t: t[0])]).reshape(-1, 7)
    s = np.array([r for _, r in sorted(spheres, key=lambda t: t[0])]).reshape(-1, 4)
    return b, s


# --- reference --------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReferencePath:
    """A decoded reference horizon: q_d at steps k+1..k+N with their stamps."""

    positions: np.ndarray
    yaws: np.ndarray
    stamps_ns: np.ndarray


def encode_reference_path(
    positions: np.ndarray,
    ns: int,
    yaws: np.ndarray | None = None,
    step_ns: int = STEP_NS,
    frame_id: str = ODOM_FRAME,
) -> Path:
    """nav_msgs/Path stamped ``ns`` (step k) holding ``positions[i]`` = q_d at step k+1+i.

    Pose ``i`` is stamped ``ns + (i + 1) * step_ns``; ``yaws`` defaults to zero.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    y = np.zeros(len(p)) if yaws is None else np.asarray(yaws, dtype=np.float64).reshape(-1)
    if y.shape != (len(p),):
        raise ValueError(f"{len(y)} yaws for {len(p)} positions")
    msg = Path()
    _header(msg, ns, frame_id)
    for i, (pos, yaw) in enumerate(zip(p, y, strict=True)):
        msg.poses.append(encode_pose_stamped(pos, yaw, ns + (i + 1) * step_ns, frame_id))
    return msg


def decode_reference_path(msg: Any, frame_id: str | None = ODOM_FRAME,
                          min_poses: int = 0) -> ReferencePath:
    """Positions ``(N, 3)``, yaws ``(N,)`` and stamps ``(N,)`` int64 of a reference Path of
    at least ``min_poses`` poses (the horizon its consumer needs)."""
    validate_path(msg, frame_id, min_poses)
    poses = list(msg.poses)
    return ReferencePath(
        positions=np.array([point_array(ps.pose.position) for ps in poses]).reshape(-1, 3),
        yaws=np.array([quaternion_to_yaw(ps.pose.orientation) for ps in poses]),
        stamps_ns=np.array([time_to_ns(ps.header.stamp) for ps in poses], dtype=np.int64),
    )


# --- reward and step info ---------------------------------------------------------------------


def _format_value(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, str):
        return value
    raise TypeError(f"unsupported info value {value!r} of type {type(value).__name__}")


def _diagnostic(
    ns: int, name: str, items: list[tuple[str, str]], level: bytes, message: str
) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = time_from_ns(ns)
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id="orbit_sim")
    status.values = [KeyValue(key=k, value=v) for k, v in items]
    msg.status = [status]
    return msg


def encode_reward(terms: Mapping[str, float], ns: int) -> DiagnosticArray:
    """DiagnosticArray stamped ``ns`` with status "orbit/reward": one key per reward term.

    All of :data:`~orbit_msgs_py.contract.REWARD_TERMS` are required and come first, in that
    order; extra terms follow. Values are written with ``repr`` and so round-trip exactly.
    """
    missing = [k for k in REWARD_TERMS if k not in terms]
    if missing:
        raise ValueError(f"reward lacks terms {missing}")
    keys = list(REWARD_TERMS) + [k for k in terms if k not in REWARD_TERMS]
    values = {k: float(terms[k]) for k in keys}
    bad = [k for k, v in values.items() if not math.isfinite(v)]
    if bad:
        raise ValueError(f"reward terms {bad} are not finite")
    items = [(k, repr(values[k])) for k in keys]
    return _diagnostic(ns, REWARD_STATUS, items, DiagnosticStatus.OK, "")


def encode_step_info(info: Mapping[str, Any], ns: int) -> DiagnosticArray:
    """DiagnosticArray stamped ``ns`` with status "orbit/step_info" of the step's info dict.

    Values may be bool, int, float or str; they are written as ``true``/``false``, decimal
    integers and ``repr`` floats, and :func:`decode_step_info` reads them back by that literal
    form (so a str that looks like a number comes back as a number). "step" and "episode" are
    required. The level is WARN when ``collision`` is true, else OK.
    """
    missing = [k for k in STEP_INFO_REQUIRED if k not in info]
    if missing:
        raise ValueError(f"step info lacks keys {missing}")
    items = [(str(k), _format_value(v)) for k, v in info.items()]
    collision = bool(info.get("collision", False))
    level = DiagnosticStatus.WARN if collision else DiagnosticStatus.OK
    return _diagnostic(ns, STEP_INFO_STATUS, items, level, "collision" if collision else "")


def encode_shot_command(cmd: ShotCommand, ns: int = 0) -> DiagnosticArray:
    """DiagnosticArray with status "orbit/shot": the operator's shot command (``shot`` type,
    signed ``radius``, ``altitude``, ``speed``, then the type's further parameters by name);
    stamped ``ns``, the time it was given."""
    items = [(k, _format_value(getattr(cmd, k))) for k in SHOT_KEYS]
    items += [(k, _format_value(v)) for k, v in cmd.params]
    return _diagnostic(ns, SHOT_STATUS, items, DiagnosticStatus.OK, "")


def decode_shot_command(msg: Any) -> ShotCommand:
    """The :class:`~orbit_policy.shot.ShotCommand` of an "orbit/shot" DiagnosticArray; a
    missing key, a non-number or a command the type refuses is a :class:`MessageError`."""
    validate_diagnostic(msg, SHOT_STATUS, SHOT_KEYS)
    values = {kv.key: kv.value for kv in find_status(msg, SHOT_STATUS).values}
    numbers = {k: parse_value(values[k]) for k in SHOT_KEYS if k != "shot"}
    params = tuple((k, parse_value(v)) for k, v in values.items() if k not in SHOT_KEYS)
    try:
        return ShotCommand(shot=values["shot"], params=params, **numbers)
    except ValueError as exc:
        raise MessageError(f"shot command: {exc}") from None

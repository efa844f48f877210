"""The frame tree and the camera model of the orbit drone, without ROS (numpy only).

REP-103/105: ``odom`` (ENU world) -> ``base_link`` (x forward along the camera heading, y
left, z up; the sim's position and yaw) -> ``camera_link`` (the fixed gimbal: base_link
pitched by the scene's ``camera.pitch_deg``, negative looks down) -> ``camera_optical_frame``
(z forward, x right, y down: images and camera info are stamped in it); ``base_link`` ->
``lidar`` (the LiDAR at the base_link origin with its axes; scans are stamped in it).
Quaternions are ``(x, y, z, w)`` as in geometry_msgs.

Several drones in one TF tree: the sim prefixes every frame id it publishes with its
``frame_prefix`` (robot_state_publisher's convention, :func:`frame_prefix`: ``drone1/`` in the
namespace ``/drone1``, nothing in the root namespace), so ``drone1/base_link`` and
``drone2/base_link`` are two frames; consumers accept a frame under any such prefix
(:func:`frame_matches`). :mod:`orbit_msgs_py.codecs` turns
:class:`Transform` lists into tf2_msgs/TFMessage and :class:`PinholeCamera` into
sensor_msgs/CameraInfo.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
CAMERA_FRAME = "camera_link"
"""The camera body (REP-103 axes: x forward, y left, z up), pitched down from base_link."""
CAMERA_OPTICAL_FRAME = "camera_optical_frame"
"""The frame images and camera info are stamped in (z forward, x right, y down)."""
LIDAR_FRAME = "lidar"
"""The LiDAR, at the base_link origin with base_link's axes; scans are stamped in it."""
OPTICAL_ROTATION = (-0.5, 0.5, -0.5, 0.5)
"""camera_link -> camera_optical_frame (REP-103): optical z = body x, x = -body y,
y = -body z."""
DISTORTION_MODEL = "plumb_bob"


def frame_prefix(namespace: str) -> str:
    """The default frame prefix of a node in ``namespace``: empty in the root namespace, else
    the namespace without its leading slash plus ``/`` (``/fleet/d2`` -> ``fleet/d2/``)."""
    name = namespace.strip("/")
    return f"{name}/" if name else ""


def is_frame_prefix(prefix: str) -> bool:
    """Whether consumers take frames under ``prefix``: empty, or ending in ``/`` with no leading
    ``/`` (tf2 frame ids have none) and no empty part."""
    return not prefix or (prefix.endswith("/") and all(prefix[:-1].split("/")))


def frame_matches(frame_id: str, expected: str) -> bool:
    """Whether ``frame_id`` is ``expected`` or ``expected`` under a prefix that ends in ``/``
    (``drone1/base_link`` is a ``base_link``; ``laser_base_link`` is not)."""
    return frame_id == expected or frame_id.endswith(f"/{expected}")


@dataclass(frozen=True)
class Transform:
    """One edge of the frame tree: the pose of ``child`` in ``parent``."""

    parent: str
    """Frame the pose is expressed in (``header.frame_id``)."""
    child: str
    """Frame whose pose it is (``child_frame_id``)."""
    translation: tuple[float, float, float]
    """Origin of ``child`` in ``parent`` (m)."""
    rotation: tuple[float, float, float, float]
    """Unit quaternion (x, y, z, w) rotating ``child`` axes into ``parent`` axes."""

    def prefixed(self, prefix: str) -> Transform:
        """This transform between the frames ``prefix + parent`` and ``prefix + child``."""
        return dataclasses.replace(self, parent=prefix + self.parent, child=prefix + self.child)

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous transform mapping ``child`` coordinates to ``parent``."""
        out = np.eye(4)
        out[:3, :3] = quaternion_matrix(self.rotation)
        out[:3, 3] = self.translation
        return out


def quaternion_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    """The 3x3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def axis_quaternion(axis: int, angle: float) -> tuple[float, float, float, float]:
    """The quaternion of a rotation by ``angle`` (rad) about coordinate axis 0, 1 or 2."""
    q = [0.0, 0.0, 0.0, math.cos(angle / 2)]
    q[axis] = math.sin(angle / 2)
    return (q[0], q[1], q[2], q[3])


def odom_transform(position: np.ndarray, yaw: float) -> Transform:
    """``odom -> base_link`` of the drone at ``position`` (m) heading ``yaw`` (rad)."""
    p = np.asarray(position, dtype=np.float64).reshape(3)
    return Transform(ODOM_FRAME, BASE_FRAME, (float(p[0]), float(p[1]), float(p[2])),
                     axis_quaternion(2, float(yaw)))


def static_transforms(pitch_deg: float) -> list[Transform]:
    """The fixed mounts: base_link -> camera_link (pitched ``pitch_deg``, negative looks
    down: a rotation of ``-pitch`` about y), camera_link -> camera_optical_frame, and
    base_link -> lidar; the camera and the LiDAR sit at the base_link origin."""
    origin = (0.0, 0.0, 0.0)
    return [
        Transform(BASE_FRAME, CAMERA_FRAME, origin,
                  axis_quaternion(1, -math.radians(pitch_deg))),
        Transform(CAMERA_FRAME, CAMERA_OPTICAL_FRAME, origin, OPTICAL_ROTATION),
        Transform(BASE_FRAME, LIDAR_FRAME, origin, (0.0, 0.0, 0.0, 1.0)),
    ]


@dataclass(frozen=True)
class PinholeCamera:
    """The ideal pinhole camera of the sim (no distortion), in ROS's pixel convention
    (pixel centres at integer coordinates, so the centre of a W-pixel row is (W - 1) / 2)."""

    width: int
    """Image width (pixels)."""
    height: int
    """Image height (pixels)."""
    fov_deg: float
    """Field of view (deg), horizontal and vertical: pybullet's square image, aspect 1."""

    @property
    def focal(self) -> float:
        """fx = fy = (W / 2) / tan(fov / 2) (pixels)."""
        return (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)

    @property
    def k(self) -> np.ndarray:
        """The 3x3 intrinsic matrix K."""
        f = self.focal
        return np.array([[f, 0.0, (self.width - 1) / 2], [0.0, f, (self.height - 1) / 2],
                         [0.0, 0.0, 1.0]])

    @property
    def p(self) -> np.ndarray:
        """The 3x4 projection matrix P = [K | 0] (monocular)."""
        return np.hstack([self.k, np.zeros((3, 1))])

    def project(self, point: np.ndarray) -> np.ndarray:
        """Pixel (u, v) of a point given in camera_optical_frame (z > 0)."""
        uvw = self.p @ np.append(np.asarray(point, dtype=np.float64), 1.0)
        return uvw[:2] / uvw[2]

"""Image-based camera-yaw tracker: OpenCV colour segmentation of the orange target.

The gimbal yaw never reads ground truth. Each step the orange blob's centroid gives a bearing
error, and the heading turns by ``yaw_gain`` of it, within the gimbal's rate limit. When the
blob is lost, the heading is held for ``lost_hold_steps`` steps (a short occlusion should not
swing the camera away) and then scans at ``scan_rate`` in the direction the target was last
seen drifting, until it is found again.

Onboard (numpy and OpenCV only): the simulator turns its camera with it (the config comes from
:meth:`orbit_sim.scene.CameraConfig.tracker_config`), and on a drone the tracker node
(:mod:`orbit_policy.tracker_node`) commands the yaw rate it asks for.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from orbit_msgs_py.names import IMAGE_WIDTH, STEP_S
from orbit_policy.shot import wrap_angle

KINDS = ("color", "appearance")
"""Tracker kinds: the orange threshold, or the look learned from the operator's box."""
PARAM_NAMES = {"kind": "tracker"}
"""TrackerConfig fields whose ROS parameter (the tracker node's) has another name."""
STATES = ("tracking", "holding", "scanning")
"""What the tracker did with the last image: saw the target, held the heading, or scanned."""
ORANGE_LO = (120, 30, 0)
"""Lower RGB bound of the target's orange, lit or shaded (grey, ground and sky fall outside)."""
ORANGE_HI = (255, 170, 60)
"""Upper RGB bound of the target's orange."""


@dataclass(frozen=True)
class TrackerConfig:
    """The camera-yaw tracker (the same defaults as the tracker node's parameters and as the
    sim's :class:`orbit_sim.scene.CameraConfig`)."""

    kind: str = "color"
    """One of :data:`KINDS`: ``color`` (the orange threshold) or ``appearance`` (learned from
    the operator's box around the subject at shot start, :mod:`orbit_policy.appearance_tracker`)."""
    image_size: int = IMAGE_WIDTH
    """Image width and height (px)."""
    fov_deg: float = 90.0
    """Horizontal field of view of the camera (deg)."""
    yaw_gain: float = 0.8
    """Share of the measured bearing error to the blob corrected per image."""
    yaw_rate_max: float = 1.2
    """Gimbal yaw rate limit (rad/s)."""
    lost_hold_steps: int = 5
    """Images the heading is held after the target leaves the image, before scanning."""
    scan_rate: float = 0.4
    """Yaw rate while scanning for a lost target (rad/s)."""
    min_blob_px: int = 2
    """Fewest target pixels that count as a detection."""
    frame_period: float = STEP_S
    """Image period (s): one image's turn is at most ``yaw_rate_max * frame_period``."""
    operator_box: tuple[int, ...] = ()
    """The operator's box around the subject (x, y, w, h px) the appearance tracker starts
    from at each shot start; () = a centred box of ``operator_box_size``."""
    operator_box_size: tuple[int, int] = (6, 16)
    """Width and height (px, at most the image) of the centred box used without an
    ``operator_box`` (the subject's box at the sim's start distance is about 1 x 5 px, a
    little above the centre)."""

    def __post_init__(self) -> None:
        n = self.image_size
        checks = [
            (self.kind in KINDS, f"kind must be one of {KINDS}, got {str(self.kind)[:40]!r}"),
            (n > 0, f"image_size must be > 0, got {n}"),
            (0 < self.fov_deg < 180, f"fov_deg must lie in (0, 180), got {self.fov_deg}"),
            (self.yaw_rate_max > 0, f"yaw_rate_max must be > 0, got {self.yaw_rate_max}"),
            (self.min_blob_px > 0, f"min_blob_px must be > 0, got {self.min_blob_px}"),
            (self.frame_period > 0, f"frame_period must be > 0, got {self.frame_period}"),
            (min(self.yaw_gain, self.lost_hold_steps, self.scan_rate) >= 0,
             "yaw_gain, lost_hold_steps and scan_rate must be >= 0"),
            (len(self.operator_box) in (0, 4), "operator_box must be [] or [x, y, w, h], got "
             f"{len(self.operator_box)} values"),
            (len(self.operator_box_size) == 2 and min(self.operator_box_size) > 0,
             f"operator_box_size must be [w, h] > 0, got {self.operator_box_size}"),
        ]
        if len(self.operator_box) == 4:
            x, y, w, h = self.operator_box
            checks.append((w > 0 and h > 0 and x >= 0 and y >= 0 and x + w <= n and y + h <= n,
                           f"operator_box {self.operator_box} must lie inside the {n} px image"))
        for ok, problem in checks:
            if not ok:
                raise ValueError(problem)

    def start_box(self) -> tuple[int, int, int, int]:
        """The operator's box (x, y, w, h px): ``operator_box``, or the centred default."""
        if self.operator_box:
            x, y, w, h = self.operator_box
            return x, y, w, h
        w, h = (min(v, self.image_size) for v in self.operator_box_size)
        return (self.image_size - w) // 2, (self.image_size - h) // 2, w, h


def orange_mask(rgb: np.ndarray) -> np.ndarray:
    """Pixels of the target's orange (uint8 mask, 255 = target), thresholded in RGB."""
    return cv2.inRange(rgb, ORANGE_LO, ORANGE_HI)


@dataclass
class Detection:
    """Where the blob is: bearing error (rad, > 0 to the left) and its pixel count."""

    bearing: float
    pixels: int


class YawTracker:
    """Keeps the orange target centred horizontally by turning the camera heading."""

    wants_operator_box = False
    """Whether :meth:`start` needs the operator's box around the subject at shot start."""

    def __init__(self, cfg: TrackerConfig) -> None:
        self.cfg = cfg
        self.dt = cfg.frame_period
        self._tan_half = math.tan(math.radians(cfg.fov_deg) / 2)
        self._column_centres = np.arange(cfg.image_size) + 0.5
        self.lost_steps = 0
        self._last_sign = 1.0

    def reset(self) -> None:
        """Forget the track (new episode)."""
        self.lost_steps = 0
        self._last_sign = 1.0

    def start(self, rgb: np.ndarray, box: tuple[int, int, int, int]) -> None:
        """The operator's framing at shot start (image, box x, y, w, h); orange needs none."""

    def detect(self, rgb: np.ndarray) -> Detection | None:
        """The blob's bearing error, or None if fewer than ``min_blob_px`` orange pixels."""
        columns = cv2.reduce(orange_mask(rgb), 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S)[0] // 255
        pixels = int(columns.sum())
        if pixels < self.cfg.min_blob_px:
            return None
        cx = float(columns @ self._column_centres) / pixels
        u = 2.0 * cx / rgb.shape[1] - 1.0
        return Detection(math.atan(-u * self._tan_half), pixels)

    def turn(self, rgb: np.ndarray) -> tuple[float, bool]:
        """The heading change (rad) this image asks for, and whether it saw the target: a
        share of the bearing error, 0 while holding, the scan's step once lost longer; at
        most ``yaw_rate_max`` over one frame period."""
        det = self.detect(rgb)
        max_turn = self.cfg.yaw_rate_max * self.dt
        if det is not None:
            self.lost_steps = 0
            if abs(det.bearing) > 1e-3:
                self._last_sign = math.copysign(1.0, det.bearing)
            return float(np.clip(self.cfg.yaw_gain * det.bearing, -max_turn, max_turn)), True
        self.lost_steps += 1
        if self.lost_steps <= self.cfg.lost_hold_steps:
            return 0.0, False
        return self._last_sign * min(self.cfg.scan_rate * self.dt, max_turn), False

    def update(self, yaw: float, rgb: np.ndarray) -> tuple[float, bool]:
        """The heading for the next step given this step's image, and whether it saw the target
        (the sim's camera)."""
        turn, seen = self.turn(rgb)
        holding = not seen and self.lost_steps <= self.cfg.lost_hold_steps
        return (yaw if holding else wrap_angle(yaw + turn)), seen

    def command(self, rgb: np.ndarray) -> tuple[float, bool]:
        """The yaw rate (rad/s) that makes :meth:`turn`'s change over one frame period (a
        drone's camera, :mod:`orbit_policy.tracker_node`), and whether it saw the target."""
        turn, seen = self.turn(rgb)
        return turn / self.dt, seen

    @property
    def state(self) -> str:
        """One of :data:`STATES`, after the last image."""
        if self.lost_steps == 0:
            return "tracking"
        return "holding" if self.lost_steps <= self.cfg.lost_hold_steps else "scanning"


def tracker_parameters(cfg: TrackerConfig) -> dict[str, Any]:
    """The tracker node's parameters for ``cfg`` (an empty operator box left out: the node's
    default)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if value != ():
            name = PARAM_NAMES.get(f.name, f.name)
            out[name] = list(value) if isinstance(value, tuple) else value
    return out


def make_tracker(cfg: TrackerConfig) -> YawTracker:
    """The yaw tracker ``cfg.kind`` names: ``color`` or ``appearance``."""
    if cfg.kind == "appearance":
        from orbit_policy.appearance_tracker import AppearanceTracker

        return AppearanceTracker(cfg)
    return YawTracker(cfg)

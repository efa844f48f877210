"""What turns the sim's camera heading: its own image tracker, or a commanded yaw rate.

With ``tracker`` (the default, and what every in-process env does) the heading follows the
onboard tracker of the scene's camera (:mod:`orbit_policy.tracker`) on the sim's own images.
With ``command`` it turns at the yaw rate it is commanded (:class:`CommandedYaw`), as a real
drone's does: the sim node takes it from the MAVROS setpoints, which the bridge fills from the
tracker node (``yaw_source: tracker``), so the image tracker runs onboard, in the loop.
"""

from __future__ import annotations

import numpy as np

from orbit_policy.shot import wrap_angle
from orbit_policy.tracker import YawTracker, make_tracker
from orbit_sim.scene import SceneConfig

CAMERA_YAWS = ("tracker", "command")
"""What turns the camera heading: the sim's image tracker, or the commanded yaw rate."""


class CommandedYaw:
    """Turns the heading at the last commanded yaw rate, within the gimbal's ``yaw_rate_max``;
    the interface of :class:`~orbit_policy.tracker.YawTracker` that the env uses."""

    wants_operator_box = False
    """No operator's box: nothing is tracked here."""

    def __init__(self, yaw_rate_max: float, dt: float) -> None:
        self.yaw_rate_max = yaw_rate_max
        self.dt = dt
        self.rate = 0.0
        """The yaw rate the next steps turn at (rad/s, clipped)."""

    def command(self, rate: float) -> None:
        """Turn at ``rate`` (rad/s) from the next step on, clipped to ``yaw_rate_max``."""
        self.rate = float(np.clip(rate, -self.yaw_rate_max, self.yaw_rate_max))

    def reset(self) -> None:
        """A new episode: no turn until commanded."""
        self.rate = 0.0

    def start(self, rgb: np.ndarray, box: tuple[int, int, int, int]) -> None:
        """The operator's framing: not needed."""

    def update(self, yaw: float, rgb: np.ndarray) -> tuple[float, bool]:
        """The heading one step on (the image is not looked at), and False: nothing seen."""
        del rgb
        return wrap_angle(yaw + self.rate * self.dt), False


def make_camera_yaw(scene: SceneConfig, camera_yaw: str) -> YawTracker | CommandedYaw:
    """What turns the camera of ``scene``: one of :data:`CAMERA_YAWS`."""
    if camera_yaw not in CAMERA_YAWS:
        raise ValueError(f"camera_yaw must be one of {CAMERA_YAWS}, got {camera_yaw!r}")
    if camera_yaw == "command":
        return CommandedYaw(scene.camera.yaw_rate_max, scene.dt)
    return make_tracker(scene.camera.tracker_config(scene.dt))

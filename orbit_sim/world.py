"""The pybullet world: grey boxes, the orange target, an RGB + segmentation camera, a LiDAR.

A scene's :class:`~orbit_sim.appearance.AppearanceConfig` (when it has one) recolours the boxes,
the ground and the sky, textures the ground, sets the light, swaps the subject's body and adds
distractors, and runs camera effects on the RGB image only (never on the segmentation).

Rendering uses pybullet's CPU (TinyRenderer) in a DIRECT client. The ground and the sky are not
bodies: with a level, fixed-pitch gimbal the horizon sits on a fixed image row, so they are a
precomputed background composited where the segmentation mask is empty. This keeps the large
ground polygon out of the rasteriser, which would otherwise triple the render time; collision
with the ground is tested analytically (orbit_sim.kinematics).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Iterator
from types import ModuleType

import cv2
import numpy as np

from orbit_sim.appearance import AppearanceConfig, CameraEffects, ground_texture, subject_palette
from orbit_sim.scene import CameraConfig, SceneConfig, Target


@contextlib.contextmanager
def _stderr_silenced() -> Iterator[None]:
    """File descriptor 2 points at /dev/null inside (C-level prints included)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _import_pybullet() -> ModuleType:
    """pybullet without the build-time banner its C module prints to stderr on import (the
    CLI's stderr carries errors only); an ImportError still propagates."""
    with _stderr_silenced():
        import pybullet

    return pybullet


pb = _import_pybullet()
cv2.setNumThreads(1)  # on 84x84 images the thread pool's dispatch and spinning workers cost more
# CPU than the work they share (about half of a randomised render's cost when left on)

GROUND_RGB = (96, 112, 72)
SKY_RGB = (176, 200, 228)
BOX_RGBA = (0.55, 0.55, 0.57, 1.0)


def _ground_rows(cam: CameraConfig) -> np.ndarray:
    """Which image rows of a level camera at the given pitch look below the horizon (H,)."""
    n = cam.size
    half = math.tan(math.radians(cam.fov_deg) / 2)
    y = (1.0 - 2.0 * (np.arange(n) + 0.5) / n) * half
    p = math.radians(cam.pitch_deg)
    return y * math.cos(p) + math.sin(p) < 0.0


def _rgb8(color: tuple[float, float, float] | None, default: tuple[int, int, int],
          ) -> tuple[int, int, int]:
    return default if color is None else tuple(round(255 * c) for c in color)


def background(cam: CameraConfig, ground: tuple[int, int, int] = GROUND_RGB,
               sky: tuple[int, int, int] = SKY_RGB) -> np.ndarray:
    """Sky above and ground below the horizon of a level camera at the given pitch (H, W, 3)."""
    n = cam.size
    below = _ground_rows(cam)
    img = np.empty((n, n, 3), np.uint8)
    img[below] = ground
    img[~below] = sky
    return img


def camera_forward(yaw: float, pitch: float) -> np.ndarray:
    """Unit optical axis in the odom frame for a camera heading ``yaw`` and ``pitch`` (rad)."""
    return np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw),
                     math.sin(pitch)])


def beam_angles(beams: int) -> np.ndarray:
    """Bearing (rad, base_link) of each LiDAR beam: beam i at ``2 pi i / beams``."""
    return 2 * math.pi * np.arange(beams) / beams


class GroundTexture:
    """The ground's texture seen from a pose: a homography from image to ground plane (four
    rays through the ground rows meet z = 0), then one nearest-neighbour warp of the tiled
    texture, so the pattern stays fixed on the ground as the camera moves."""

    def __init__(self, cam: CameraConfig, a: AppearanceConfig, sky: np.ndarray,
                 ground_rgb: tuple[int, int, int]) -> None:
        self.texture = ground_texture(a, ground_rgb)
        self._texel = a.ground_tile / 8  # ground_texture's default tile of 8 px
        self._n = n = cam.size
        self._half = math.tan(math.radians(cam.fov_deg) / 2)
        self._pitch = math.radians(cam.pitch_deg)
        below = _ground_rows(cam)
        self._sky = sky
        first = int(np.argmax(below)) if below.any() else n
        rows = ((first + n - 1) // 2, n - 1)
        self._top = first  # the warp covers the ground rows only
        self._dst = np.array([(c, r) for r in rows for c in (0, n - 1)], np.float32)
        self._camera_rays = self._rays()
        self._roi = self._dst - np.array([0, first], np.float32)
        self._period = float(self.texture.shape[0])

    def _rays(self) -> list[tuple[float, float, float]]:
        """Camera-frame rays (forward x, left y, up z at heading 0) through the four pixels."""
        n, h, p = self._n, self._half, self._pitch
        cp, sp = math.cos(p), math.sin(p)
        rays = []
        for col, row in self._dst:
            x, y = (2.0 * (col + 0.5) / n - 1.0) * h, (1.0 - 2.0 * (row + 0.5) / n) * h
            rays.append((cp - y * sp, -x, sp + y * cp))  # forward + x right + y up
        return rays

    def __call__(self, q: np.ndarray, yaw: float) -> np.ndarray:
        """The background image (sky and textured ground) from pose ``q``, heading ``yaw``."""
        if self._top >= self._n - 1:  # no ground in view (a camera pitched up)
            return self._sky
        c, s, k = math.cos(yaw), math.sin(yaw), 1.0 / self._texel
        # texture coordinates relative to a whole period near the UAV: small numbers, same image
        x0 = q[0] * k - (q[0] * k) % self._period
        y0 = q[1] * k - (q[1] * k) % self._period
        src = np.array([((q[0] - q[2] / rz * (c * rx - s * ry)) * k - x0,
                         (q[1] - q[2] / rz * (s * rx + c * ry)) * k - y0)
                        for rx, ry, rz in self._camera_rays], np.float32)
        m = cv2.getPerspectiveTransform(self._roi, src)
        img = self._sky.copy()
        img[self._top:] = cv2.warpPerspective(self.texture, m, (self._n, self._n - self._top),
                                              flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                              borderMode=cv2.BORDER_WRAP)
        return img


class World:
    """One pybullet client holding a scene's solids and its sensors."""

    def __init__(self, scene: SceneConfig) -> None:
        self.scene = scene
        self.client = pb.connect(pb.DIRECT)
        a = scene.appearance
        colors = a.box_colors if a is not None and a.box_colors else (BOX_RGBA[:3],)
        self.box_ids = [self._box(b.half_extents, (*b.center, b.half_extents[2]),
                                  (*colors[i % len(colors)], 1.0))
                        for i, b in enumerate(scene.boxes)]
        t = scene.target
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=t.radius, height=t.height,
                                      physicsClientId=self.client)
        if a is None or a.subject == "cylinder":
            color = t.color if a is None else subject_palette(a, t.color)[0]
            vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=t.radius, length=t.height,
                                       rgbaColor=(*color, 1.0), physicsClientId=self.client)
            self.target_id = pb.createMultiBody(0, col, vis, (*t.position, t.height / 2),
                                                physicsClientId=self.client)
        else:
            self.target_id = self._person(t, col, subject_palette(a, t.color))
        cam = scene.camera
        self._proj = pb.computeProjectionMatrixFOV(cam.fov_deg, 1.0, cam.near, cam.far,
                                                   physicsClientId=self.client)
        self._light: dict = {}
        self._effects: CameraEffects | None = None
        self._ground: GroundTexture | None = None
        self.distractor_ids: list[int] = []
        if a is None:
            self._background = background(cam)
        else:
            ground = _rgb8(a.ground_color, GROUND_RGB)
            self._background = background(cam, ground, _rgb8(a.sky_color, SKY_RGB))
            self._light = {**a.light_kwargs(), "shadow": int(a.shadow)}
            if a.has_camera_effects:
                self._effects = CameraEffects(a, cam.size)
            if a.ground_texture > 0:
                self._ground = GroundTexture(cam, a, self._background, ground)
            self.distractor_ids = self._distractors(a)
        self._pitch = math.radians(cam.pitch_deg)
        n = scene.lidar.beams
        self._beam_angles = beam_angles(n)
        self._rays_from = np.zeros((n, 3))
        self._rays_to = np.zeros((n, 3))

    def _box(self, half: tuple[float, float, float], pos: tuple[float, float, float],
             rgba: tuple[float, float, float, float] = BOX_RGBA) -> int:
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba,
                                   physicsClientId=self.client)
        return pb.createMultiBody(0, col, vis, pos, physicsClientId=self.client)

    def _person(self, t: Target, col: int, palette: tuple) -> int:
        """Legs, torso, arms and head within the cylinder's footprint and height, as boxes (a
        box costs TinyRenderer a fifth of a capsule or a sphere, and the person must keep the
        render within 1.3x of the cylinder's); one body, so its segmentation id marks all of
        it. The collision shape (the LiDAR's) stays the cylinder."""
        sz, sr = t.height / 1.8, t.radius / 0.3
        top, legs, head = ((*c, 1.0) for c in palette)
        base_z = t.height / 2

        def box(half: tuple[float, float, float], y: float, z: float, rgba: tuple,
                on_base: bool = False) -> tuple[int, tuple[float, float, float]]:
            """A part (sizes and heights for a 1.8 m, 0.3 m subject): its visual shape and its
            centre relative to the base (``on_base``: the shape itself is offset by it)."""
            at = (0.0, y * sr, z * sz - base_z)
            vis = pb.createVisualShape(pb.GEOM_BOX, rgbaColor=rgba, physicsClientId=self.client,
                                       halfExtents=(half[0] * sr, half[1] * sr, half[2] * sz),
                                       visualFramePosition=at if on_base else (0, 0, 0))
            return vis, at

        torso, _ = box((0.14, 0.19, 0.33), 0.0, 1.15, top, on_base=True)
        parts = [box((0.08, 0.08, 0.42), y, 0.42, legs) for y in (0.1, -0.1)]
        parts += [box((0.06, 0.06, 0.31), y, 1.14, top) for y in (0.25, -0.25)]
        parts.append(box((0.1, 0.09, 0.13), 0.0, 1.67, head))
        k = len(parts)
        return pb.createMultiBody(
            0, col, torso, (*t.position, base_z),
            linkMasses=[0.0] * k, linkCollisionShapeIndices=[-1] * k,
            linkVisualShapeIndices=[v for v, _ in parts], linkPositions=[p for _, p in parts],
            linkOrientations=[(0, 0, 0, 1)] * k, linkInertialFramePositions=[(0, 0, 0)] * k,
            linkInertialFrameOrientations=[(0, 0, 0, 1)] * k, linkParentIndices=[0] * k,
            linkJointTypes=[pb.JOINT_FIXED] * k, linkJointAxis=[(0, 0, 1)] * k,
            physicsClientId=self.client)

    def _distractors(self, a: AppearanceConfig) -> list[int]:
        """Visual-only boxes (no collision shape: the LiDAR and the collision test ignore them;
        boxes, as spheres and cylinders cost TinyRenderer five times more) 0.4 to 1 m tall,
        below the flight band, turned at random, 2 to 9 m from the subject, some in its
        colour."""
        rng = np.random.default_rng([a.seed, 3])
        t = self.scene.target
        x0, x1, y0, y1, _ = self.scene.arena
        ids = []
        for _ in range(a.distractors):
            d, ang = rng.uniform(2.0, 9.0), rng.uniform(-math.pi, math.pi)
            x = float(np.clip(t.position[0] + d * math.cos(ang), x0, x1))
            y = float(np.clip(t.position[1] + d * math.sin(ang), y0, y1))
            color = (subject_palette(a, t.color)[0] if rng.random() < a.distractor_subject_share
                     else tuple(rng.uniform(0.1, 0.9, 3)))
            half = (*rng.uniform(0.15, 0.4, 2), rng.uniform(0.2, 0.5))
            turn = pb.getQuaternionFromEuler((0.0, 0.0, rng.uniform(0, math.pi)))
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=(*color, 1.0),
                                       physicsClientId=self.client)
            ids.append(pb.createMultiBody(0, -1, vis, (x, y, half[2]), turn,
                                          physicsClientId=self.client))
        return ids

    def move_boxes(self, offsets: np.ndarray) -> None:
        """Shift every box by its x, y offset from the scene file (training jitter)."""
        for body, b, off in zip(self.box_ids, self.scene.boxes, offsets, strict=True):
            pos = (b.center[0] + off[0], b.center[1] + off[1], b.half_extents[2])
            pb.resetBasePositionAndOrientation(body, pos, (0, 0, 0, 1),
                                               physicsClientId=self.client)

    def move_target(self, xy: np.ndarray) -> None:
        """Put the subject's body at x, y (a moving subject)."""
        pos = (float(xy[0]), float(xy[1]), self.scene.target.height / 2)
        pb.resetBasePositionAndOrientation(self.target_id, pos, (0, 0, 0, 1),
                                           physicsClientId=self.client)

    def render_raw(self, q: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """The bare pybullet camera call: RGBA (H, W, 4) and segmentation (H, W)."""
        n = self.scene.camera.size
        view = pb.computeViewMatrix(q, q + camera_forward(yaw, self._pitch), (0, 0, 1),
                                    physicsClientId=self.client)
        light = self._light or {"shadow": 0}
        _, _, rgba, _, seg = pb.getCameraImage(n, n, view, self._proj, **light,
                                               renderer=pb.ER_TINY_RENDERER,
                                               physicsClientId=self.client)
        return rgba, seg

    def render(self, q: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """The camera image, rgb8 (H, W, 3) uint8, and the segmentation mask (body id, -1 none).
        Camera effects apply to the image only."""
        rgba, seg = self.render_raw(q, yaw)
        rgb = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)
        back = self._background if self._ground is None else self._ground(q, yaw)
        cv2.copyTo(back, (seg < 0).view(np.uint8), rgb)
        if self._effects is not None:
            rgb = self._effects(rgb)
        return rgb, seg

    def operator_view(self, q: np.ndarray, yaw: float,
                      ) -> tuple[np.ndarray, tuple[int, int, int, int]]:
        """The operator's framing at shot start: the camera image with the subject in plain
        view (the boxes set aside for this one render, then put back, as if the operator had
        framed it before a box came between; the low distractors stay) and the box x, y, w, h
        around it."""
        movable = self.box_ids
        poses = [pb.getBasePositionAndOrientation(b, physicsClientId=self.client)
                 for b in movable]
        for b in movable:
            pb.resetBasePositionAndOrientation(b, (0, 0, -1e3), (0, 0, 0, 1),
                                               physicsClientId=self.client)
        try:
            rgb, seg = self.render(q, yaw)
        finally:
            for b, (pos, orn) in zip(movable, poses, strict=True):
                pb.resetBasePositionAndOrientation(b, pos, orn, physicsClientId=self.client)
        return rgb, self.target_box(seg)

    def lidar_raw(self, q: np.ndarray, yaw: float) -> list:
        """The bare pybullet ray batch of the 360-degree scan."""
        ang = yaw + self._beam_angles
        self._rays_from[:] = q
        self._rays_to[:, 0] = q[0] + self.scene.lidar.range_max * np.cos(ang)
        self._rays_to[:, 1] = q[1] + self.scene.lidar.range_max * np.sin(ang)
        self._rays_to[:, 2] = q[2]
        return pb.rayTestBatch(self._rays_from, self._rays_to, physicsClientId=self.client)

    def lidar(self, q: np.ndarray, yaw: float) -> np.ndarray:
        """Ranges (beams,) float32 in base_link order (beam 0 along x); range_max for no return."""
        frac = np.array([h[2] for h in self.lidar_raw(q, yaw)], dtype=np.float32)
        return frac * np.float32(self.scene.lidar.range_max)

    def target_box(self, seg: np.ndarray) -> tuple[int, int, int, int]:
        """x, y, w, h (px) of the subject's visible pixels; w = h = 0 when it is hidden."""
        x, y, w, h = cv2.boundingRect((seg == self.target_id).view(np.uint8))
        return x, y, w, h

    def target_area(self, seg: np.ndarray) -> float:
        """S_measured: bounding-box area of the visible target pixels, as a share of the image."""
        _, _, w, h = self.target_box(seg)
        return w * h / seg.size

    def close(self) -> None:
        """Disconnect the pybullet client."""
        if self.client >= 0 and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = -1

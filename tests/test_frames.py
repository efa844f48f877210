"""The frame tree and the pinhole model (orbit_msgs_py.frames, no ROS): the optical axes, the
camera pitch, and the intrinsics against pybullet's own camera matrices."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from orbit_msgs_py.frames import (
    BASE_FRAME,
    CAMERA_FRAME,
    CAMERA_OPTICAL_FRAME,
    LIDAR_FRAME,
    ODOM_FRAME,
    PinholeCamera,
    Transform,
    frame_matches,
    frame_prefix,
    is_frame_prefix,
    odom_transform,
    quaternion_matrix,
    static_transforms,
)
from orbit_sim.scene import load_scene
from orbit_sim.world import camera_forward

PITCH_DEG = -12.0


def chain(pitch_deg: float = PITCH_DEG) -> dict[str, Transform]:
    return {t.child: t for t in static_transforms(pitch_deg)}


def test_static_tree_names_the_rep103_frames():
    tree = chain()
    assert {(t.parent, t.child) for t in tree.values()} == {
        (BASE_FRAME, CAMERA_FRAME), (CAMERA_FRAME, CAMERA_OPTICAL_FRAME),
        (BASE_FRAME, LIDAR_FRAME)}
    for t in tree.values():
        assert np.linalg.norm(t.rotation) == pytest.approx(1.0)
        np.testing.assert_allclose(quaternion_matrix(t.rotation) @ quaternion_matrix(
            t.rotation).T, np.eye(3), atol=1e-12)
    np.testing.assert_array_equal(tree[LIDAR_FRAME].matrix(), np.eye(4))


def test_optical_frame_axes_are_z_forward_x_right_y_down():
    r = quaternion_matrix(chain()[CAMERA_OPTICAL_FRAME].rotation)  # optical -> camera_link
    np.testing.assert_allclose(r @ [0, 0, 1], [1, 0, 0], atol=1e-12)  # z: forward
    np.testing.assert_allclose(r @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # x: right
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # y: down


def test_camera_pitch_tilts_the_optical_axis_down():
    tree = chain()
    base_from_optical = tree[CAMERA_FRAME].matrix() @ tree[CAMERA_OPTICAL_FRAME].matrix()
    axis = base_from_optical[:3, :3] @ [0, 0, 1]
    np.testing.assert_allclose(axis, camera_forward(0.0, math.radians(PITCH_DEG)), atol=1e-12)
    assert math.degrees(math.asin(axis[2])) == pytest.approx(PITCH_DEG)
    down = base_from_optical[:3, :3] @ [0, 1, 0]  # image "down" leans backwards and down
    assert down[2] < 0 and down[0] < 0


def test_odom_transform_places_base_link():
    t = odom_transform(np.array([1.0, -2.0, 3.0]), math.pi / 2)
    assert (t.parent, t.child, t.translation) == (ODOM_FRAME, BASE_FRAME, (1.0, -2.0, 3.0))
    np.testing.assert_allclose(t.matrix() @ [1, 0, 0, 1], [1, -1, 3, 1], atol=1e-12)


def test_frame_prefix_follows_the_namespace_as_robot_state_publishers():
    assert [frame_prefix(ns) for ns in ("/", "", "/drone1", "/fleet/drone_2/")] == [
        "", "", "drone1/", "fleet/drone_2/"]
    t = odom_transform(np.zeros(3), 0.0).prefixed("drone1/")
    assert (t.parent, t.child) == ("drone1/odom", "drone1/base_link")
    assert frame_matches("odom", "odom") and frame_matches("fleet/drone_2/odom", "odom")
    assert not any(frame_matches(f, "odom") for f in ("drone1_odom", "odom2", "drone1/map"))
    assert all(map(is_frame_prefix, ("", "drone1/", "fleet/drone_2/")))
    assert not any(map(is_frame_prefix, ("drone1", "/drone1/", "a//", "/")))


def test_intrinsics_follow_the_scene_fov():
    cam = load_scene("paper").camera
    model = PinholeCamera(cam.size, cam.size, cam.fov_deg)
    f = (cam.size / 2) / math.tan(math.radians(cam.fov_deg) / 2)
    np.testing.assert_allclose(model.k, [[f, 0, 41.5], [0, f, 41.5], [0, 0, 1]])
    np.testing.assert_allclose(model.p[:, :3], model.k)
    np.testing.assert_array_equal(model.p[:, 3], 0.0)


@pytest.mark.parametrize("fov_deg, pitch_deg, yaw", [(90.0, -12.0, 0.3), (60.0, -30.0, -2.0)])
def test_projection_matches_the_pybullet_camera(fov_deg: float, pitch_deg: float, yaw: float):
    """A world point projected through odom -> ... -> camera_optical_frame and K lands on
    the pixel where pybullet's view and projection matrices (as orbit_sim.world sets them
    up) put it."""
    size = 84
    q = np.array([3.0, -1.0, 2.5])
    model = PinholeCamera(size, size, fov_deg)
    view = np.array(pb.computeViewMatrix(q, q + camera_forward(yaw, math.radians(pitch_deg)),
                                         (0, 0, 1))).reshape(4, 4).T
    proj = np.array(pb.computeProjectionMatrixFOV(fov_deg, 1.0, 0.1, 100.0)).reshape(4, 4).T
    tree = chain(pitch_deg)
    odom_from_optical = (odom_transform(q, yaw).matrix() @ tree[CAMERA_FRAME].matrix()
                         @ tree[CAMERA_OPTICAL_FRAME].matrix())
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(200):
        p = q + rng.uniform(-8, 8, 3)
        clip = proj @ view @ np.append(p, 1.0)
        ndc = clip[:2] / clip[3]
        if clip[3] <= 0 or np.abs(ndc).max() > 1:  # behind the camera or outside the image
            continue
        expected = [(ndc[0] + 1) / 2 * size - 0.5, (1 - ndc[1]) / 2 * size - 0.5]
        local = np.linalg.inv(odom_from_optical) @ np.append(p, 1.0)
        np.testing.assert_allclose(model.project(local[:3]), expected, atol=1e-3)  # float32
        checked += 1
    assert checked > 10

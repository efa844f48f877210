"""orbit_sim core: rewards, kinematics, collision, tracker, calibration, env, metrics, scenes."""

from __future__ import annotations

import dataclasses
import logging
import math
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from orbit_mpc.frames import world_to_base
from orbit_policy.observation import OBSERVATION
from orbit_policy.shot import ShotCommand, ShotProgress, wrap_angle
from orbit_policy.tracker import YawTracker
from orbit_sim.calibrate import fit, sample_areas
from orbit_sim.env import OrbitEnv
from orbit_sim.ground_truth import GroundTruth
from orbit_sim.kinematics import Obstacles, integrate, swept_collision
from orbit_sim.metrics import EpisodeMetrics
from orbit_sim.rewards import (
    RewardTerms,
    altitude_reward,
    obstacle_reward,
    occlusion_reward,
    orbit_reward,
    smoothness_reward,
)
from orbit_sim.rollout import run_episode
from orbit_sim.scene import (
    Box,
    OrbitSpec,
    RewardConfig,
    SceneError,
    load_scene,
    scene_from_dict,
)
from orbit_sim.shots.orbit import OrbitReference
from orbit_sim.world import World


@pytest.fixture(scope="module")
def scene():
    return load_scene("paper")


@pytest.fixture(scope="module")
def env(scene):
    e = OrbitEnv(scene)
    yield e
    e.close()


# --- rewards, against values computed by hand ---------------------------------------------

def test_orbit_reward_hand_values():
    assert orbit_reward(np.array([1.0, 2.0, 2.0]), np.array([1.0, 0.0, 2.0]), 9.0) == \
        pytest.approx(1 - 4 / 9)
    assert orbit_reward(np.zeros(3), np.array([3.0, 0.0, 0.0]), 9.0) == 0.0  # e_d == e_th
    assert orbit_reward(np.zeros(3), np.zeros(3), 9.0) == 1.0


def test_altitude_reward_hand_values():
    assert altitude_reward(2.5, 1.5, 4.0) == 0.0
    assert altitude_reward(1.5, 1.5, 4.0) == -0.5
    assert altitude_reward(4.2, 1.5, 4.0) == -0.5


def test_obstacle_reward_hand_values():
    assert obstacle_reward(10.0, 10.0, 5.0) == pytest.approx(-math.exp(-5.0))
    assert obstacle_reward(2.0, 10.0, 5.0) == pytest.approx(-math.exp(-1.0))
    assert obstacle_reward(0.0, 10.0, 5.0) == -1.0


def test_occlusion_reward_hand_values():
    assert occlusion_reward(0.01, 0.01, 4.0) == 1.0
    assert occlusion_reward(0.01, 0.005, 4.0) == pytest.approx(math.exp(-1.0))
    assert occlusion_reward(0.01, 0.0, 4.0) == pytest.approx(math.exp(-4.0))


def test_smoothness_reward_hand_values():
    assert smoothness_reward(np.array([1.0, 0, 0]), np.array([2.0, 0, 0])) == pytest.approx(1.0)
    assert smoothness_reward(np.array([1.0, 0, 0]), np.array([0, 3.0, 0])) == pytest.approx(0.0)
    assert smoothness_reward(np.array([1.0, 1, 0]), np.array([-1.0, -1, 0])) == \
        pytest.approx(-1.0)
    assert smoothness_reward(np.zeros(3), np.array([1.0, 0, 0])) == 0.0


def test_total_reward_uses_paper_coefficients():
    cfg = RewardConfig(sigma_smooth=0.2)
    t = RewardTerms(orbit=0.5, altitude=-0.5, obstacle=-0.1, occlusion=0.8, smoothness=1.0)
    no_smooth = 1.0 * 0.5 + 1.0 * -0.5 + 0.7 * -0.1 + 0.6 * 0.8
    assert t.total(cfg, with_smoothness=False) == pytest.approx(no_smooth)
    assert t.total(cfg) == pytest.approx(no_smooth + 0.2)


# --- kinematics and collision -------------------------------------------------------------

def test_kinematics_is_eq3():
    q = integrate(np.array([1.0, 2.0, 3.0]), np.array([1.0, -2.0, 0.5]), 0.4)
    np.testing.assert_allclose(q, [1.4, 1.2, 3.2])


def test_swept_collision_does_not_tunnel_through_a_thin_wall(scene):
    wall = dataclasses.replace(scene, boxes=(Box((5.0, 0.0), (0.01, 3.0, 3.0)),))
    obstacles = Obstacles.from_scene(wall)
    p0, p1 = np.array([4.4, 0.0, 2.0]), np.array([5.6, 0.0, 2.0])
    # Both end points are clear of the wall: only the swept test sees it.
    assert obstacles.distance(np.stack([p0, p1])).min() > scene.uav_radius
    hit, stop, dist = swept_collision(p0, p1, obstacles, scene.uav_radius)
    assert hit
    assert stop[0] < 5.0 - 0.01 - 0.5 * scene.uav_radius
    assert dist == pytest.approx(5.0 - 0.01 - stop[0])
    hit, stop, _ = swept_collision(p0, np.array([4.5, 0.0, 2.0]), obstacles, scene.uav_radius)
    assert not hit
    np.testing.assert_allclose(stop, [4.5, 0.0, 2.0])


def test_swept_collision_with_ground_and_target(scene):
    obstacles = Obstacles.from_scene(scene)
    hit, _, _ = swept_collision(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -0.2]), obstacles,
                             0.3)
    assert hit
    tx, ty = scene.target.position
    hit, _, _ = swept_collision(np.array([tx - 1.5, ty, 1.0]), np.array([tx + 1.5, ty, 1.0]),
                             obstacles, 0.3)
    assert hit


def test_collision_terminates_with_penalty(scene):
    env = OrbitEnv(scene)
    env.reset(options={"start": (0.0, 0.0)})
    b = scene.boxes[2]  # the box beside the [0, 0] start
    env.q = np.array([b.center[0], b.center[1] - b.half_extents[1] - 0.6, 2.0])
    env.yaw = math.pi / 2  # base_link x points at the box
    _, reward, terminated, truncated, info = env.step(np.array([3.0, 0.0, 0.0]))
    assert terminated and not truncated and info["collision"]
    assert reward == pytest.approx(info["reward_total"] - scene.reward.collision_penalty)
    assert env.q[1] < b.center[1] - b.half_extents[1]
    env.close()


# --- tracker ------------------------------------------------------------------------------

def test_yaw_tracker_keeps_target_in_frame_during_an_orbit(scene):
    """Teleport the UAV along the reference circle; the heading only sees images."""
    world = World(scene)
    tracker = YawTracker(scene.camera.tracker_config(scene.dt))
    start = np.array([*scene.starts[0], scene.orbit.altitude])
    ref = OrbitReference.from_spec(scene.orbit, scene.orbit_center, start)
    yaw = math.atan2(-ref.position(0.0)[1] + scene.target.position[1],
                     -ref.position(0.0)[0] + scene.target.position[0]) + 0.5
    in_frame = []
    for k in range(100):
        q = ref.position(k * scene.dt)
        rgb, seg = world.render(q, yaw)
        in_frame.append(bool((seg == world.target_id).any()))
        yaw, _ = tracker.update(yaw, rgb)
    world.close()
    assert np.mean(in_frame[3:]) == 1.0  # after the first correction, never lost


def test_yaw_tracker_holds_then_scans_when_lost(scene):
    tracker = YawTracker(scene.camera.tracker_config(scene.dt))
    empty = np.zeros((84, 84, 3), np.uint8)
    yaws = [0.3]
    for _ in range(scene.camera.lost_hold_steps + 3):
        yaws.append(tracker.update(yaws[-1], empty)[0])
    assert yaws[: scene.camera.lost_hold_steps + 1] == [0.3] * (scene.camera.lost_hold_steps + 1)
    assert yaws[-1] != 0.3


# --- calibration --------------------------------------------------------------------------

def test_calibration_fit_recovers_a_known_polynomial():
    d = np.linspace(2.0, 20.0, 50)
    s = 0.3 / d**2 + 0.001 / d
    cal = fit(d, s)
    assert cal.residual_rms < 1e-6
    assert cal.area(5.0) == pytest.approx(0.3 / 25 + 0.001 / 5, rel=1e-4)
    assert cal.area(100.0) == pytest.approx(cal.area(20.0))  # clamped to the fitted range


def test_calibration_on_rendered_samples(scene):
    d, s = sample_areas(scene, n=150, seed=1)
    cal = fit(d, s)
    rel = np.abs(s - np.array([cal.area(x) for x in d])) / s
    assert np.median(rel) < 0.25  # pixel quantisation of an 84x84 box limits it
    near, far = cal.area(4.0), cal.area(12.0)
    assert near > 5 * far  # area falls with distance, roughly as 1/d^2


# --- env ----------------------------------------------------------------------------------

def test_check_env(env):
    check_env(env, skip_render_check=True)


def test_env_is_registered():
    e = gymnasium.make("orbit/Orbit-v0")
    obs, _ = e.reset(seed=0)
    assert obs["image"].shape == (84, 84, 3) and obs["image"].dtype == np.uint8
    assert e.spec.max_episode_steps == load_scene("paper").max_steps
    e.close()


def test_env_is_made_after_importing_gymnasium_alone():
    code = ("import sys, gymnasium; assert 'orbit_sim' not in sys.modules; "
            "e = gymnasium.make('orbit_sim:orbit/Orbit-v0'); "
            "print(e.spec.id, e.spec.max_episode_steps, type(e).__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).parents[1]).stdout.split()
    assert out == ["orbit/Orbit-v0", str(load_scene("paper").max_steps), "TimeLimit"]


def test_env_is_deterministic_under_a_seed(env):
    out = []
    for _ in range(2):
        env.reset(seed=7)
        rewards = [env.step(np.array([1.0, 0.5, 0.0]))[1] for _ in range(5)]
        out.append((env.q.copy(), rewards))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    assert out[0][1] == out[1][1]


def test_truncation_is_not_termination(scene):
    env = OrbitEnv(dataclasses.replace(scene, max_steps=3))
    env.reset(options={"start": (0.0, 0.0)})
    flags = [env.step(np.zeros(3))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    env.close()


def test_info_carries_ground_truth_and_every_term(env):
    _, info = env.reset(options={"start_index": 1})
    gt = info["ground_truth"]
    assert isinstance(gt, GroundTruth)
    assert gt.q_ref.shape == (10, 3) and gt.spheres.shape[1] == 4
    assert set(info["terms"]) == {"orbit", "altitude", "obstacle", "occlusion", "smoothness"}
    np.testing.assert_allclose(gt.q[:2], [0.0, 20.0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        gt.yaw = 0.0


def test_the_observation_holds_the_onboard_keys_and_no_ground_truth(env):
    assert set(env.observation_space.spaces) == set(OBSERVATION)
    obs, info = env.reset(options={"start_index": 0})
    assert env.observation_space.contains(obs)
    assert set(obs) == set(OBSERVATION)  # no subject, map, LiDAR or MPC key
    for _ in range(3):
        obs, *_, info = env.step(np.array([1.0, 0.5, 0.2]))
    gt = info["ground_truth"]
    np.testing.assert_allclose(obs["altitude"], [gt.q[2]], rtol=1e-6)
    np.testing.assert_allclose(obs["heading"], [math.cos(gt.yaw), math.sin(gt.yaw)], atol=1e-6)
    np.testing.assert_allclose(obs["velocity"], world_to_base(gt.a_prev, gt.yaw), atol=1e-6)
    assert np.linalg.norm(obs["velocity"]) == pytest.approx(np.linalg.norm([1.0, 0.5, 0.2]))
    o = env.scene.orbit
    np.testing.assert_allclose(obs["shot"], [o.radius, o.altitude, o.speed])
    assert obs["shot_lag"][0] == pytest.approx(info["shot_lag"], abs=1e-6)
    flat = np.concatenate([v.ravel().astype(float) for k, v in obs.items() if k != "image"])
    for secret in (gt.target, gt.spheres[:, :3].ravel(), gt.q[:2]):
        assert not np.isin(np.round(np.asarray(secret, float), 4), np.round(flat, 4)).all()


def test_nan_and_excess_actions_are_clamped_with_a_warning(env, caplog):
    env.reset(options={"start": (0.0, 0.0)})
    q0 = env.q.copy()
    with caplog.at_level(logging.WARNING, logger="orbit_sim.env"):
        _, _, _, _, info = env.step(np.array([np.nan, 100.0, -np.inf]))
    assert info["action_clamped"]
    assert "clamped" in caplog.text
    moved = env.q - q0
    assert np.linalg.norm(moved) == pytest.approx(3.0 * env.scene.dt, rel=1e-6)
    assert np.isfinite(env.q).all()


def test_random_starts_lie_on_the_start_circle(env):
    for seed in range(5):
        env.reset(seed=seed)
        r = np.linalg.norm(env.q[:2] - env.scene.orbit_center)
        assert r == pytest.approx(env.scene.start_radius)


# --- the reference and the metrics --------------------------------------------------------

def test_orbit_reference_px4_semantics():
    spec = OrbitSpec(radius=-6.0, altitude=2.5, speed=10.0, accel_max=2.0)
    ref = OrbitReference.from_spec(spec, np.array([10.0, 10.0]), np.array([0.0, 10.0]))
    assert ref.omega == pytest.approx(math.sqrt(2.0 * 6.0) / 6.0)  # v limited by v^2/r <= a
    np.testing.assert_allclose(ref.position(0.0), [4.0, 10.0, 2.5])
    assert ref.position(1.0)[1] < 10.0  # counter-clockwise from the west goes south
    cw = OrbitReference.from_spec(dataclasses.replace(spec, radius=6.0), np.array([10.0, 10.0]),
                                  np.array([0.0, 10.0]))
    assert cw.position(1.0)[1] > 10.0


def test_eval_metrics_on_a_hand_made_episode(scene):
    m = EpisodeMetrics(scene)

    def info(step, radial, z, visible, clearance, smooth, reward):
        gt = GroundTruth(np.array([0.0, 0.0, z]), 0.0, np.zeros(3), np.zeros((0, 4)),
                         np.zeros((10, 3)), step=step)
        return {"ground_truth": gt, "radial_error": radial, "altitude_error": z - 2.5,
                "tracking_error": abs(radial),
                "visible": visible, "clearance": clearance, "reward_no_smooth": reward,
                "collision": False, "terms": {"orbit": 1.0, "altitude": 0.0, "obstacle": 0.0,
                                              "occlusion": 1.0, "smoothness": smooth}}

    m.add(info(0, 8.0, 2.5, False, 3.0, 0.0, 0.0))
    m.add(info(1, 3.0, 2.5, False, 2.0, 0.0, 0.2))
    m.add(info(2, 0.5, 2.5, True, 1.5, 0.5, 1.0))
    m.add(info(3, -0.5, 3.5, True, 0.8, 1.0, 1.2))
    s = m.summary()
    assert s["steps"] == 3
    assert s["mean_reward"] == pytest.approx(0.8)
    assert s["visible_share"] == pytest.approx(2 / 3)
    assert s["orbit_phase_start_step"] == 2
    assert s["radius_rmse_m"] == pytest.approx(0.5)
    assert s["altitude_rmse_m"] == pytest.approx(math.sqrt(0.5))
    assert s["min_clearance_m"] == pytest.approx(0.8)
    assert s["mean_cosine_smoothness"] == pytest.approx(0.75)


# --- bad scenes ---------------------------------------------------------------------------

BASE = {"starts": [[0.0, 0.0], [0.0, 20.0]], "target": {"position": [10.0, 10.0]},
        "orbit": {"radius": -6.0, "speed": 2.0, "accel_max": 2.0}}


@pytest.mark.parametrize(("change", "field"), [
    ({"orbit": {"radius": 0.0}}, "orbit.radius"),
    ({"orbit": {"radius": -6.0, "speed": 5.0, "accel_max": 2.0}}, "orbit.speed"),
    ({"boxes": [{"center": [0.5, 0.0], "half_extents": [1.0, 1.0, 2.0]}]}, "boxes[0]"),
    ({"boxes": [{"center": [10.0, 10.5], "half_extents": [0.5, 0.5, 2.0]}]}, "boxes[0]"),
    ({"starts": [[0.0, 0.0], [0.0, 5.0]]}, "starts"),
    ({"orbit": {"radius": -6.0, "altitude": 9.0}}, "orbit.altitude"),
    ({"wings": 2}, "unknown field"),
])
def test_bad_scene_names_the_field(change, field):
    with pytest.raises(SceneError, match=field.replace("[", r"\[").replace("]", r"\]")):
        scene_from_dict({**BASE, **change})


def test_scene_without_its_own_calibration_takes_the_shipped_one_by_key(tmp_path):
    (tmp_path / "s.toml").write_text('starts = [[0.0, 0.0]]\n')
    assert load_scene(tmp_path / "s.toml").calibration == load_scene("paper").calibration


def test_shot_progress_estimates_the_phase_lag_from_heading_and_clock():
    shot = ShotProgress(omega=0.5)
    with pytest.raises(RuntimeError, match="reset"):
        shot.update(0.0)
    shot.reset(3.0)  # tracking perfectly: the heading turns with the reference, across +-pi
    for k in range(1, 41):
        shot.update(wrap_angle(3.0 + 0.5 * 0.4 * k))
        assert shot.lag(0.4 * k) == pytest.approx(0.0, abs=1e-9)
    assert shot.turned == pytest.approx(8.0)
    shot.reset(-1.0)  # hovering: the reference runs away at omega, wrapped
    for _ in range(20):
        shot.update(-1.0)
    assert shot.lag(8.0) == pytest.approx(wrap_angle(4.0))



# --- typed inputs and the shot command ----------------------------------------------------


class SpyController:
    """A learned controller that records what it is handed."""

    def __init__(self, inputs: tuple[str, ...]) -> None:
        self.inputs = inputs
        self.seen: list[dict] = []

    def reset(self) -> None:
        self.seen.clear()

    def act(self, obs: dict | GroundTruth) -> np.ndarray:
        self.seen.append(obs)
        return np.array([0.5, 0.0, 0.0])


class SpyTeacher(SpyController):
    """A privileged controller: handed the GroundTruth."""

    privileged = True

    def __init__(self) -> None:
        super().__init__(())


def test_a_learned_controller_is_handed_only_its_declared_keys(scene):
    env = OrbitEnv(dataclasses.replace(scene, max_steps=4))
    for inputs in (("image",), ("image", "shot", "velocity")):
        spy = SpyController(inputs)
        run_episode(env, spy, (0.0, 0.0))
        assert len(spy.seen) == 4 and all(set(o) == set(inputs) for o in spy.seen)
        assert not any(isinstance(v, GroundTruth) for o in spy.seen for v in o.values())
    teacher = SpyTeacher()
    run_episode(env, teacher, (0.0, 0.0))
    assert all(isinstance(gt, GroundTruth) for gt in teacher.seen) and len(teacher.seen) == 4
    env.close()


def test_the_shot_comes_from_the_scene_reset_options_or_set_shot(scene):
    env = OrbitEnv(scene)
    obs, _ = env.reset(options={"start": (0.0, 0.0), "shot": ShotCommand(5.0, 3.0, 1.5)})
    np.testing.assert_allclose(obs["shot"], [5.0, 3.0, 1.5])
    assert env.reference.omega < 0 and env.reference.radius == 5.0  # clockwise, PX4
    obs, _ = env.reset(options={"start": (0.0, 0.0)})  # the scene's shot again
    np.testing.assert_allclose(obs["shot"], [scene.orbit.radius, scene.orbit.altitude,
                                             scene.orbit.speed])
    for _ in range(5):
        obs, *_, info = env.step(np.array([1.0, 0.0, 0.0]))
    assert abs(info["shot_lag"]) > 0.01 and info["shot_count"] == 1
    q = env.q.copy()
    env.set_shot(ShotCommand(-8.0, 3.5, 2.0))
    obs, *_, info = env.step(np.zeros(3))
    gt = info["ground_truth"]
    bearing = math.atan2(q[1] - env.reference.center[1], q[0] - env.reference.center[0])
    assert env.reference.phase0 == pytest.approx(bearing)  # restarted at the UAV's bearing
    assert gt.t == pytest.approx(scene.dt) and info["shot_count"] == 2  # the clock restarted
    assert abs(info["shot_lag"]) < abs(env.reference.omega) * scene.dt + 0.2
    np.testing.assert_allclose(obs["shot"], [-8.0, 3.5, 2.0])
    np.testing.assert_allclose(gt.q_ref[:, 2], 3.5)
    with pytest.raises(SceneError, match=r"orbit\.speed"):
        env.set_shot(ShotCommand(-4.0, 3.0, 5.0))  # v^2 / r = 6.25 > accel_max
    with pytest.raises(SceneError, match=r"orbit\.altitude"):
        env.set_shot(ShotCommand(-6.0, 9.0, 2.0))
    assert env.shot == ShotCommand(-8.0, 3.5, 2.0)  # nothing changed
    env.close()

"""The moving subject and the shot family: paths, references, validation, the MPC on them."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from orbit_mpc import MPCConfig, OrbitMPC
from orbit_mpc.teacher import MPCTeacher
from orbit_msgs_py import codecs
from orbit_policy.shot import ShotCommand
from orbit_sim.env import OrbitEnv
from orbit_sim.rollout import run_episode
from orbit_sim.scene import (
    Box,
    SceneError,
    SubjectConfig,
    SubjectPath,
    load_scene,
    scene_from_dict,
    scene_to_toml,
    subject_clearance,
)
from orbit_sim.shots import get_shot
from orbit_sim.shots.chase import ChaseReference
from orbit_sim.shots.flyby import FlybyReference
from orbit_sim.shots.orbit import OrbitReference
from orbit_sim.subject import SubjectMotion, SubjectState, still, waypoint_state

SHOTS_DIR = Path(__file__).resolve().parents[1] / "orbit_sim" / "scenes" / "shots"


@pytest.fixture(scope="module")
def paper():
    return load_scene("paper", calibrated=False)


def _with_path(scene, **path):
    """The scene with this subject path (1 m/s unless given: the paper's 2 m/s Orbit plus
    the subject's speed must stay within the 3 m/s limit)."""
    path = {"speed": 1.0, **path}
    return dataclasses.replace(scene, subject=SubjectConfig(SubjectPath(**path)))


# --- the subject's path ------------------------------------------------------------------------

def test_waypoint_positions_by_hand():
    points = np.array([[10.0, 10.0], [14.0, 10.0], [14.0, 13.0]])
    s = waypoint_state(points, 2.0, False, 1.0)
    assert s.position.tolist() == [12.0, 10.0] and s.velocity.tolist() == [2.0, 0.0]
    s = waypoint_state(points, 2.0, False, 3.0)  # 6 m: 4 along x, then 2 up y
    assert s.position == pytest.approx([14.0, 12.0])
    assert s.velocity == pytest.approx([0.0, 2.0], abs=1e-12)
    assert s.heading == pytest.approx(math.pi / 2)
    # rounded at 1 rad/s: radius 2 m, cut to 1.5 m (half the 3 m segment) so the arc runs
    # from (12.5, 10) to (14, 11.5) round the centre (12.5, 11.5); halfway it faces 45 deg
    half = (2.5 + 1.5 * math.pi / 4) / 2.0
    s = waypoint_state(points, 2.0, False, half, turn_rate=1.0)
    k = 1.5 / math.sqrt(2)
    assert s.position == pytest.approx([12.5 + k, 11.5 - k])
    assert s.heading == pytest.approx(math.pi / 4) and s.yaw_rate == pytest.approx(2.0 / 1.5)
    assert s.velocity == pytest.approx([math.sqrt(2), math.sqrt(2)])
    s = waypoint_state(points, 2.0, False, 1.0, turn_rate=1.0)
    assert s.position.tolist() == [12.0, 10.0] and s.yaw_rate == 0.0  # before the arc
    s = waypoint_state(points, 2.0, False, 10.0)  # stopped at the end, facing +y
    assert s.position.tolist() == [14.0, 13.0] and s.velocity.tolist() == [0.0, 0.0]
    assert s.heading == pytest.approx(math.pi / 2)
    # looped: 4 + 3 + 5 = 12 m round; 13 m is 1 m into the first segment again
    s = waypoint_state(points, 2.0, True, 6.5)
    assert s.position == pytest.approx([11.0, 10.0])
    s = waypoint_state(points, 2.0, True, 5.0)  # 10 m: 3 m down the closing diagonal
    assert s.position == pytest.approx([14.0 - 0.8 * 3, 13.0 - 0.6 * 3])
    assert s.velocity == pytest.approx([-1.6, -1.2])


def test_motion_follows_the_waypoints_step_by_step(paper):
    scene = _with_path(paper, waypoints=((14.0, 10.0), (14.0, 13.0)), speed=2.0,
                       turn_rate_max=1e9)  # corners not rounded
    m = SubjectMotion(scene)
    m.reset()
    positions = [m.advance(0.5).position for _ in range(8)]
    assert np.array(positions) == pytest.approx(np.array(
        [[11, 10], [12, 10], [13, 10], [14, 10], [14, 11], [14, 12], [14, 13], [14, 13]]),
        abs=1e-6)


def test_random_walk_is_deterministic_under_its_seed_and_keeps_clear(paper):
    scene = _with_path(paper, kind="walk", speed=3.0, seed=4, turn_rate_max=0.6, margin=1.0)

    def walk(s):
        m = SubjectMotion(s)
        m.reset()
        states = [m.advance(0.4) for _ in range(400)]
        return np.array([st.position for st in states]), np.array([st.heading for st in states])

    (a, heading), (b, _) = walk(scene), walk(scene)
    assert np.array_equal(a, b)
    other, _ = walk(_with_path(paper, kind="walk", speed=3.0, seed=5, turn_rate_max=0.6))
    assert not np.allclose(a, other)
    assert subject_clearance(scene, a).min() >= 1.0  # never nearer a box or the edge
    steps = np.linalg.norm(np.diff(a, axis=0), axis=1)
    assert steps.max() <= 3.0 * 0.4 + 1e-9  # bounded speed
    turns = np.abs(np.remainder(np.diff(heading) + math.pi, math.tau) - math.pi)
    assert turns.max() <= 0.6 * 0.4 + 1e-9  # bounded turn rate, also turning away
    assert (steps < 1e-9).sum() < 40  # it walks, mostly (it waits turning in a corner)
    assert np.ptp(a, axis=0).min() > 10.0  # and goes places


def test_a_waypoint_path_through_a_box_is_refused_at_load(paper):
    box = paper.boxes[1]  # (17.2, 10) 0.7 m half
    with pytest.raises(SceneError, match=r"subject.path.waypoints: must keep "
                                         r"subject.path.margin = 1 m from the boxes"):
        _check(_with_path(paper, waypoints=((box.center[0] + 3.0, 10.0),)))
    _check(_with_path(paper, waypoints=((10.0, 16.0),)))  # clear
    with pytest.raises(SceneError, match=r"subject\.path\.kind"):
        _check(_with_path(paper, kind="fly", waypoints=((10.0, 16.0),)))
    with pytest.raises(SceneError, match=r"subject\.path\.waypoints: must name at least one"):
        _check(_with_path(paper))


def _check(scene):
    from orbit_sim.scene import validate

    validate(scene)


def test_subject_path_round_trips_through_the_scene_file(paper):
    scene = _with_path(paper, waypoints=((10.0, 16.0), (4.0, 12.0)), loop=True)
    back = scene_from_dict(tomllib.loads(scene_to_toml(scene)))
    assert back.subject == scene.subject
    plain = {k: v for k, v in scene.to_dict().items() if k != "calibration"}
    assert scene_from_dict(plain).subject == scene.subject
    assert "[subject.path]" in scene_to_toml(scene)


# --- the references, against hand-computed points ----------------------------------------------

def test_orbit_follows_a_moving_subject():
    ref = OrbitReference(np.array([10.0, 10.0]), 6.0, 2.5, 0.5, 0.0)
    moving = SubjectState(np.array([12.0, 10.0]), np.array([1.0, 0.0]), 0.0)
    assert ref.position(0.0, moving) == pytest.approx([18.0, 10.0, 2.5])
    assert ref.position(math.pi, moving) == pytest.approx([12.0, 16.0, 2.5])  # quarter turn
    assert ref.position(math.pi) == pytest.approx([10.0, 16.0, 2.5])  # the start's centre
    # the horizon: the subject predicted 1 m/s on, the circle on by omega dt
    samples = ref.samples(0.0, moving, 1.0, 3)
    for k in range(3):
        assert samples[k] == pytest.approx([12.0 + k + 6 * math.cos(0.5 * k),
                                            10.0 + 6 * math.sin(0.5 * k), 2.5])


def test_orbit_samples_of_a_still_subject_are_the_papers_circle_bit_for_bit():
    """What keeps a still subject's rewards and trajectories identical to before the shots."""
    ref = OrbitReference(np.array([10.0, 10.0]), 6.0, 2.5, -1.0 / 3.0, 2.1)
    t = 7.6
    assert np.array_equal(ref.samples(t, still((10.0, 10.0)), 0.4, 11),
                          ref.position(t + 0.4 * np.arange(11)))


def test_chase_point_and_approach_by_hand(paper):
    cmd = ShotCommand(5.0, 2.5, 2.0, "chase", (("angle_deg", 90.0),))
    subject = SubjectState(np.array([10.0, 10.0]), np.array([0.0, 1.5]), math.pi / 2)
    ref = get_shot("chase").reference(cmd, paper, np.array([10.0, 10.0, 2.5]), subject)
    assert isinstance(ref, ChaseReference)
    # heading +y turned 90 deg ccw: -x; behind that is +x, 5 m
    assert ref.goal(subject) == pytest.approx([15.0, 10.0, 2.5])
    assert ref.position(0.0, subject) == pytest.approx([10.0, 10.0, 2.5])  # starts at the UAV
    assert ref.position(1.0, subject) == pytest.approx([12.0, 10.0, 2.5])  # 2 m/s closer
    assert ref.position(5.0, subject) == pytest.approx([15.0, 10.0, 2.5])  # on it
    straight = get_shot("chase").reference(ShotCommand(5.0, 2.5, 2.0, "chase"), paper,
                                           np.zeros(3), subject)
    assert straight.goal(subject) == pytest.approx([10.0, 5.0, 2.5])
    assert straight.yaw(10.0, subject) == pytest.approx(math.pi / 2)  # camera on the subject


def test_flyby_pass_by_hand(paper):
    cmd = ShotCommand(4.0, 3.0, 2.0, "flyby", (("end", 6.0), ("start", -6.0)))
    subject = SubjectState(np.array([10.0, 10.0]), np.array([1.0, 0.0]), 0.0)
    ref = get_shot("flyby").reference(cmd, paper, np.zeros(3), subject)
    assert isinstance(ref, FlybyReference)
    assert ref.position(0.0, subject) == pytest.approx([4.0, 6.0, 3.0])  # behind, on its right
    assert ref.position(3.0, subject) == pytest.approx([10.0, 6.0, 3.0])  # abeam
    later = subject.predict(4.0)
    assert ref.position(4.0, later) == pytest.approx([16.0, 6.0, 3.0])
    assert ref.position(100.0, subject) == pytest.approx([16.0, 6.0, 3.0])  # held at the end
    left = get_shot("flyby").reference(dataclasses.replace(cmd, radius=-4.0), paper,
                                       np.zeros(3), subject)
    assert left.position(3.0, subject) == pytest.approx([10.0, 14.0, 3.0])


def test_shot_commands_validate_against_the_scene(paper):
    walking = _with_path(paper, waypoints=((10.0, 16.0),), speed=1.5)
    with pytest.raises(SceneError, match=r"orbit\.speed: the orbit's plus the subject's"):
        walking.with_shot(speed=2.0)  # 3.5 m/s of ground speed, limit 3
    assert walking.with_shot(speed=1.5).orbit.speed == 1.5
    with pytest.raises(SceneError, match=r"orbit\.radius: the chase distance"):
        paper.with_shot(radius=0.5, shot="chase")
    with pytest.raises(SceneError, match=r"orbit\.angle_deg"):
        paper.with_shot(radius=5.0, shot="chase", params=(("angle_deg", 200.0),))
    with pytest.raises(SceneError, match=r"orbit\.end: must differ from start"):
        paper.with_shot(radius=4.0, shot="flyby", params=(("start", 3.0), ("end", 3.0)))
    with pytest.raises(SceneError, match=r"orbit\.shot: .*unknown"):
        paper.with_shot(shot="reveal")
    with pytest.raises(SceneError, match=r"orbit\.params: the Orbit takes none"):
        paper.with_shot(params=(("angle_deg", 1.0),))


def test_the_shot_command_stays_an_orbit_and_carries_other_shots():
    orbit = ShotCommand(-6.0, 2.5, 2.0)
    assert orbit == ShotCommand(-6.0, 2.5, 2.0, "orbit", ())
    msg = codecs.encode_shot_command(orbit)
    assert [kv.key for kv in msg.status[0].values] == ["shot", "radius", "altitude", "speed"]
    assert codecs.decode_shot_command(msg) == orbit
    chase = ShotCommand(5.0, 2.5, 2.0, "chase", (("angle_deg", 30.0),))
    assert codecs.decode_shot_command(codecs.encode_shot_command(chase)) == chase
    assert chase.param("angle_deg") == 30.0
    assert ShotCommand(5.0, 2.5, 2.0, "chase", (("angle_deg", 0.0),)).params == ()  # default
    assert ShotCommand(4.0, 2.5, 2.0, "flyby").param("start") == -10.0
    with pytest.raises(ValueError, match="params: chase takes"):
        ShotCommand(5.0, 2.5, 2.0, "chase", (("start", 1.0),))
    with pytest.raises(ValueError, match="angle_deg: must be finite"):
        ShotCommand(5.0, 2.5, 2.0, "chase", (("angle_deg", math.inf),))


# --- the MPC predicting a moving subject -------------------------------------------------------

def test_mpc_keeps_clear_of_a_sphere_coming_at_it_over_its_horizon():
    mpc = OrbitMPC(MPCConfig(n_spheres=1))
    sphere = np.array([[6.0, 0.0, 2.0, 1.5]])
    velocity = np.array([[-2.0, 0.0, 0.0]])
    mpc.set_spheres(sphere, velocity)
    ref = np.tile([0.0, 0.0, 2.0], (10, 1))  # hold still where it is
    result = mpc.solve(np.array([0.0, 0.0, 2.0]), np.zeros(3), ref)
    assert result.success
    q = np.array([0.0, 0.0, 2.0]) + 0.4 * np.cumsum(result.plan, axis=0)
    centres = sphere[0, :3] + 0.4 * np.arange(1, 11)[:, None] * velocity[0]
    assert np.linalg.norm(q - centres, axis=1).min() >= 1.5 - 1e-3  # dodges where it will be
    still_mpc = OrbitMPC(MPCConfig(n_spheres=1))
    still_mpc.set_spheres(sphere)
    assert np.abs(still_mpc.solve(np.array([0.0, 0.0, 2.0]), np.zeros(3), ref).plan).max() \
        < 1e-3  # a still sphere 6 m off: nothing to dodge
    with pytest.raises(ValueError, match="sphere velocities"):
        mpc.set_spheres(sphere, np.zeros((2, 3)))


def _fly(scene, cmd, start, steps=60):
    env = OrbitEnv(dataclasses.replace(scene, max_steps=steps), random_start=False)
    teacher = MPCTeacher.for_scene(env.scene)
    try:
        result = run_episode(env, teacher, start, options={"shot": cmd})
    finally:
        env.close()
    return result.metrics, teacher.mpc.stats


@pytest.fixture(scope="module")
def walking():
    scene = load_scene("paper")
    return dataclasses.replace(scene, boxes=(Box((3.0, 3.0), (1.0, 1.0, 1.5)),),
                               subject=SubjectConfig(SubjectPath(
                                   waypoints=((10.0, 22.0), (22.0, 22.0)), speed=1.5)))


def test_mpc_chases_a_walking_subject(walking):
    m, stats = _fly(walking, ShotCommand(5.0, 2.5, 2.0, "chase"), (10.0, 4.0))
    assert stats["failures"] == stats["fallbacks"] == 0
    assert m["collisions"] == 0
    assert m["shot_phase_start_step"] is not None
    assert m["tracking_rmse_m"] < 0.5
    assert m["visible_share"] > 0.9


def test_mpc_orbits_a_walking_subject(walking):
    m, stats = _fly(walking, ShotCommand(-6.0, 2.5, 1.5), (4.0, 10.0))
    assert stats["failures"] == stats["fallbacks"] == 0
    assert m["collisions"] == 0
    assert m["radius_rmse_m"] < 0.5
    assert m["tracking_rmse_m"] < 0.5


def test_a_still_subject_is_never_moved(paper):
    env = OrbitEnv(dataclasses.replace(load_scene("paper"), max_steps=3), random_start=False)
    try:
        _, info = env.reset(options={"start": (0.0, 0.0)})
        for _ in range(3):
            _, _, _, _, info = env.step(np.zeros(3))
        gt = info["ground_truth"]
        assert gt.target[:2].tolist() == list(paper.target.position)
        assert gt.target_velocity.tolist() == [0.0, 0.0, 0.0]
        assert not env.subject.moving
    finally:
        env.close()
    assert still((1.0, 2.0)).predict(5.0).position.tolist() == [1.0, 2.0]


# --- the shot suites, the metrics and the mix --------------------------------------------------

def test_shot_suite_files_are_what_the_command_writes(tmp_path):
    from orbit_sim.shot_suite import SHOT_SUITES, shot_suites, write_shot_suites

    write_shot_suites(tmp_path)
    committed = sorted(str(p.relative_to(SHOTS_DIR)) for p in SHOTS_DIR.rglob("*.toml"))
    assert committed == sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*.toml"))
    for name in committed:
        assert (SHOTS_DIR / name).read_text() == (tmp_path / name).read_text(), name
    suites = shot_suites()
    assert tuple(suites) == SHOT_SUITES
    for shot, scenes in suites.items():
        assert {s.orbit.shot for s, _ in scenes.values()} == {shot}
        speeds = {None if s.subject.path is None else s.subject.path.speed
                  for s, _ in scenes.values()}
        assert {None, 1.5, 3.0} <= speeds  # still, walking, running
        assert any(s.boxes and s.subject.path for s, _ in scenes.values())  # boxes between


def test_shot_metrics_by_hand(paper):
    from orbit_sim.ground_truth import GroundTruth
    from orbit_sim.metrics import EpisodeMetrics

    m = EpisodeMetrics(paper.with_shot(radius=5.0, shot="chase"))

    def info(step, tracking, distance):
        gt = GroundTruth(np.array([0.0, 0.0, 2.5]), 0.0, np.zeros(3), np.zeros((0, 4)),
                         np.zeros((10, 3)), step=step, target=np.array([1.0, 2.0, 0.9]),
                         q_d=np.zeros(3))
        return {"ground_truth": gt, "radial_error": distance, "altitude_error": 0.0,
                "tracking_error": tracking, "visible": True, "clearance": 1.0,
                "reward_no_smooth": 1.0, "collision": False,
                "terms": {"orbit": 1.0, "altitude": 0.0, "obstacle": 0.0, "occlusion": 1.0,
                          "smoothness": 1.0}}

    for step, (tracking, distance) in enumerate([(9.0, 9.0), (4.0, 0.5), (0.6, 0.3),
                                                 (0.8, -0.4)]):
        m.add(info(step, tracking, distance))
    s = m.summary()
    assert s["shot_phase_start_step"] == 2  # the first step within 1 m of q_d
    assert s["tracking_rmse_m"] == pytest.approx(math.sqrt((0.36 + 0.64) / 2))
    assert s["distance_rmse_m"] == pytest.approx(math.sqrt((0.09 + 0.16) / 2))
    assert m.subject[0].tolist() == [1.0, 2.0]


def test_the_mix_draws_every_shot_with_its_example(paper):
    from orbit_sim.shots import SHOTS
    from orbit_sim.shots.base import ShotMix

    mix = ShotMix(paper)
    rng = np.random.default_rng(0)
    drawn = {mix(rng).orbit.shot for _ in range(30)}
    assert drawn == set(SHOTS)


def test_orbit_eval_takes_the_shot_type_and_its_parameters():
    from orbit_cli.main import build_parser, shot_overrides

    args = build_parser().parse_args(["eval", "--shot", "flyby", "--radius", "4",
                                      "--shot-param", "start=-6", "--shot-param", "end=6"])
    assert shot_overrides(args) == {"radius": 4.0, "altitude": None, "speed": None,
                                    "direction": None, "shot": "flyby",
                                    "params": (("start", -6.0), ("end", 6.0))}
    scene = load_scene("paper", calibrated=False).with_shot(**shot_overrides(args))
    assert scene.orbit.shot == "flyby" and dict(scene.orbit.params) == {"start": -6.0,
                                                                       "end": 6.0}


def test_box_jitter_never_moves_a_box_onto_the_subjects_path(paper):
    """Jitter of 1.5 m could push the box at (17.2, 10) within the margin of a path ending at
    (14.5, 10): such draws are redrawn, so every reset's moved boxes keep the path clear,
    while the boxes still move, and the subject walks among the boxes as they stand."""
    from orbit_sim.scene import with_box_offsets
    from orbit_sim.subject import path_samples

    scene = dataclasses.replace(_with_path(paper, waypoints=((14.5, 10.0),)), jitter=1.5,
                                calibration=None)
    env = OrbitEnv(scene)
    path = scene.subject.path
    line = path_samples(np.array([scene.target.position, *path.waypoints]), path.loop,
                        path.speed / path.turn_rate_max, 0.05)
    centers = np.array([b.center for b in scene.boxes])
    moved = []
    for seed in range(30):
        env.reset(seed=seed)
        offsets = (env.obstacles.lo + env.obstacles.hi)[:, :2] / 2 - centers
        assert subject_clearance(with_box_offsets(scene, offsets), line).min() >= path.margin
        np.testing.assert_allclose([b.center for b in env.subject.scene.boxes],
                                   centers + offsets)
        moved.append(offsets[1, 0])
    env.close()
    assert min(moved) < -0.2 and np.ptp(moved) > 1.0  # jittered, just not onto the path
    left = np.zeros_like(centers)
    left[1, 0] = -1.5
    assert subject_clearance(with_box_offsets(scene, left), line).min() < path.margin

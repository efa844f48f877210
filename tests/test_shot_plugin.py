"""The plug-in boundary of the shots: a new shot type defined in this file alone, flown by the
env and the MPC teacher, commanded and validated like the built-in ones, with no edit
elsewhere."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from orbit_mpc.teacher import MPCTeacher
from orbit_msgs_py import codecs
from orbit_policy.shot import SHOT_PARAMS, ShotCommand
from orbit_sim.env import OrbitEnv
from orbit_sim.rollout import run_episode
from orbit_sim.scene import RewardConfig, SceneConfig, SceneError, load_scene
from orbit_sim.shots import SHOTS, ShotReference, register
from orbit_sim.shots.base import band_problem, squared_error_reward
from orbit_sim.subject import SubjectState


@dataclass(frozen=True)
class DronieReference(ShotReference):
    """Away from the subject along the start's bearing, climbing."""

    bearing: float
    distance: float
    altitude: float
    speed: float
    climb: float
    top: float

    def position(self, t: float, subject: SubjectState) -> np.ndarray:
        d = self.distance + self.speed * t
        z = min(self.altitude + self.climb * t, self.top)
        return np.array([subject.position[0] + d * math.cos(self.bearing),
                         subject.position[1] + d * math.sin(self.bearing), z])


class Dronie:
    """radius = start distance, altitude = start height, speed = recede speed; ``climb``."""

    name: ClassVar[str] = "dronie"
    params: ClassVar[dict[str, float]] = {"climb": 0.3}

    def problem(self, cmd: ShotCommand, scene: SceneConfig) -> str | None:
        if cmd.radius <= 0:
            return f"radius: the start distance must be > 0, got {cmd.radius:g}"
        return band_problem(cmd, scene)

    def reference(self, cmd: ShotCommand, scene: SceneConfig, start: np.ndarray,
                  subject: SubjectState) -> DronieReference:
        p = subject.position
        bearing = math.atan2(start[1] - p[1], start[0] - p[0])
        return DronieReference(bearing, cmd.radius, cmd.altitude, cmd.speed,
                               cmd.param("climb"), scene.reward.z_max - 0.3)

    def tracking_reward(self, q: np.ndarray, q_d: np.ndarray, cfg: RewardConfig) -> float:
        return squared_error_reward(q, q_d, cfg)

    def example(self, scene: SceneConfig) -> ShotCommand:
        return ShotCommand(6.0, scene.orbit.altitude, 0.8, self.name)


@pytest.fixture(scope="module")
def dronie():
    shot = register(Dronie())
    yield shot
    del SHOTS["dronie"], SHOT_PARAMS["dronie"]


def test_a_shot_defined_here_is_flown_by_the_env_and_the_mpc(dronie):
    scene = dataclasses.replace(load_scene("paper"), max_steps=30, boxes=())
    cmd = ShotCommand(6.0, 2.0, 0.8, "dronie", (("climb", 0.2),))
    env = OrbitEnv(scene, random_start=False)
    teacher = MPCTeacher.for_scene(env.scene)
    try:
        result = run_episode(env, teacher, (4.0, 10.0), options={"shot": cmd})
        assert env.scene.orbit.shot == "dronie"
        gt_q_d = env.reference.position(0.0, env.subject.state)
    finally:
        env.close()
    m = result.metrics
    assert gt_q_d == pytest.approx([4.0, 10.0, 2.0])  # 6 m west of the subject at 2 m
    assert teacher.mpc.stats["failures"] == teacher.mpc.stats["fallbacks"] == 0
    assert m["collisions"] == 0
    assert m["tracking_rmse_m"] < 0.3
    end = result.positions[-1]
    assert end[0] < 4.0 - 0.8 * 30 * 0.4 + 1.0 and end[2] > 3.5  # it receded and climbed


def test_the_new_shot_is_commanded_and_validated_like_the_others(dronie):
    cmd = ShotCommand(6.0, 2.0, 0.8, "dronie", (("climb", 0.2),))
    assert codecs.decode_shot_command(codecs.encode_shot_command(cmd)) == cmd
    paper = load_scene("paper", calibrated=False)
    assert paper.with_shot(radius=6.0, shot="dronie").orbit.shot == "dronie"
    with pytest.raises(SceneError, match=r"orbit\.radius: the start distance"):
        paper.with_shot(radius=-1.0, shot="dronie")

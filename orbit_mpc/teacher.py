"""The MPC as a controller of OrbitEnv: the full state s_t (GroundTruth) in, a base_link
action out."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from orbit_mpc.config import MPCConfig
from orbit_mpc.frames import world_to_base
from orbit_mpc.solver import MPCResult, OrbitMPC

if TYPE_CHECKING:
    from orbit_sim.ground_truth import GroundTruth
    from orbit_sim.scene import SceneConfig

BAND_MARGIN = 0.1
"""How far inside the reward's altitude band the teacher keeps its altitude (m)."""


def teacher_config(scene: SceneConfig, **overrides: Any) -> MPCConfig:
    """The MPC for a scene: its period, its altitude band, its arena and its velocity limits
    (per world axis; ``MPCTeacher.act`` clips the rotated action to the policy's base_link box,
    which only bites on fast diagonal moves during the approach; bounding the teacher by the
    box's inscribed square instead slows its approach and doubles its radius error)."""
    values: dict[str, Any] = {
        "dt": scene.dt, "z_min": scene.reward.z_min + BAND_MARGIN,
        "z_max": scene.reward.z_max - BAND_MARGIN, "v_max": tuple(scene.velocity_limit),
        "n_spheres": len(scene.boxes) + 1, "arena": tuple(scene.arena), **overrides}
    return MPCConfig(**values)


class MPCTeacher:
    """Semi-expert teacher: solves eqs. 4-6 on the ground-truth state of each step.

    ``act`` returns a_MPC rotated into base_link (the frame the policy acts in) and clipped to
    the policy's per-axis action box, which is what the trainer distils; ``last`` keeps the
    world-frame result and its solve statistics.
    """

    privileged: ClassVar[bool] = True
    """Acts on the GroundTruth (:class:`orbit_sim.rollout.Teacher`), not on an observation."""

    @classmethod
    def for_scene(cls, scene: SceneConfig, **overrides: Any) -> MPCTeacher:
        """The teacher of OrbitEnv in ``scene`` (see :func:`teacher_config`)."""
        return cls(teacher_config(scene, **overrides), scene.velocity_limit)

    def __init__(self, cfg: MPCConfig | None = None,
                 action_high: tuple[float, float, float] | None = None) -> None:
        self.cfg = cfg or MPCConfig()
        self.action_high = np.asarray(action_high or self.cfg.v_max, float)
        self.mpc = OrbitMPC(self.cfg)
        self.last: MPCResult | None = None
        self._spheres_key: bytes = b""

    def reset(self) -> None:
        """Drop the warm start (new episode)."""
        self.mpc.reset()
        self.last = None

    def solve(self, gt: GroundTruth) -> MPCResult:
        """Solve for the state of one step (``info["ground_truth"]`` of OrbitEnv)."""
        spheres = np.asarray(gt.spheres, float)
        velocity = None if gt.sphere_velocity is None else np.asarray(gt.sphere_velocity, float)
        key = spheres.tobytes() + (b"" if velocity is None else velocity.tobytes())
        if key != self._spheres_key:
            self.mpc.set_spheres(spheres, velocity)
            self._spheres_key = key
        self.last = self.mpc.solve(np.asarray(gt.q, float), np.asarray(gt.a_prev, float),
                                   np.asarray(gt.q_ref, float)[: self.cfg.horizon])
        return self.last

    def act(self, gt: GroundTruth) -> np.ndarray:
        """a_MPC in base_link for the step ``gt``."""
        result = self.solve(gt)
        a = world_to_base(result.action, float(gt.yaw))
        return np.clip(a, -self.action_high, self.action_high)

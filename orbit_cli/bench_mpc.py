"""``orbit bench mpc``: the teacher's closed loop in a scene, fatrop against IPOPT."""

from __future__ import annotations

from typing import Any

import numpy as np

from orbit_mpc.bench import bench_mpc
from orbit_mpc.teacher import teacher_config
from orbit_sim.scene import load_scene
from orbit_sim.shots.orbit import OrbitReference


def bench_mpc_scene(scene_name: str = "paper", steps: int = 300) -> dict[str, Any]:
    """``steps`` closed-loop solves from the scene's first start, with the scene's spheres,
    reference and the teacher's configuration, on the single-integrator plant (eq. 3)."""
    scene = load_scene(scene_name)
    q0 = np.array([*scene.starts[0], scene.start_altitude])
    ref = OrbitReference.from_spec(scene.orbit, scene.orbit_center, q0)
    result = bench_mpc(steps, spheres=scene.spheres(), reference=ref.position, q0=q0,
                       cfg=teacher_config(scene))
    return {"scene": scene.name, **result}

"""results/general/blind_spot.md: was the box a policy hit, or passed close, in its camera view?

    PYTHONPATH=$PWD python results/general/blind_spot.py --checkpoint PATH [--label NAME]

Flies a policy deterministically on every episode of the dev-suite scenes with boxes (the
episodes and seeds of ``orbit eval --suite``) and, at every step, renders the segmentation of
the image the policy is given to count each box's pixels in it. For each collision it reports
the box hit (or the subject, or the ground), how many steps before the contact the box was
last in the image, and the box's bearing from the camera axis at contact; over every step the
policy acts on within 0.5 m of a box, the share of them whose box is in its image. A policy
that sees only its camera (no LiDAR, no map) can avoid only what it has seen; the camera looks
at the subject, so a box beside or behind the orbit circle is out of view as the drone passes
it.
"""

from __future__ import annotations

import argparse
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orbit_cli.suite import suite_scenes
from orbit_policy.controller import load_controller
from orbit_policy.observation import Observation
from orbit_sim.env import OrbitEnv
from orbit_sim.rollout import Controller, run_episode

NEAR_M = 0.5
"""A step passes close to a box when its clearance to it is below this (m)."""


@dataclass
class Watched:
    """A controller whose every step records the drone's pose, its clearance to each box and
    each box's pixel count in the image it acts on."""

    inner: Controller
    env: OrbitEnv
    clearance: list[np.ndarray] = field(default_factory=list)
    pixels: list[np.ndarray] = field(default_factory=list)
    bearing: list[np.ndarray] = field(default_factory=list)
    other: list[dict[str, float]] = field(default_factory=list)
    """Clearance to the solids that are not boxes: the subject and the ground (m)."""

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.inner.inputs

    def reset(self) -> None:
        self.inner.reset()
        self.clearance, self.pixels, self.bearing, self.other = [], [], [], []

    def act(self, obs: Observation) -> np.ndarray:
        self.record()
        return self.inner.act(obs)

    def record(self) -> None:
        env, boxes = self.env, self.env.obstacles
        q = env.q
        gap = np.maximum(np.maximum(boxes.lo - q, q - boxes.hi), 0.0)
        self.clearance.append(np.linalg.norm(gap, axis=1) - env.scene.uav_radius)
        radial = max(np.linalg.norm(q[:2] - boxes.target_xy) - boxes.target_radius, 0.0)
        self.other.append({
            "subject": math.hypot(radial, max(q[2] - boxes.target_height, 0.0))
            - env.scene.uav_radius,
            "ground": q[2] - env.scene.uav_radius})
        _, seg = env.world.render(q, env.yaw)
        self.pixels.append(np.array([(seg == b).sum() for b in env.world.box_ids]))
        centre = 0.5 * (boxes.lo + boxes.hi)
        heading = np.arctan2(centre[:, 1] - q[1], centre[:, 0] - q[0]) - env.yaw
        self.bearing.append(np.degrees(np.angle(np.exp(1j * heading))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--label", default=None, help="name of the policy in the report")
    parser.add_argument("--suite", default="orbit_sim/scenes/suite")
    parser.add_argument("--out", default="results/general/blind_spot.md")
    args = parser.parse_args()
    t0 = time.perf_counter()
    rows, near_seen, near_total = [], 0, 0
    episodes = 0
    for scene in suite_scenes(Path(args.suite)):
        if not scene.boxes:
            continue
        env = OrbitEnv(scene)
        watched = Watched(load_controller(args.checkpoint), env)
        for j, start in enumerate(scene.starts):
            m = run_episode(env, watched, tuple(start), seed=j).metrics
            acted = len(watched.pixels)  # the steps the policy acted on
            watched.record()  # the pose of the last step, the contact's when it collided
            episodes += 1
            clearance, pixels = np.array(watched.clearance), np.array(watched.pixels)
            near = clearance[:acted] < NEAR_M
            near_total += int(near.sum())
            near_seen += int((near & (pixels[:acted] > 0)).sum())
            if not m["collisions"]:
                continue
            box = int(np.argmin(clearance[-1]))
            hit = min(watched.other[-1], key=watched.other[-1].get)
            if watched.other[-1][hit] < clearance[-1][box]:  # not a box
                rows.append(f"| {scene.name} | {start[0]:g}, {start[1]:g} | {acted} | {hit} "
                            "| – | – |")
                continue
            seen = np.flatnonzero(pixels[:, box] > 0)
            last = len(pixels) - 1
            since = "never" if not len(seen) else f"{last - seen[-1]} steps"
            rows.append(f"| {scene.name} | {start[0]:g}, {start[1]:g} | {last} | {box} | "
                        f"{since} | {watched.bearing[-1][box]:+.0f}° |")
        env.close()
    wall = time.perf_counter() - t0
    fov = suite_scenes(Path(args.suite))[0].camera.fov_deg
    share = near_seen / near_total if near_total else math.nan
    label = args.label or args.checkpoint
    lines = [
        "# Were the boxes a policy hits in its view?", "",
        f"`PYTHONPATH=$PWD python results/general/blind_spot.py --checkpoint {args.checkpoint}"
        + (f' --label "{args.label}"' if args.label else "") + f" --out {args.out}`"
        f" on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} ({platform.platform()}, "
        f"{wall / 60:.1f} min). Policy: {label}, deterministic, no safety filter, on the "
        f"{episodes} episodes of the scenes with boxes in {args.suite}. The camera's horizontal "
        f"field of view is {fov:g}°: a box more than {fov / 2:g}° off the camera axis (which "
        "the yaw tracker keeps on the subject) is out of the image.", "",
        "| scene | start | contact step | box | last in the image | bearing at contact |",
        "|---|---|---|---|---|---|", *rows, "",
        f"Collisions: {len(rows)}. (Step, box) pairs closer than {NEAR_M} m: {near_total}, "
        f"of which {near_seen} ({100 * share:.0f} %) had the box in the image.", ""]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

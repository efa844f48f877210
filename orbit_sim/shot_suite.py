"""The shot suites: the scenes of ``orbit_sim/scenes/shots/<shot>/``, as code that writes them.

``orbit scenes shot-suites --out orbit_sim/scenes/shots`` regenerates the committed files from
here (a test checks that they agree). Every shot (Orbit, Chase, Fly-by) is flown around the
same subjects: standing still, in the open and among the paper's boxes; walking a looped 12 m
square at 1.5 m/s, in the open and around boxes that come between; running it at 3 m/s; and
on a seeded random walk at 1.5 m/s that keeps 7 m from the arena's edges. The running scenes
raise the velocity limit to 6 m/s per axis: no shot keeps up with a 3 m/s runner at the paper's
3 m/s. Each scene's ``starts`` are its episodes, placed where the shot begins.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from orbit_policy.shot import ShotCommand
from orbit_sim.dev_suite import ring, write_dev_suite
from orbit_sim.scene import Box, SceneConfig, SubjectConfig, SubjectPath, load_scene, validate

SHOT_SUITES = ("orbit", "chase", "flyby")
"""The shots with a suite (one folder each)."""
LOOP_START = (10.0, 4.0)
"""Where the walking and running subjects start: the middle of the loop's first side."""
LOOP = ((16.0, 4.0), (16.0, 16.0), (4.0, 16.0), (4.0, 4.0))
"""The walking and running loop, a 12 m square 12 m inside the arena's edges, its corners
rounded at the subject's turn rate."""
LOOP_BOXES = (Box((10.0, 10.0), (1.5, 1.5, 1.5)), Box((10.0, -1.5), (1.0, 0.8, 2.0)),
              Box((21.5, 10.0), (0.8, 1.2, 1.8)))
"""Boxes inside the loop (between the subject and an orbiting camera) and outside it."""
RUN_START = (10.0, 0.0)
"""Where the running subject starts: the middle of the running loop's first side."""
RUN_LOOP = ((20.0, 0.0), (20.0, 20.0), (0.0, 20.0), (0.0, 0.0))
"""The running loop: a 20 m square 8 m inside the arena's edges."""
FAST = (6.0, 6.0, 1.5)
"""The running scenes' velocity limit (m/s per axis)."""


def _subject(scene: SceneConfig, **path: object) -> SceneConfig:
    return dataclasses.replace(scene, subject=SubjectConfig(SubjectPath(**path)))


def subjects() -> dict[str, tuple[SceneConfig, str]]:
    """Stem -> (the scene without its shot, what its subject does)."""
    paper = dataclasses.replace(load_scene("paper"), calibration=None)
    open_field = dataclasses.replace(paper, boxes=())
    at_loop = dataclasses.replace(open_field, target=dataclasses.replace(
        paper.target, position=LOOP_START))
    walking = _subject(at_loop, waypoints=LOOP, speed=1.5, loop=True, turn_rate_max=0.4)
    return {
        "still": (open_field, "a subject standing still at (10, 10), no boxes"),
        "still_boxes": (paper, "a subject standing still among the paper's six boxes"),
        "walking": (walking, "walking a looped 12 m square at 1.5 m/s, turning at 0.4 rad/s"),
        "walking_boxes": (dataclasses.replace(walking, boxes=LOOP_BOXES),
                          "walking the square at 1.5 m/s around a box that comes between "
                          "(and two outside it)"),
        "running": (dataclasses.replace(
            _subject(open_field, waypoints=RUN_LOOP, speed=3.0, loop=True, turn_rate_max=0.4),
            target=dataclasses.replace(paper.target, position=RUN_START), velocity_limit=FAST),
            "running a looped 20 m square at 3 m/s, turning at 0.4 rad/s (velocity limit "
            "6 m/s)"),
        "turning": (_subject(open_field, kind="walk", speed=1.5, seed=3, turn_rate_max=0.4,
                             margin=7.0),
                    "a seeded random walk at 1.5 m/s turning up to 0.4 rad/s, 7 m from "
                    "the edges"),
    }


def _command(shot: str, scene: SceneConfig) -> ShotCommand:
    """The shot each subject is filmed with: the paper's Orbit (1.5 m/s around a walker, as
    its speed adds to the subject's), a 5 m Chase, a 4 m Fly-by at 2 m/s relative (1.5 m/s
    beside a walker)."""
    path = scene.subject.path
    walking = path is not None and path.speed == 1.5
    if shot == "orbit":
        return ShotCommand(-6.0, 2.5, 1.5 if walking else 2.0)
    if shot == "chase":
        return ShotCommand(5.0, 2.5, 2.0, "chase")
    running = path is not None and path.speed == 3.0
    return ShotCommand(4.0, 2.5, 1.5 if walking else 2.0, "flyby",
                       (("end", 6.0),) if running else ())


def _starts(shot: str, scene: SceneConfig) -> tuple[tuple[float, float], ...]:
    """Two starts where the shot begins: on the Orbit's start circle, 6 m behind the subject
    for the Chase, near the pass's start for the Fly-by (all on one circle, as a scene's
    starts must be)."""
    c = scene.target.position
    path = scene.subject.path
    heading = 0.0
    if path is not None:
        heading = path.heading_deg if path.kind == "walk" else math.degrees(
            math.atan2(path.waypoints[0][1] - c[1], path.waypoints[0][0] - c[0]))
    if shot == "orbit":
        return ring(c, 8.0, (heading + 180.0, heading + 250.0))
    if shot == "chase":
        return ring(c, 6.0, (heading + 180.0, heading + 160.0))
    behind = math.degrees(math.atan2(-4.0, -10.0))  # (-10, -4) in the subject's frame
    return ring(c, math.hypot(10.0, 4.0), (heading + behind, heading + behind + 12.0))


def shot_suites() -> dict[str, dict[str, tuple[SceneConfig, str]]]:
    """Shot -> stem -> (scene, what it tests), every scene validated."""
    out: dict[str, dict[str, tuple[SceneConfig, str]]] = {}
    for shot in SHOT_SUITES:
        suite = {}
        for stem, (base, what) in subjects().items():
            cmd = _command(shot, base)
            scene = dataclasses.replace(
                base, name=stem, starts=_starts(shot, base),
                orbit=dataclasses.replace(base.orbit, radius=cmd.radius, altitude=cmd.altitude,
                                          speed=cmd.speed, shot=cmd.shot, params=cmd.params))
            validate(scene)
            suite[stem] = (scene, f"{shot}: {what}")
        out[shot] = suite
    return out


def write_shot_suites(folder: Path) -> list[Path]:
    """Write every shot suite into ``folder/<shot>/``; returns the paths."""
    writer = "`orbit scenes shot-suites` (orbit_sim/shot_suite.py)"
    return [p for shot, suite in shot_suites().items()
            for p in write_dev_suite(folder / shot, suite, writer)]

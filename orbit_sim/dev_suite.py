"""The dev suite: the scenes of ``orbit_sim/scenes/suite/``, as code that writes their files.

``orbit scenes suite --out orbit_sim/scenes/suite`` regenerates the committed files from here
(a test checks that they agree). Each scene's ``starts`` are its episodes. Kinds covered: the
paper scene itself, a box-free scene with 14 m starts, a clockwise shot, radius 4 m and
radius 10 m, a subject away from the arena centre, jittered boxes (the jitter is drawn from
each episode's fixed seed), boxes between the starts and the subject on long approaches, and
three draws of :func:`orbit_sim.generator.generate_scene` with fixed seeds.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from orbit_sim.generator import generate_scene
from orbit_sim.scene import Box, SceneConfig, load_scene, scene_to_toml, validate

GENERATED_SEEDS = (5, 11, 14)
"""Seeds of the generator's scenes in the suite."""


def ring(center: tuple[float, float], radius: float, bearings_deg: tuple[float, ...],
          ) -> tuple[tuple[float, float], ...]:
    """Starts on one circle around ``center`` at the given bearings (deg, from +x)."""
    return tuple((round(center[0] + radius * math.cos(math.radians(b)), 4) + 0.0,
                  round(center[1] + radius * math.sin(math.radians(b)), 4) + 0.0)
                 for b in bearings_deg)


def _shot(scene: SceneConfig, **fields: float) -> SceneConfig:
    return dataclasses.replace(scene, orbit=dataclasses.replace(scene.orbit, **fields))


def dev_suite() -> dict[str, tuple[SceneConfig, str]]:
    """File stem -> (scene, what it tests), every scene validated."""
    paper = dataclasses.replace(load_scene("paper"), calibration=None)
    c = paper.target.position
    r14 = math.hypot(10.0, 10.0)
    far = (4.0, 22.0)
    scenes = {
        "paper": (dataclasses.replace(
            paper, starts=((0.0, 0.0), (0.0, 20.0), (20.0, 0.0), (10.0 - r14, 10.0))),
            "the paper scene: its two evaluation starts and two more on its start circle"),
        "open14": (dataclasses.replace(
            paper, boxes=(), starts=ring(c, 14.0, (0, 90, 180, 270))),
            "no boxes, 14 m starts at four bearings (the default policy's ground descent)"),
        "clockwise": (dataclasses.replace(
            _shot(paper, radius=6.0), starts=((0.0, 0.0), (0.0, 20.0), (20.0, 0.0))),
            "the paper scene with a clockwise shot (radius +6 m)"),
        "radius4": (dataclasses.replace(
            _shot(paper, radius=-4.0, altitude=3.0, speed=1.8), boxes=paper.boxes[:2],
            starts=ring(c, 12.0, (45, 160, 280))),
            "a tight counter-clockwise orbit, 4 m at 3 m altitude"),
        "radius10": (dataclasses.replace(
            _shot(paper, radius=10.0, altitude=2.0, speed=3.0),
            boxes=(Box((2.0, 24.0), (1.0, 1.0, 2.0)), Box((23.0, 1.0), (1.2, 0.8, 1.8))),
            starts=ring(c, 15.0, (30, 135, 250))),
            "a wide clockwise orbit, 10 m at 2 m altitude and 3 m/s"),
        "offcentre": (dataclasses.replace(
            _shot(paper, radius=-5.0, altitude=2.8, speed=2.0),
            target=dataclasses.replace(paper.target, position=far),
            boxes=(Box((13.0, 14.5), (1.0, 1.0, 2.0)), Box((4.0, 14.5), (0.8, 0.8, 1.5))),
            starts=ring(far, 12.0, (-20, -60, -90))),
            "the subject near the arena's corner (4, 22), orbit 5 m"),
        "jitter": (dataclasses.replace(
            paper, jitter=1.0, starts=ring(c, r14, (225, 135, 260, 180))),
            "the paper boxes jittered by up to 1 m (seeds fix the draw per episode)"),
        "approach": (dataclasses.replace(
            paper, starts=ring(c, 17.5, (200, 240, 300)),
            boxes=(Box((-1.0, 6.0), (0.8, 0.8, 2.5)), Box((4.6, -1.2), (1.2, 0.6, 2.0)),
                   Box((15.4, -1.3), (0.7, 1.3, 1.5)))),
            "long approaches (17.5 m) with a box on each line in, well inside the orbit's "
            "clearance"),
    }
    for seed in GENERATED_SEEDS:
        scenes[f"gen{seed}"] = (generate_scene(seed),
                                f"generate_scene({seed}) with the default GeneratorConfig")
    out = {}
    for stem, (scene, what) in scenes.items():
        scene = dataclasses.replace(scene, name=stem, calibration=None)
        validate(scene)
        out[stem] = (scene, what)
    return out


def write_dev_suite(folder: Path, suite: dict[str, tuple[SceneConfig, str]] | None = None,
                    writer: str = "`orbit scenes suite` (orbit_sim/dev_suite.py)",
                    ) -> list[Path]:
    """Write every scene file of ``suite`` (default: the dev suite) into ``folder``; returns
    the paths. ``writer`` names the command in each file's header."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for stem, (scene, what) in (dev_suite() if suite is None else suite).items():
        path = folder / f"{stem}.toml"
        path.write_text(scene_to_toml(
            scene, f"Dev suite: {what}.\nWritten by {writer}; do not edit by hand."))
        paths.append(path)
    return paths

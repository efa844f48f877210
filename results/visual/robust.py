"""results/visual/robust.{json,md}: the committed policies (image-only default, shot lag) and
policies trained for visual robustness under every appearance preset (issue 17's target:
>= 0.9x of its clean reward everywhere, 0 collisions).

    PYTHONPATH=$PWD python results/visual/robust.py --policy "NAME=PATH" [--policy ...]

The paper scene's two starts (seed 0), as in ``baseline.py`` part 1, each policy once with the
colour yaw tracker (the paper scene's) and once with the colour-free appearance tracker (the
onboard one for a subject of any colour): the camera effects reach the tracker too, and under
heavy noise the colour tracker's mask drifts (baseline.md: the MPC itself keeps 0.60x), so the
policy's own robustness is read with the appearance tracker.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from baseline import preset_table, presets

from orbit_sim.appearance import PRESETS
from orbit_sim.scene import load_scene

SHOT_LAG = "orbit_policy/checkpoints/shot_lag.safetensors"


def _policy(text: str) -> tuple[str, str]:
    """``NAME=PATH`` -> (NAME, PATH)."""
    name, sep, path = text.partition("=")
    if not (sep and name and path):
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, path


def main() -> None:
    """Measure and write robust.json and robust.md."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--policy", action="append", required=True, type=_policy,
                    metavar="NAME=PATH", help="a checkpoint and its name in the table")
    ap.add_argument("--out", default="results/visual")
    args = ap.parse_args()
    controllers = {f"{name}, {tracker} tracker": ("policy", ckpt, tracker)
                   for name, ckpt in (("default", None), ("shot_lag", SHOT_LAG), *args.policy)
                   for tracker in ("color", "appearance")}
    t0 = time.perf_counter()
    p = presets(load_scene("paper"), controllers)
    wall = time.perf_counter() - t0
    met = {label: all(r["ratio_to_clean"] >= 0.9 and not r["collisions"]
                      for r in rows.values()) for label, rows in p.items()}
    flags = " ".join(f'--policy "{name}={ckpt}"' for name, ckpt in args.policy)
    lines = [
        "# The policies under every appearance preset, with either camera-yaw tracker", "",
        f"`PYTHONPATH=$PWD python results/visual/robust.py {flags}` on "
        f'{time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())} '
        f"({platform.platform()}, {wall / 60:.1f} min). Paper scene, starts [0, 0] and "
        "[0, 20], seed 0, deterministic, no safety filter; the camera effects apply to the "
        "camera image, which the policy and the yaw tracker both see. Mean reward per step "
        "(both starts) as a ratio to the same policy and tracker's clean reward; collisions "
        "in brackets.", "", *preset_table(p), "",
        "Every preset at >= 0.9x with 0 collisions (issue 17's target): " + ", ".join(
            f"{label} {'met' if ok else 'not met'}" for label, ok in met.items()) + ".", ""]
    out = Path(args.out)
    (out / "robust.json").write_text(json.dumps(
        {"policies": dict(args.policy), "presets": p, "met": met,
         "wall_s": wall, "preset_fields": {k: dict(v) for k, v in PRESETS.items()}},
        indent=2, default=list) + "\n")
    (out / "robust.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

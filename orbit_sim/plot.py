"""Top-down plots of a scene and the trajectories flown in it."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Rectangle

from orbit_sim.scene import SceneConfig


def draw_scene(ax: plt.Axes, scene: SceneConfig, spheres: bool = True) -> None:
    """Boxes, their bounding spheres at orbit altitude, the target, the orbit and the starts."""
    z = scene.orbit.altitude
    for b in scene.boxes:
        ax.add_patch(Rectangle((b.center[0] - b.half_extents[0], b.center[1] - b.half_extents[1]),
                               2 * b.half_extents[0], 2 * b.half_extents[1], color="0.55"))
    if spheres:
        for i, (x, y, zc, r) in enumerate(scene.spheres()):
            rz = np.sqrt(max(r**2 - (z - zc) ** 2, 0.0))
            ax.add_patch(Circle((x, y), rz, fill=False, ls=":", color="0.3",
                                label="MPC bounding spheres at orbit altitude" if i == 0 else None))
    t = scene.target
    ax.add_patch(Circle(t.position, max(t.radius, 0.35), color=t.color, zorder=5, label="target"))
    if scene.orbit.shot == "orbit" and scene.subject.path is None:
        c = scene.orbit_center
        ax.add_patch(Circle(c, abs(scene.orbit.radius), fill=False, ls="--", color="tab:green",
                            label="reference orbit"))
    starts = np.array(scene.starts)
    ax.scatter(starts[:, 0], starts[:, 1], marker="^", color="k", zorder=6, label="starts")
    x0, x1, y0, y1, _ = scene.arena
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def plot_trajectories(scene: SceneConfig, paths: Sequence[tuple[str, np.ndarray]], out: Path,
                      title: str = "", guides: Sequence[tuple[str, np.ndarray]] = ()) -> Path:
    """Save a top-down view with each (label, (N, 2 or 3) positions) path drawn over the
    scene, and each of ``guides`` (the subject's path, a reference) thin and dashed."""
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    draw_scene(ax, scene)
    for label, p in guides:
        p = np.asarray(p)
        ax.plot(p[:, 0], p[:, 1], lw=1.0, ls="--", label=label)
    for label, p in paths:
        p = np.asarray(p)
        ax.plot(p[:, 0], p[:, 1], lw=1.8, label=label)
        ax.plot(p[-1, 0], p[-1, 1], "o", ms=4, color=ax.lines[-1].get_color())
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

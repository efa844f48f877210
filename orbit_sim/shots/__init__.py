"""Shot types as plug-in modules: :mod:`.base` defines the interface and the registry, and
each built-in shot is one module registering itself (:mod:`.orbit`, :mod:`.chase`,
:mod:`.flyby`). See docs/shots.md."""

from orbit_sim.shots import chase, flyby, orbit
from orbit_sim.shots.base import SHOTS, Shot, ShotReference, get_shot, register

__all__ = ["SHOTS", "Shot", "ShotReference", "chase", "flyby", "get_shot", "orbit", "register"]

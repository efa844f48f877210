"""What the drone has onboard: the keys of the policy's observation, declared once.

Onboard code (numpy only: the inference node has no gymnasium). The simulator builds its
``gymnasium.spaces.Dict`` from :data:`OBSERVATION` (:func:`orbit_sim.env.observation_space`),
the nets build one feature extractor per key, the replay buffer stores one array per key, the
export names one input per key and the policy node subscribes to the topics of the keys its
policy declares (``PolicyConfig.inputs``). No key is the subject's position, a map, the LiDAR
or anything of the MPC: those are ground truth (:class:`orbit_sim.ground_truth.GroundTruth`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

Observation = Mapping[str, np.ndarray]
"""One step's observation: key -> array of its spec's shape and dtype."""


@dataclass(frozen=True)
class ObservationSpec:
    """One onboard input of a policy."""

    name: str
    """The key in the observation dict (and the export's input name)."""
    shape: tuple[int, ...]
    """Shape of one step's value (the image's side is the policy's ``image_size``)."""
    dtype: str
    """numpy dtype name."""
    topics: tuple[str, ...]
    """Contract roles (orbit_msgs_py.contract) a node subscribes to for this key."""
    doc: str
    """What the value is, with its units and frame."""


OBSERVATION: dict[str, ObservationSpec] = {s.name: s for s in (
    ObservationSpec("image", (84, 84, 3), "uint8", ("image",),
                    "the camera image, RGB, channels last"),
    ObservationSpec("shot", (3,), "float32", ("shot_command",),
                    "the commanded shot: signed radius (m, > 0 clockwise, PX4), altitude (m), "
                    "tangential speed (m/s)"),
    ObservationSpec("shot_type", (1,), "float32", ("shot_command",),
                    "the commanded shot's type, one-hot over the types the policy declares "
                    "(PolicyConfig.shots), then that type's further parameters in its declared "
                    "order, zero-padded (orbit_policy.shot.shot_type_vector); its length is "
                    "the declaration's (1: the Orbit only)"),
    ObservationSpec("shot_lag", (1,), "float32", ("odom", "step_info"),
                    "onboard estimate of the reference's phase lead (rad, "
                    "orbit_policy.shot.ShotProgress): shot clock and heading"),
    ObservationSpec("altitude", (1,), "float32", ("odom",), "own altitude (m, odom z)"),
    ObservationSpec("velocity", (3,), "float32", ("odom",),
                    "own velocity in base_link (m/s)"),
    ObservationSpec("heading", (2,), "float32", ("odom",),
                    "own heading (the camera's) as (cos yaw, sin yaw)"),
)}
"""Every key an observation may hold, in the canonical order (nets concatenate in it)."""

IMAGE_ONLY = ("image",)
"""The paper's policy: the camera image is the only input."""


def canonical_inputs(keys: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """``keys`` checked (known, no repeats, with the image) and in the canonical order."""
    keys = tuple(keys)
    unknown = [k for k in keys if k not in OBSERVATION]
    if unknown:
        raise ValueError(f"unknown observation keys {unknown}; known: {list(OBSERVATION)}")
    if len(set(keys)) != len(keys):
        raise ValueError(f"observation keys repeat: {list(keys)}")
    if "image" not in keys:
        raise ValueError("the inputs must include 'image' (the conv trunk and recurrent "
                         "layer read it)")
    return tuple(k for k in OBSERVATION if k in keys)


def spec_shape(name: str, image_size: int = 84, shot_type_size: int = 1) -> tuple[int, ...]:
    """The shape of key ``name`` for a policy of ``image_size`` whose shot declaration gives
    ``shot_type`` ``shot_type_size`` values (:func:`orbit_policy.shot.shot_type_size`)."""
    if name == "image":
        return (image_size, image_size, 3)
    return (shot_type_size,) if name == "shot_type" else OBSERVATION[name].shape


def check_observation(obs: Observation, keys: tuple[str, ...], image_size: int = 84,
                      shot_type_size: int = 1) -> dict[str, np.ndarray]:
    """The values of ``keys`` from ``obs``, each checked against its spec (shape, dtype,
    finite); ValueError naming the first key that is missing or wrong."""
    out = {}
    for name in keys:
        if name not in obs:
            raise ValueError(f"the observation has no {name!r} (it has {sorted(obs)})")
        value = np.asarray(obs[name])
        spec, shape = OBSERVATION[name], spec_shape(name, image_size, shot_type_size)
        if value.dtype != np.dtype(spec.dtype) or value.shape != shape:
            raise ValueError(f"observation {name!r} must be {spec.dtype} {shape}, got "
                             f"{value.dtype} {value.shape}")
        if name != "image" and not np.isfinite(value).all():
            raise ValueError(f"observation {name!r} is not finite: {value}")
        out[name] = value
    return out


ODOMETRY_KEYS = ("altitude", "velocity", "heading")
"""The keys :func:`odometry_keys` gives: those read from ``/odom`` alone."""


def odometry_keys(altitude: float, velocity_world: np.ndarray, yaw: float,
                  ) -> dict[str, np.ndarray]:
    """The odometry keys of an observation from the UAV's own state: the world-frame velocity
    (m/s) is rotated into base_link at heading ``yaw`` (rad)."""
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy, vz = np.asarray(velocity_world, float).reshape(3)
    return {"altitude": np.array([altitude], np.float32),
            "velocity": np.array([c * vx + s * vy, -s * vx + c * vy, vz], np.float32),
            "heading": np.array([c, s], np.float32)}


def topics_of(keys: tuple[str, ...]) -> tuple[str, ...]:
    """The contract roles a node needs for ``keys``, each once, in key order."""
    return tuple(dict.fromkeys(t for k in keys for t in OBSERVATION[k].topics))

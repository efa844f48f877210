"""Architecture of the actor and critic networks."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from orbit_policy.observation import IMAGE_ONLY, canonical_inputs, spec_shape
from orbit_policy.shot import ShotDeclaration, shot_declaration, shot_type_size

TRUNKS = ("small", "nature")
RECURRENT = ("none", "gru", "lstm")
MIN_IMAGE_SIZE = 36  # smallest square image both conv trunks map to at least 1x1


@dataclass(frozen=True)
class PolicyConfig:
    """Network architecture shared by the actor, the critic and the checkpoint format."""

    trunk: str = "small"
    """Convolutional trunk: "small" (~100k-parameter actor) or "nature" (Nature-DQN convs)."""

    recurrent: str = "none"
    """Recurrent layer after the trunk: "none", "gru" or "lstm" (paper V, smoother flight)."""

    hidden: int = 256
    """Width of the MLP layers and of the recurrent state."""

    action_high: tuple[float, float, float] = (3.0, 3.0, 1.5)
    """Velocity bound in base_link, m/s (x, y, z); actions lie in [-action_high, action_high]."""

    image_size: int = 84
    """Side of the square RGB observation, pixels."""

    shared_encoder: bool = False
    """Share one conv trunk between actor and critic (trained by the critic only, as in DrQ).
    Default: separate trunks of identical architecture (paper V)."""

    inputs: tuple[str, ...] = IMAGE_ONLY
    """Observation keys the policy takes (:data:`orbit_policy.observation.OBSERVATION`), kept
    in the canonical order; the image is always one. Default: the image only (the paper's).
    Each vector key's features join the (recurrent) image features before both heads."""

    shots: ShotDeclaration = ()
    """The shot types the ``shot_type`` input tells apart, each with its further parameters
    and their defaults in the type's order (a config file: ``{chase: {angle_deg: 0.0},
    orbit: {}}``); it fixes that input's length (:func:`orbit_policy.shot.shot_type_size`).
    Needed with ``shot_type`` among the inputs (``orbit train`` declares every registered
    type when none is given), empty without it."""

    def __post_init__(self) -> None:
        if self.trunk not in TRUNKS:
            raise ValueError(f"trunk must be one of {TRUNKS}, got {self.trunk!r}")
        if self.recurrent not in RECURRENT:
            raise ValueError(f"recurrent must be one of {RECURRENT}, got {self.recurrent!r}")
        if isinstance(self.hidden, bool) or not isinstance(self.hidden, int) or self.hidden < 1:
            raise ValueError(f"hidden must be a positive int, got {self.hidden!r}")
        try:
            high = tuple(float(v) for v in self.action_high)
        except (TypeError, ValueError):
            raise ValueError(f"action_high must be 3 numbers, got {self.action_high!r}") from None
        if len(high) != 3 or not all(math.isfinite(v) and v > 0 for v in high):
            raise ValueError(f"action_high must be 3 finite positive numbers, got {high!r}")
        object.__setattr__(self, "action_high", high)
        if (
            isinstance(self.image_size, bool)
            or not isinstance(self.image_size, int)
            or self.image_size < MIN_IMAGE_SIZE
        ):
            raise ValueError(
                f"image_size must be an int >= {MIN_IMAGE_SIZE}, got {self.image_size!r}"
            )
        if not isinstance(self.shared_encoder, bool):
            raise ValueError(f"shared_encoder must be a bool, got {self.shared_encoder!r}")
        if isinstance(self.inputs, str) or not isinstance(self.inputs, (tuple, list)):
            raise ValueError(f"inputs must be a tuple of observation keys, got {self.inputs!r}")
        object.__setattr__(self, "inputs", canonical_inputs(self.inputs))
        shots = shot_declaration(self.shots)
        if ("shot_type" in self.inputs) != bool(shots):
            raise ValueError("shots declares the types of the shot_type input: declare them "
                             "with it, and only with it")
        object.__setattr__(self, "shots", shots)

    @property
    def shot_type_size(self) -> int:
        """Length of the ``shot_type`` input (0 without it)."""
        return shot_type_size(self.shots) if self.shots else 0

    def input_shape(self, key: str) -> tuple[int, ...]:
        """The shape of one step's value of input ``key``."""
        return spec_shape(key, self.image_size, self.shot_type_size)

    @property
    def vector_inputs(self) -> tuple[str, ...]:
        """The inputs beside the image."""
        return tuple(k for k in self.inputs if k != "image")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (action_high as a list)."""
        d = asdict(self)
        d["action_high"] = list(self.action_high)
        d["inputs"] = list(self.inputs)
        d["shots"] = {name: dict(params) for name, params in self.shots}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PolicyConfig:
        """Inverse of `to_dict`; unknown keys raise ValueError. The ``shot_lag`` flag of files
        written before ``inputs`` existed maps to ``("image", "shot_lag")`` when true."""
        d = dict(d)
        if "shot_lag" in d and "inputs" not in d:
            if not isinstance(d["shot_lag"], bool):
                raise ValueError(f"shot_lag must be a bool, got {d['shot_lag']!r}")
            d["inputs"] = ("image", "shot_lag") if d.pop("shot_lag") else IMAGE_ONLY
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown PolicyConfig fields: {sorted(unknown)}")
        return cls(**d)

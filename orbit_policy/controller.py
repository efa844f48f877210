"""The trained actor as a controller: one observation (the keys its ``PolicyConfig.inputs``
declare, :mod:`orbit_policy.observation`) in, one base_link velocity out.

Onboard code: it imports torch, numpy and orbit_policy only (no simulator, MPC or trainer), so
the inference node and ``orbit eval --controller policy`` run the same code.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from orbit_policy.checkpoint import load_policy
from orbit_policy.config import PolicyConfig
from orbit_policy.nets import Actor, Hidden
from orbit_policy.observation import Observation, check_observation

if TYPE_CHECKING:
    from orbit_policy.export import ArtifactController

DEFAULT_CHECKPOINT = Path(__file__).parent / "checkpoints" / "default.safetensors"
"""The committed policy, used when no checkpoint is named."""


def batch_of(cfg: PolicyConfig, obs: Observation) -> dict[str, np.ndarray]:
    """The declared keys of one observation, checked, as a batch of one (writable and
    contiguous, as ``torch.from_numpy`` wants them); the other keys are not looked at."""
    return {k: np.ascontiguousarray(v[None]) if v.flags.writeable else np.array(v[None])
            for k, v in check_observation(obs, cfg.inputs, cfg.image_size,
                                                 cfg.shot_type_size).items()}


class PolicyController:
    """Runs the actor step by step, carrying its recurrent state across calls.

    Thread count is the caller's business (``torch.set_num_threads``); ``act`` only runs the
    forward pass under ``torch.no_grad``.
    """

    def __init__(self, actor: Actor, cfg: PolicyConfig, meta: dict[str, Any] | None = None,
                 ) -> None:
        self.actor = actor.eval()
        self.cfg = cfg
        self.meta = dict(meta or {})
        self._hidden: Hidden = None

    @property
    def inputs(self) -> tuple[str, ...]:
        """The observation keys ``act`` reads."""
        return self.cfg.inputs

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str] | None = None) -> PolicyController:
        """Load a policy file; ``None`` (or "") means the committed default checkpoint."""
        file = Path(path) if path else DEFAULT_CHECKPOINT
        if not file.is_file():
            hint = (" (no committed default policy yet: train one with `orbit train`)"
                    if not path else "")
            raise FileNotFoundError(f"policy checkpoint {file} does not exist{hint}")
        actor, cfg, meta = load_policy(file)
        return cls(actor, cfg, meta)

    def reset(self) -> None:
        """Forget the recurrent state (new episode or broken image stream)."""
        self._hidden = None

    def act(self, obs: Observation) -> np.ndarray:
        """The action (3,) in m/s, base_link, for one observation holding (at least) the
        declared inputs; ValueError if one is missing or off its spec."""
        x = {k: torch.from_numpy(v) for k, v in batch_of(self.cfg, obs).items()}
        with torch.no_grad():
            action, self._hidden = self.actor(x, self._hidden)
        return action[0].numpy().astype(np.float64)


BACKENDS = ("torch", "onnx", "torchscript")
"""Inference runtimes: the torch actor of a policy file, or an artifact of ``orbit export``."""


def load_controller(path: str | os.PathLike[str] | None, backend: str = "torch",
                    threads: int | None = None) -> PolicyController | ArtifactController:
    """A controller (``act``/``reset``/``cfg``) for ``backend``: a policy file for torch
    (``None`` = the committed default), an exported artifact for onnx and torchscript."""
    if backend == "torch":
        return PolicyController.from_checkpoint(path)
    from orbit_policy.export import ExportError, load_artifact

    if backend not in BACKENDS:
        raise ExportError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not path:
        raise ExportError(f"backend {backend} needs the path of an artifact written by "
                          f"`orbit export --format {backend}`")
    return load_artifact(path, backend, threads)

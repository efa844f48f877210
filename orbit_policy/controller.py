"""The trained actor as a controller: one camera image (and, for a policy with ``shot_lag``,
the shot-lag estimate ``info["shot_lag"]``, rad) in, one base_link velocity out.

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

if TYPE_CHECKING:
    from orbit_policy.export import ArtifactController

DEFAULT_CHECKPOINT = Path(__file__).parent / "checkpoints" / "default.safetensors"
"""The committed policy, used when no checkpoint is named."""


def shot_lag_of(cfg: PolicyConfig, info: dict[str, Any] | None) -> float | None:
    """The shot lag (rad) a policy of ``cfg`` needs from ``info``; None if it takes none."""
    if not cfg.shot_lag:
        return None
    lag = (info or {}).get("shot_lag")
    if isinstance(lag, bool) or not isinstance(lag, (int, float)) or not np.isfinite(lag):
        raise ValueError(f"this policy needs info['shot_lag'] as a finite angle, got {lag!r}")
    return float(lag)


def check_image(obs: np.ndarray, size: int) -> np.ndarray:
    """The observation as an array, if it is a (size, size, 3) uint8 RGB image."""
    img = np.asarray(obs)
    if img.dtype != np.uint8 or img.shape != (size, size, 3):
        raise ValueError(f"expected a ({size}, {size}, 3) uint8 image, got {img.shape} {img.dtype}")
    return img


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

    def act(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        """The action (3,) in m/s, base_link, for one uint8 RGB image ``(S, S, 3)`` (and
        ``info["shot_lag"]`` where the policy takes it)."""
        lag = shot_lag_of(self.cfg, info)
        img = check_image(obs, self.cfg.image_size)
        if not img.flags.writeable or not img.flags.c_contiguous:
            img = np.array(img, copy=True)
        lag_t = None if lag is None else torch.tensor([lag], dtype=torch.float32)
        with torch.no_grad():
            action, self._hidden = self.actor(torch.from_numpy(img)[None], self._hidden, lag_t)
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

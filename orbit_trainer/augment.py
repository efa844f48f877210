"""Training-time image augmentation (DrQ, Kostrikov et al. 2020), pure and seeded.

:func:`augment` takes a uint8 image batch (B, ..., H, W, 3) and returns one of the same shape
and dtype, each element of the first axis drawn independently and its further leading axes
(a recurrent window's time axis) sharing its draw: ``shift`` (DrQ's random shift: replicate-pad by
:data:`PAD` px and crop back, as a per-image integer translation with clamped indices),
``blur`` (a 5x5 Gaussian of a per-image σ, the lens out of focus or in motion), ``color``
(exposure, contrast, white-balance gains and a colour cast) and ``noise`` (Gaussian pixel noise
of a per-image σ). The ranges span the camera variation of issue 17's conditions (exposure
0.6-1.4x, a cast of 20-30 levels, a 5x5 blur, noise up to σ 25). The agent applies it to the
policy's and critic's minibatch images only: the function never sees anything else (rewards,
segmentation, actions).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple, TypeVar

import torch
import torch.nn.functional as F
from torch import Tensor

_Batch = TypeVar("_Batch", bound=NamedTuple)

AUGMENTATIONS = ("shift", "blur", "color", "noise")
"""Names :func:`augment` knows, applied in this order whatever the order given (a name left
out draws nothing, so adding one leaves the others' draws as they were)."""
PAD = 4
"""DrQ's shift: at most this many pixels in each direction."""
BRIGHTNESS = 0.5
"""``color``: gain on all channels (exposure) drawn from 1 +- this."""
CONTRAST = 0.2
"""``color``: contrast about the image mean drawn from 1 +- this."""
CHANNEL_GAIN = 0.1
"""``color``: extra gain per channel drawn from 1 +- this (white balance)."""
CHANNEL_OFFSET = 32.0
"""``color``: offset per channel drawn from +- this, in 8-bit levels (a colour cast)."""
BLUR_KERNEL = 5
"""``blur``: the Gaussian kernel's size (px), as the ``blur5`` preset's."""
BLUR_SIGMA_MAX = 1.5
"""``blur``: per-image σ drawn from [0, this] px (OpenCV's σ for a 5x5 kernel is 1.1)."""
NOISE_MAX = 25.0
"""``noise``: per-image σ drawn from [0, this] 8-bit levels."""


def check_names(names: tuple[str, ...]) -> None:
    """ValueError unless every name is one of :data:`AUGMENTATIONS`."""
    unknown = [n for n in names if n not in AUGMENTATIONS]
    if unknown:
        raise ValueError(f"unknown augmentation(s) {unknown}: choose from {AUGMENTATIONS}")


def _uniform(shape: tuple[int, ...], low: float, high: float, g: torch.Generator | None,
             device: torch.device) -> Tensor:
    return low + (high - low) * torch.rand(shape, generator=g, device=device)


def _shared(draw: Tensor, group: int) -> Tensor:
    """One draw per group of ``group`` consecutive images, repeated over the group."""
    return draw.repeat_interleave(group, dim=0)


def _shift(x: Tensor, g: torch.Generator | None, group: int) -> Tensor:
    b, h, w, _ = x.shape
    dev = x.device
    n = b // group
    dy = _shared(torch.randint(-PAD, PAD + 1, (n, 1), generator=g, device=dev), group)
    dx = _shared(torch.randint(-PAD, PAD + 1, (n, 1), generator=g, device=dev), group)
    rows = (torch.arange(h, device=dev)[None] + dy).clamp(0, h - 1)  # (B, H)
    cols = (torch.arange(w, device=dev)[None] + dx).clamp(0, w - 1)  # (B, W)
    idx = torch.arange(b, device=dev)[:, None, None]
    return x[idx, rows[:, :, None], cols[:, None, :]]


def _color(x: Tensor, g: torch.Generator | None, group: int) -> Tensor:
    n, dev = x.shape[0] // group, x.device
    f = x.float()
    mean = f.mean(dim=(1, 2, 3), keepdim=True)
    contrast = _shared(_uniform((n, 1, 1, 1), 1 - CONTRAST, 1 + CONTRAST, g, dev), group)
    gain = _shared(_uniform((n, 1, 1, 1), 1 - BRIGHTNESS, 1 + BRIGHTNESS, g, dev), group)
    channel = _shared(_uniform((n, 1, 1, 3), 1 - CHANNEL_GAIN, 1 + CHANNEL_GAIN, g, dev),
                      group)
    offset = _shared(_uniform((n, 1, 1, 3), -CHANNEL_OFFSET, CHANNEL_OFFSET, g, dev), group)
    f = ((f - mean) * contrast + mean) * gain * channel + offset
    return f.round().clamp(0, 255).to(torch.uint8)


def _noise(x: Tensor, g: torch.Generator | None, group: int) -> Tensor:
    sigma = _shared(_uniform((x.shape[0] // group, 1, 1, 1), 0.0, NOISE_MAX, g, x.device),
                    group)
    n = torch.randn(x.shape, generator=g, device=x.device) * sigma
    return (x.float() + n).round().clamp(0, 255).to(torch.uint8)


def gaussian_blur(x: Tensor, sigma: Tensor) -> Tensor:
    """uint8 (B, H, W, 3) images each blurred by a :data:`BLUR_KERNEL`-square Gaussian of its
    σ (``sigma`` (B, 1) px), borders reflected: ``cv2.GaussianBlur(x[i], (5, 5), σ_i)``."""
    b, h, w, _ = x.shape
    r = torch.arange(BLUR_KERNEL, device=x.device) - BLUR_KERNEL // 2
    k = torch.exp(-0.5 * (r[None] / sigma.clamp_min(1e-3)) ** 2)  # (B, K); σ -> 0: a delta
    k = (k / k.sum(dim=1, keepdim=True)).repeat_interleave(3, dim=0)  # per (image, channel)
    f = x.float().permute(0, 3, 1, 2).reshape(1, b * 3, h, w)
    f = F.pad(f, (BLUR_KERNEL // 2,) * 4, mode="reflect")  # OpenCV's BORDER_REFLECT_101
    f = F.conv2d(f, k[:, None, None, :], groups=b * 3)  # separable: rows, then columns
    f = F.conv2d(f, k[:, None, :, None], groups=b * 3)
    return f.reshape(b, 3, h, w).permute(0, 2, 3, 1).round().clamp(0, 255).to(torch.uint8)


def _blur(x: Tensor, g: torch.Generator | None, group: int) -> Tensor:
    sigma = _uniform((x.shape[0] // group, 1), 0.0, BLUR_SIGMA_MAX, g, x.device)
    return gaussian_blur(x, _shared(sigma, group))


_FUNCS = {"shift": _shift, "blur": _blur, "color": _color, "noise": _noise}


def augment(images: Tensor, names: tuple[str, ...], generator: torch.Generator | None = None,
            ) -> Tensor:
    """``images`` (B, ..., H, W, 3) uint8 with the named augmentations drawn from
    ``generator`` (None: torch's global generator): each of the B its own draw, shared by the
    images of its further leading axes (a sequence's frames shift together, as DrQ shifts a
    frame stack as one; the pixel noise itself is new per image); no names: ``images``."""
    if not names:
        return images
    if images.dtype != torch.uint8 or images.shape[-1] != 3:
        raise ValueError(f"augment takes uint8 (..., H, W, 3) images, got {images.dtype} "
                         f"{tuple(images.shape)}")
    check_names(names)
    lead, (h, w) = images.shape[:-3], images.shape[-3:-1]
    group = lead[1:].numel()
    x = images.reshape(-1, h, w, 3)
    for name in AUGMENTATIONS:
        if name in names:
            x = _FUNCS[name](x, generator, group)
    return x.reshape(*lead, h, w, 3)


def _observation(obs: Any, names: tuple[str, ...], generator: torch.Generator | None) -> Any:
    """An image tensor augmented, or a per-key observation dict with its ``image`` augmented
    and every other entry as it was."""
    if isinstance(obs, Mapping):
        if "image" not in obs:
            return obs
        return {**obs, "image": augment(obs["image"], names, generator)}
    return augment(obs, names, generator)


def augment_images(batch: _Batch, names: tuple[str, ...],
                   generator: torch.Generator | None = None) -> _Batch:
    """The agent's minibatch with its ``obs`` and ``target_obs`` images augmented from
    ``generator`` (each its own draw, as DrQ augments o_t and o_{t+1} independently; with
    per-key observations only the ``image`` key); every other field as it was."""
    if not names:
        return batch
    return batch._replace(obs=_observation(batch.obs, names, generator),
                          target_obs=_observation(batch.target_obs, names, generator))

"""CNN actor and critic of the MPC-distilled DDPG agent (paper IV.B, V).

Both take an observation dict (:mod:`orbit_policy.observation`) of the keys their config
declares (``PolicyConfig.inputs``), as stored: each value of shape (B, *spec) for single
steps or (B, T, *spec) for sequences. One extractor per key, as Stable-Baselines3's
CombinedExtractor: the conv trunk (``encoder``) for the uint8 RGB image (converted to float in
[0, 1] inside it), followed by the recurrent layer if any; a fixed, parameter-free one for each
vector key (:class:`AngleFeatures` for the shot lag, :class:`ScaledFeatures` otherwise: the
shot type's one-hot as it is, its parameters divided by :data:`SHOT_PARAM_SCALE`). The
features are concatenated, image first, then the vector keys in the canonical order, before the
MLP head. Every forward returns `(output, hidden)`; for non-recurrent nets the hidden state is
passed through unchanged (normally None).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from orbit_policy.config import PolicyConfig

Hidden = Tensor | tuple[Tensor, Tensor] | None

# (out_channels, kernel, stride) per conv layer, each followed by ReLU. "small": 4x4x20 = 320
# features, ~100k actor parameters at hidden=256; "nature": 7x7x64 = 3136 features.
TRUNK_SPECS: dict[str, tuple[tuple[int, int, int], ...]] = {
    "small": ((16, 8, 4), (32, 4, 2), (20, 3, 2)),
    "nature": ((32, 8, 4), (64, 4, 2), (64, 3, 1)),  # Mnih et al. 2015
}
FINAL_INIT = 3e-3  # output layers start near zero (Lillicrap et al. 2016)
SHOT_PARAM_SCALE = 10.0
"""Typical magnitude of a shot type's further parameters (m or deg: the Fly-by's start and
end, -10 and 10 m by default; the Chase's angle, tens of degrees)."""


class Encoder(nn.Module):
    """Conv trunk: uint8 images (..., H, W, 3) -> flat features (..., out_dim)."""

    def __init__(self, trunk: str, image_size: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels, size = 3, image_size
        for out, kernel, stride in TRUNK_SPECS[trunk]:
            layers += [nn.Conv2d(channels, out, kernel, stride), nn.ReLU(inplace=True)]
            channels, size = out, (size - kernel) // stride + 1
        self.convs = nn.Sequential(*layers)
        self.image_size = image_size
        self.out_dim = channels * size * size

    def forward(self, obs: Tensor) -> Tensor:
        s = self.image_size
        if obs.dtype != torch.uint8:
            raise TypeError(f"observations must be uint8 images, got {obs.dtype}")
        if obs.dim() < 4 or tuple(obs.shape[-3:]) != (s, s, 3):
            raise ValueError(f"expected images of shape (..., {s}, {s}, 3), got {tuple(obs.shape)}")
        lead = obs.shape[:-3]
        x = obs.reshape(-1, s, s, 3).permute(0, 3, 1, 2).float().mul_(1.0 / 255.0)
        return self.convs(x).reshape(*lead, self.out_dim)


def _make_rnn(kind: str, in_dim: int, hidden: int) -> nn.Module | None:
    if kind == "gru":
        return nn.GRU(in_dim, hidden, batch_first=True)
    if kind == "lstm":
        return nn.LSTM(in_dim, hidden, batch_first=True)
    return None


def _feature_dim(encoder: Encoder, rnn: nn.Module | None) -> int:
    return encoder.out_dim if rnn is None else rnn.hidden_size


def _recur(rnn: nn.Module | None, x: Tensor, hidden: Hidden) -> tuple[Tensor, Hidden]:
    """Run `rnn` over (B, F) as one step or over (B, T, F) as a sequence."""
    if rnn is None:
        return x, hidden
    if x.dim() == 2:
        out, hidden = rnn(x.unsqueeze(1), hidden)
        return out.squeeze(1), hidden
    return rnn(x, hidden)


class AngleFeatures(nn.Module):
    """An angle (..., 1) in rad -> (cos, sin) (..., 2)."""

    out_dim = 2

    def forward(self, x: Tensor) -> Tensor:
        return torch.cat((torch.cos(x), torch.sin(x)), dim=-1)


class ScaledFeatures(nn.Module):
    """A vector divided by fixed typical magnitudes, so that its features are about unit."""

    def __init__(self, scale: tuple[float, ...]) -> None:
        super().__init__()
        self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32), persistent=False)
        self.out_dim = len(scale)

    def forward(self, x: Tensor) -> Tensor:
        return x / self.scale


def vector_extractor(name: str, cfg: PolicyConfig) -> nn.Module:
    """The extractor of vector key ``name``: typical magnitudes are the widest shot of the
    scene generator (radius, altitude 10 m, speed 3 m/s), the action bound, and for the shot
    type 1 per type and :data:`SHOT_PARAM_SCALE` per parameter."""
    if name == "shot_lag":
        return AngleFeatures()
    if name == "shot_type":
        n = len(cfg.shots)
        return ScaledFeatures((1.0,) * n + (SHOT_PARAM_SCALE,) * (cfg.shot_type_size - n))
    scale = {"shot": (10.0, 10.0, 3.0), "altitude": (10.0,), "velocity": cfg.action_high,
             "heading": (1.0, 1.0)}[name]
    return ScaledFeatures(scale)


class VectorFeatures(nn.Module):
    """The extractors of the config's vector keys, concatenated in the canonical order (no
    weights, so they add nothing to a policy file)."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.extractors = nn.ModuleDict({k: vector_extractor(k, cfg) for k in cfg.vector_inputs})
        self.shapes = {k: cfg.input_shape(k) for k in cfg.vector_inputs}
        self.out_dim = sum(m.out_dim for m in self.extractors.values())

    def forward(self, features: Tensor, obs: Mapping[str, Tensor]) -> Tensor:
        """``features`` (..., F) with the vector keys' features appended."""
        if not self.extractors:
            return features
        parts = [features]
        for name, extract in self.extractors.items():
            x = obs.get(name)
            shape = (*features.shape[:-1], *self.shapes[name])
            if x is None or tuple(x.shape) != shape:
                got = None if x is None else tuple(x.shape)
                raise ValueError(f"this policy takes {name!r} of shape {shape}, got {got}")
            parts.append(extract(x.to(features.dtype)))
        return torch.cat(parts, dim=-1)


def _mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    mlp = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, out_dim))
    nn.init.uniform_(mlp[-1].weight, -FINAL_INIT, FINAL_INIT)
    nn.init.uniform_(mlp[-1].bias, -FINAL_INIT, FINAL_INIT)
    return mlp


class Actor(nn.Module):
    """mu(o): trunk -> (GRU/LSTM) -> [+ vector keys' features] -> MLP -> tanh * action_high,
    a velocity in base_link, m/s."""

    def __init__(self, cfg: PolicyConfig, encoder: Encoder | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = encoder if encoder is not None else Encoder(cfg.trunk, cfg.image_size)
        self.rnn = _make_rnn(cfg.recurrent, self.encoder.out_dim, cfg.hidden)
        self.vectors = VectorFeatures(cfg)
        self.mlp = _mlp(_feature_dim(self.encoder, self.rnn) + self.vectors.out_dim,
                        cfg.hidden, 3)
        self.register_buffer("action_high", torch.tensor(cfg.action_high, dtype=torch.float32))

    def head(self, features: Tensor, obs: Mapping[str, Tensor], hidden: Hidden = None,
             ) -> tuple[Tensor, Hidden]:
        """Action from encoder features (B, F) or (B, T, F) and the vector keys of ``obs``."""
        x, hidden = _recur(self.rnn, features, hidden)
        return torch.tanh(self.mlp(self.vectors(x, obs))) * self.action_high, hidden

    def forward(self, obs: Mapping[str, Tensor], hidden: Hidden = None,
                ) -> tuple[Tensor, Hidden]:
        return self.head(self.encoder(obs["image"]), obs, hidden)


class Critic(nn.Module):
    """Q(o, a): trunk -> (GRU/LSTM) -> [+ vector keys' features] -> concat a / action_high ->
    MLP -> scalar.

    The recurrent layer sees observations only, so one pass over a sequence gives the
    history state h_t, and Q(h_t, a) is cheap for any action a (data, mu(o), mu'(o')).
    """

    def __init__(self, cfg: PolicyConfig, encoder: Encoder | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = encoder if encoder is not None else Encoder(cfg.trunk, cfg.image_size)
        self.rnn = _make_rnn(cfg.recurrent, self.encoder.out_dim, cfg.hidden)
        self.vectors = VectorFeatures(cfg)
        self.mlp = _mlp(_feature_dim(self.encoder, self.rnn) + self.vectors.out_dim + 3,
                        cfg.hidden, 1)
        self.register_buffer("action_high", torch.tensor(cfg.action_high, dtype=torch.float32))

    def recur(self, encoding: Tensor, obs: Mapping[str, Tensor], hidden: Hidden = None,
              ) -> tuple[Tensor, Hidden]:
        """History features h from encoder output (identity without a recurrent layer), with
        the vector keys' features of ``obs`` appended."""
        x, hidden = _recur(self.rnn, encoding, hidden)
        return self.vectors(x, obs), hidden

    def features(self, obs: Mapping[str, Tensor], hidden: Hidden = None,
                 ) -> tuple[Tensor, Hidden]:
        """Observation (history) features h, (B, D) or (B, T, D)."""
        return self.recur(self.encoder(obs["image"]), obs, hidden)

    def q_value(self, features: Tensor, action: Tensor) -> Tensor:
        """Q from `features` and an action in m/s; shape (B,) or (B, T)."""
        x = torch.cat((features, action / self.action_high), dim=-1)
        return self.mlp(x).squeeze(-1)

    def forward(self, obs: Mapping[str, Tensor], action: Tensor, hidden: Hidden = None,
                ) -> tuple[Tensor, Hidden]:
        h, hidden = self.features(obs, hidden)
        return self.q_value(h, action), hidden


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)

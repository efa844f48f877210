"""CNN actor and critic of the MPC-distilled DDPG agent (paper IV.B, V).

Both take the camera image as stored: uint8 RGB, channels last, shape (B, H, W, 3) for
single steps or (B, T, H, W, 3) for sequences; the conversion to float in [0, 1] happens
inside the encoder. Every forward returns `(output, hidden)`; for non-recurrent nets the
hidden state is passed through unchanged (normally None).

With ``PolicyConfig.shot_lag`` both nets also take the shot-lag estimate (rad), shape (B,) or
(B, T), and its cosine and sine join the (recurrent) image features before the MLP head; the
argument is ignored otherwise.
"""

from __future__ import annotations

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


def _with_lag(cfg: PolicyConfig, features: Tensor, lag: Tensor | None) -> Tensor:
    """Features, with (cos, sin) of the shot lag appended when the config asks for it."""
    if not cfg.shot_lag:
        return features
    if lag is None:
        raise ValueError("this policy takes the shot lag as a second input (shot_lag=True)")
    if tuple(lag.shape) != tuple(features.shape[:-1]):
        raise ValueError(f"shot lag of shape {tuple(lag.shape)} for features of shape "
                         f"{tuple(features.shape)}")
    lag = lag.to(features.dtype)
    return torch.cat((features, torch.cos(lag)[..., None], torch.sin(lag)[..., None]), dim=-1)


def _mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    mlp = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, out_dim))
    nn.init.uniform_(mlp[-1].weight, -FINAL_INIT, FINAL_INIT)
    nn.init.uniform_(mlp[-1].bias, -FINAL_INIT, FINAL_INIT)
    return mlp


class Actor(nn.Module):
    """mu(o): trunk -> (GRU/LSTM) -> [+ cos, sin of the lag] -> MLP -> tanh * action_high,
    a velocity in base_link, m/s."""

    def __init__(self, cfg: PolicyConfig, encoder: Encoder | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = encoder if encoder is not None else Encoder(cfg.trunk, cfg.image_size)
        self.rnn = _make_rnn(cfg.recurrent, self.encoder.out_dim, cfg.hidden)
        self.mlp = _mlp(_feature_dim(self.encoder, self.rnn) + 2 * cfg.shot_lag, cfg.hidden, 3)
        self.register_buffer("action_high", torch.tensor(cfg.action_high, dtype=torch.float32))

    def head(self, features: Tensor, hidden: Hidden = None, lag: Tensor | None = None,
             ) -> tuple[Tensor, Hidden]:
        """Action from encoder features (B, F) or (B, T, F) (and the lag, (B,) or (B, T))."""
        x, hidden = _recur(self.rnn, features, hidden)
        return torch.tanh(self.mlp(_with_lag(self.cfg, x, lag))) * self.action_high, hidden

    def forward(self, obs: Tensor, hidden: Hidden = None, lag: Tensor | None = None,
                ) -> tuple[Tensor, Hidden]:
        return self.head(self.encoder(obs), hidden, lag)


class Critic(nn.Module):
    """Q(o, a): trunk -> (GRU/LSTM) -> [+ cos, sin of the lag] -> concat a / action_high ->
    MLP -> scalar.

    The recurrent layer sees observations only, so one pass over a sequence gives the
    history state h_t, and Q(h_t, a) is cheap for any action a (data, mu(o), mu'(o')).
    """

    def __init__(self, cfg: PolicyConfig, encoder: Encoder | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = encoder if encoder is not None else Encoder(cfg.trunk, cfg.image_size)
        self.rnn = _make_rnn(cfg.recurrent, self.encoder.out_dim, cfg.hidden)
        self.mlp = _mlp(_feature_dim(self.encoder, self.rnn) + 2 * cfg.shot_lag + 3, cfg.hidden, 1)
        self.register_buffer("action_high", torch.tensor(cfg.action_high, dtype=torch.float32))

    def recur(self, encoding: Tensor, hidden: Hidden = None, lag: Tensor | None = None,
              ) -> tuple[Tensor, Hidden]:
        """History features h from encoder output (identity without a recurrent layer), with
        the lag's cosine and sine appended when the config takes it."""
        x, hidden = _recur(self.rnn, encoding, hidden)
        return _with_lag(self.cfg, x, lag), hidden

    def features(self, obs: Tensor, hidden: Hidden = None, lag: Tensor | None = None,
                 ) -> tuple[Tensor, Hidden]:
        """Observation (history) features h, (B, D) or (B, T, D)."""
        return self.recur(self.encoder(obs), hidden, lag)

    def q_value(self, features: Tensor, action: Tensor) -> Tensor:
        """Q from `features` and an action in m/s; shape (B,) or (B, T)."""
        x = torch.cat((features, action / self.action_high), dim=-1)
        return self.mlp(x).squeeze(-1)

    def forward(self, obs: Tensor, action: Tensor, hidden: Hidden = None,
                lag: Tensor | None = None) -> tuple[Tensor, Hidden]:
        h, hidden = self.features(obs, hidden, lag)
        return self.q_value(h, action), hidden


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)

"""MPC-distilled DDPG agent (paper Algorithm 1, eq. 7)."""

from __future__ import annotations

import copy
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from orbit_policy.config import PolicyConfig
from orbit_policy.controller import batch_of
from orbit_policy.nets import Actor, Critic, Hidden
from orbit_policy.observation import Observation
from orbit_trainer.augment import augment_images
from orbit_trainer.buffer import ReplayBatch, SequenceBatch
from orbit_trainer.config import DDPGConfig
from orbit_trainer.noise import OUNoise


def _masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def _finite(tensors: list[Tensor]) -> bool:
    """The total 2-norm of ``tensors`` is finite: no NaN or inf in any of them (nor values so
    large that their norm overflows). One fused norm and one device sync."""
    return bool(torch.isfinite(nn.utils.get_total_norm(tensors)))


Obs = dict[str, Tensor]
"""A batch of observations, one tensor per key."""


def _cut(obs: Obs, index: slice) -> Obs:
    return {k: v[:, index] for k, v in obs.items()}


def _join(first: Obs, second: Obs) -> Obs:
    return {k: torch.cat((v, second[k]), dim=1) for k, v in first.items()}


class _Window(NamedTuple):
    """A batch as windows of T steps: online nets read `obs`, target nets `target_obs` (each
    a dict of the stored keys; the nets read the ones their config declares)."""

    obs: Obs  # key -> (B, T, *spec): o_t
    target_obs: Obs  # key -> (B, T, ...) o_{t+1}, or (B, T + 1, ...) o_t..o_{t+T} if recurrent
    actions: Tensor  # (B, T, 3)
    mpc_actions: Tensor  # (B, T, 3)
    rewards: Tensor  # (B, T)
    terminated: Tensor  # (B, T)
    mask: Tensor  # (B, T)


def _window(batch: ReplayBatch | SequenceBatch, recurrent: bool) -> _Window:
    """Views without copies where possible; a ReplayBatch is a window of length 1.

    Recurrent target nets roll over the whole window to build their state, so they get
    o_t..o_{t+T}; feed-forward ones need o_{t+1} only.
    """
    if isinstance(batch, SequenceBatch):
        b = batch
        first = 0 if recurrent else 1
        return _Window(_cut(b.obs, slice(None, -1)), _cut(b.obs, slice(first, None)),
                       b.actions, b.mpc_actions, b.rewards, b.terminated, b.mask)
    obs = {k: v[:, None] for k, v in batch.obs.items()}
    next_obs = {k: v[:, None] for k, v in batch.next_obs.items()}
    return _Window(
        obs=obs,
        target_obs=_join(obs, next_obs) if recurrent else next_obs,
        actions=batch.actions[:, None],
        mpc_actions=batch.mpc_actions[:, None],
        rewards=batch.rewards[:, None],
        terminated=batch.terminated[:, None],
        mask=torch.ones_like(batch.rewards)[:, None],
    )


class DDPGAgent:
    """Actor, critic, their target nets and Adam optimisers; `update` is Algorithm 1's body.

    `update` takes a ReplayBatch (feed-forward nets) or a SequenceBatch (recurrent nets; a
    ReplayBatch also works, as windows of one step). The caller owns threading
    (torch.set_num_threads) and the replay buffer.
    """

    def __init__(
        self,
        policy_cfg: PolicyConfig,
        cfg: DDPGConfig,
        seed: int = 0,
        device: str | torch.device = "cpu",
    ) -> None:
        self.policy_cfg, self.cfg, self.device = policy_cfg, cfg, torch.device(device)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            actor = Actor(policy_cfg)
            critic = Critic(policy_cfg, actor.encoder if policy_cfg.shared_encoder else None)
        # ModuleDicts deduplicate a shared encoder for the soft update.
        self.nets = nn.ModuleDict({"actor": actor, "critic": critic}).to(self.device)
        self.targets = copy.deepcopy(self.nets).requires_grad_(False)
        self.actor, self.critic = actor, critic
        self.actor_target: Actor = self.targets["actor"]
        self.critic_target: Critic = self.targets["critic"]
        # A shared encoder learns from the critic only; the actor sees detached features.
        shared = set()
        if policy_cfg.shared_encoder:
            shared = {id(p) for p in critic.encoder.parameters()}
        self.actor_params = [p for p in actor.parameters() if id(p) not in shared]
        self.actor_opt = torch.optim.Adam(self.actor_params, lr=cfg.actor_lr, foreach=True)
        self.critic_opt = torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr, foreach=True)
        self.noise = OUNoise(3, cfg.ou_theta, cfg.ou_sigma, cfg.ou_dt, seed=seed)
        self.augment_rng = torch.Generator(device=self.device).manual_seed(seed)
        """The minibatch augmentations' draws (``DDPGConfig.augment``), saved with the state."""
        self.distill_lambda = float(cfg.distill_lambda)
        self.num_updates = 0
        self.skipped_updates = 0
        """Updates not applied: a loss or a gradient was not finite."""
        self._hidden: Hidden = None

    @property
    def recurrent(self) -> bool:
        return self.policy_cfg.recurrent != "none"

    def reset_episode(self) -> None:
        """Restart the exploration noise and the actor's recurrent state."""
        self.noise.reset()
        self._hidden = None

    def act(self, obs: Observation, noise: bool = True) -> np.ndarray:
        """a_t = mu(o_t) + N_t for one observation (its declared keys are read), clipped to the
        action box; the agent's own noise process and recurrent state."""
        a, self._hidden = self.act_from(obs, self._hidden, self.noise if noise else None)
        return a

    @torch.no_grad()
    def act_from(self, obs: Observation, hidden: Hidden, noise: OUNoise | None,
                 ) -> tuple[np.ndarray, Hidden]:
        """:meth:`act` with the caller's recurrent state and noise process (None: no noise),
        for a caller that acts in several episodes at once (the trainer node's graphs); the
        action and the new recurrent state."""
        x = {k: torch.tensor(v, device=self.device)  # copies: obs may be read-only
             for k, v in batch_of(self.policy_cfg, obs).items()}
        mu, hidden = self.actor(x, hidden)
        a = mu[0].cpu().numpy()
        high = np.asarray(self.policy_cfg.action_high, dtype=np.float32)
        if noise is not None:
            a = a + high * noise.sample()  # OU noise is in normalised units
        return np.clip(a, -high, high).astype(np.float32), hidden

    def update(self, batch: ReplayBatch | SequenceBatch) -> dict[str, float]:
        """One step of Algorithm 1 on a minibatch; returns every loss term by name, or {} when
        the update was skipped (counted in ``skipped_updates``): a loss or a gradient was not
        finite, and nothing (weights, Adam moments and step counts, target nets, lambda) moved.

        Both gradients are taken at the same parameters and then applied together, in the
        paper's order: TD target, critic update, actor update, Adam, soft target updates.
        Returned: critic_loss, actor_q_loss (-Q), distill_loss (l of eq. 7, after the
        Q-filter), actor_loss, q_mean, target_q_mean (mean TD target y), lambda (the weight
        used in this update), q_filter_share (share of samples distilled; 1 without filter)
        and q_scale (what -Q is divided by: max(mean |Q(o, mu(o))|, 1) with normalise_q and
        lambda > 0, else 1).
        """
        cfg, b = self.cfg, _window(batch, self.recurrent)
        b = augment_images(b, cfg.augment, self.augment_rng)
        high = self.actor.action_high
        steps = b.actions.shape[1]

        # y = r + gamma (1 - terminated) Q'(o', mu'(o'))  (Algorithm 1)
        with torch.no_grad():
            enc_next = self.critic_target.encoder(b.target_obs["image"])
            shared = self.policy_cfg.shared_encoder
            actor_enc_next = (enc_next if shared
                              else self.actor_target.encoder(b.target_obs["image"]))
            next_actions, _ = self.actor_target.head(actor_enc_next, b.target_obs)
            h_next, _ = self.critic_target.recur(enc_next, b.target_obs)
            q_next = self.critic_target.q_value(h_next, next_actions)[:, -steps:]
            y = b.rewards + cfg.gamma * (1.0 - b.terminated) * q_next

        # critic: MSE to the TD target
        enc = self.critic.encoder(b.obs["image"])
        h, _ = self.critic.recur(enc, b.obs)
        q = self.critic.q_value(h, b.actions)
        critic_loss = _masked_mean((q - y) ** 2, b.mask)

        # actor: -Q(o, mu(o)) + lambda * l(mu(o), a_MPC)  (eq. 7)
        actor_enc = (enc.detach() if self.policy_cfg.shared_encoder
                     else self.actor.encoder(b.obs["image"]))
        mu, _ = self.actor.head(actor_enc, b.obs)
        h_fixed = h.detach()
        self.critic.mlp.requires_grad_(False)  # dQ/da only: the actor loss must not move theta^Q
        q_pi = self.critic.q_value(h_fixed, mu)
        self.critic.mlp.requires_grad_(True)
        actor_q_loss = -_masked_mean(q_pi, b.mask)
        lam = self.distill_lambda
        q_scale = 1.0
        if cfg.normalise_q and lam > 0:  # TD3+BC: -Q / mean|Q|, never amplified
            q_scale = max(_masked_mean(q_pi.abs(), b.mask).item(), 1.0)
        err = F.mse_loss(mu / high, b.mpc_actions / high, reduction="none").mean(-1)
        if cfg.q_filter:
            with torch.no_grad():
                keep = (self.critic.q_value(h_fixed, b.mpc_actions) > q_pi).float()
        else:
            keep = torch.ones_like(err)
        distill_loss = _masked_mean(err * keep, b.mask)
        actor_loss = actor_q_loss / q_scale + lam * distill_loss

        self.critic_opt.zero_grad(set_to_none=True)
        self.actor_opt.zero_grad(set_to_none=True)
        if not _finite([critic_loss, actor_loss]):
            return self._skip()
        critic_loss.backward()
        actor_loss.backward()
        if not _finite([p.grad for p in self.nets.parameters() if p.grad is not None]):
            return self._skip()
        if cfg.grad_clip is not None:
            nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.grad_clip)
            nn.utils.clip_grad_norm_(self.actor_params, cfg.grad_clip)
        self.critic_opt.step()
        self.actor_opt.step()

        # theta' <- tau theta + (1 - tau) theta'  (Algorithm 1, epsilon = tau)
        with torch.no_grad():
            for p, tp in zip(self.nets.parameters(), self.targets.parameters(), strict=True):
                tp.lerp_(p, cfg.tau)

        self.distill_lambda *= cfg.distill_decay
        self.num_updates += 1
        return {
            "critic_loss": critic_loss.item(),
            "actor_q_loss": actor_q_loss.item(),
            "distill_loss": distill_loss.item(),
            "actor_loss": actor_loss.item(),
            "q_mean": _masked_mean(q.detach(), b.mask).item(),
            "target_q_mean": _masked_mean(y, b.mask).item(),
            "lambda": lam,
            "q_filter_share": _masked_mean(keep, b.mask).item(),
            "q_scale": q_scale,
        }

    def _skip(self) -> dict[str, float]:
        """Drop the gradients of a non-finite update and count it."""
        self.critic_opt.zero_grad(set_to_none=True)
        self.actor_opt.zero_grad(set_to_none=True)
        self.skipped_updates += 1
        return {}

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume (storable by save_training_state)."""
        return {
            "policy_config": self.policy_cfg.to_dict(),
            "ddpg_config": self.cfg.to_dict(),
            "nets": self.nets.state_dict(),
            "targets": self.targets.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "noise": self.noise.state_dict(),
            "augment_rng": self.augment_rng.get_state(),
            "distill_lambda": self.distill_lambda,
            "num_updates": self.num_updates,
            "skipped_updates": self.skipped_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if PolicyConfig.from_dict(state["policy_config"]) != self.policy_cfg:
            raise ValueError("state was saved with a different PolicyConfig")
        if DDPGConfig.from_dict(state["ddpg_config"]) != self.cfg:
            raise ValueError("state was saved with a different DDPGConfig")
        self.nets.load_state_dict(state["nets"])
        self.targets.load_state_dict(state["targets"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.noise.load_state_dict(state["noise"])
        if "augment_rng" in state:  # absent before it existed
            self.augment_rng.set_state(state["augment_rng"])
        self.distill_lambda = float(state["distill_lambda"])
        self.num_updates = int(state["num_updates"])
        self.skipped_updates = int(state.get("skipped_updates", 0))  # absent before it existed
        self._hidden = None

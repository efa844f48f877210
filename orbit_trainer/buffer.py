"""Replay buffer with the extra MPC-action slot of Algorithm 1, storing each image once.

Layout. One ring of `capacity + 1` frame slots. Slot i holds an observation o, one array per
stored key (``keys``: the image and the policy's other inputs, as Stable-Baselines3's
DictReplayBuffer) and, when `valid[i]`, the transition taken from it: (a, a_MPC, r, terminated,
truncated). The next observation of the transition in slot i is ALWAYS the frame in slot
i + 1 (mod size), so each image is stored once:

    episode A (2 steps)           episode B ...
    [ o0 a0 ][ o1 a1 ][ o2 -- ]   [ o0 a0 ][ o1 a1 ][ o2 (current) ]
      valid    valid   final frame   valid    valid   not yet valid

An episode of n steps uses n + 1 consecutive slots: its final next-observation gets a slot
of its own, marked invalid (no action was taken from it), so nothing is ever overwritten
by the next episode's first frame. Frames are written strictly in order and a slot becomes
valid only after its successor is written; the ring overwrites slot i before slot i + 1,
so a valid slot's next frame is always present. Hence the buffer holds up to `capacity`
transitions minus one slot per stored episode end (~1 % for 100-step episodes); sampling
draws uniformly, with replacement, over the valid slots only.

Use: `start_episode(o0)`, then `add(a, a_mpc, r, o_next, terminated, truncated)` per step,
each observation a dict holding (at least) the stored keys; after a step with terminated or
truncated, call `start_episode` again. Calling it (or
`end_episode`) while an episode is open marks that episode's last step as truncated.
`terminated` (no bootstrap: crash, goal) is kept apart from `truncated` (time limit: the TD
target still bootstraps).

Memory: 100k frames of 84x84x3 uint8 take ~2.1 GB (and as much on disk for `save`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from orbit_policy.checkpoint import CheckpointError, atomic_write
from orbit_policy.observation import (
    IMAGE_ONLY,
    OBSERVATION,
    Observation,
    canonical_inputs,
    spec_shape,
)

BUFFER_FORMAT = "orbit-replay"
BUFFER_VERSION = 3
"""Version 3 stores one array per observation key (``obs.KEY``) and their list (``keys``);
version 2 (``obs`` the image, ``shot_lag`` (N,)) loads as keys image and shot_lag, version 1
(``obs`` only) as well, with zero lags."""
_ARRAYS = ("actions", "mpc_actions", "rewards", "terminated", "truncated", "valid", "episode")
_SCALARS = ("capacity", "head", "size", "count", "cur", "current_episode", "next_episode")
_LOOK_BACK = 128
"""Slots a from-start sequence sampler looks back at a time for its episode's first step."""


class ReplayBatch(NamedTuple):
    """Uniformly sampled transitions (torch tensors on the requested device)."""

    obs: dict[str, Tensor]  # key -> (B, *spec): image (B, H, W, 3) uint8, ...
    actions: Tensor  # (B, 3) float32, executed action a_t, m/s
    mpc_actions: Tensor  # (B, 3) float32, teacher action a_MPC for o_t, m/s
    rewards: Tensor  # (B,) float32
    next_obs: dict[str, Tensor]  # key -> (B, *spec)
    terminated: Tensor  # (B,) float32, 1 = do not bootstrap


class SequenceBatch(NamedTuple):
    """Windows of consecutive steps of one episode each, for recurrent nets.

    `obs[:, t + 1]` is the next observation of step t. `mask` is 1 on the trained steps:
    after the burn-in and inside the episode; beyond the episode end the last step is
    repeated (masked), so no window ever mixes two episodes.
    """

    obs: dict[str, Tensor]  # key -> (B, L + 1, *spec), L = burn_in + seq_len
    actions: Tensor  # (B, L, 3)
    mpc_actions: Tensor  # (B, L, 3)
    rewards: Tensor  # (B, L)
    terminated: Tensor  # (B, L)
    mask: Tensor  # (B, L) float32


class ReplayBuffer:
    """Preallocated replay memory, one array per observation key; see the module docstring."""

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...] = (84, 84, 3),
        action_dim: int = 3,
        seed: int | None = None,
        keys: tuple[str, ...] = IMAGE_ONLY,
        shot_type_size: int = 1,
    ) -> None:
        """``obs_shape`` is the image's; ``keys`` the observation keys stored (with the image;
        the other keys' shapes are their specs', ``shot_type``'s ``shot_type_size``: the
        policy's ``PolicyConfig.shot_type_size``)."""
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.obs_shape = tuple(obs_shape)
        self.keys = canonical_inputs(keys)
        self.shot_type_size = shot_type_size
        self.action_dim = action_dim
        n = capacity + 1
        self.obs = {k: np.zeros((n, *self.key_shape(k)), dtype=OBSERVATION[k].dtype)
                    for k in self.keys}
        self.actions = np.zeros((n, action_dim), dtype=np.float32)
        self.mpc_actions = np.zeros((n, action_dim), dtype=np.float32)
        self.rewards = np.zeros(n, dtype=np.float32)
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.valid = np.zeros(n, dtype=bool)  # slot holds a transition; its next obs is slot + 1
        self.episode = np.full(n, -1, dtype=np.int64)
        self.rng = np.random.default_rng(seed)
        self.head = 0  # slot the next frame goes to
        self.size = 0  # slots written so far (<= capacity + 1)
        self.count = 0  # valid transitions
        self.cur = -1  # slot of the open episode's current frame, -1 if no episode is open
        self.current_episode = -1
        self.next_episode = 0

    def __len__(self) -> int:
        return self.count

    @property
    def episode_open(self) -> bool:
        return self.cur >= 0

    def key_shape(self, key: str) -> tuple[int, ...]:
        """Shape of one stored value of ``key``."""
        return self.obs_shape if key == "image" else spec_shape(key, 0, self.shot_type_size)

    def bad_key(self, obs: Observation) -> str | None:
        """The first stored key ``obs`` lacks or holds off its spec (dtype, shape; finite beside
        the image); None when it can be stored."""
        if not isinstance(obs, Mapping):
            return "image"
        for k in self.keys:
            value = np.asarray(obs.get(k))
            if value.dtype != np.dtype(OBSERVATION[k].dtype) or value.shape != self.key_shape(k):
                return k
            if k != "image" and not np.isfinite(value).all():
                return k
        return None

    def _check_obs(self, obs: Observation, name: str) -> Observation:
        if not isinstance(obs, Mapping):
            raise ValueError(f"{name} must be an observation dict, got {type(obs).__name__}")
        key = self.bad_key(obs)
        if key is not None:
            shown = np.asarray(obs.get(key))
            raise ValueError(f"{name}[{key!r}] must be {OBSERVATION[key].dtype} of shape "
                             f"{self.key_shape(key)} (finite), got {shown.dtype} "
                             f"{shown.shape}")
        return obs

    def _write_frame(self, obs: Observation) -> int:
        s = self.head
        if self.valid[s]:
            self.valid[s] = False
            self.count -= 1
        for k, stored in self.obs.items():
            stored[s] = obs[k]
        self.episode[s] = self.current_episode
        self.terminated[s] = self.truncated[s] = False
        self.head = (s + 1) % self.slots
        self.size = min(self.size + 1, self.slots)
        return s

    @property
    def slots(self) -> int:
        """Frame slots of the ring (capacity + 1)."""
        return self.capacity + 1

    def end_episode(self) -> None:
        """Close the open episode (if any) at its last stored step, marked truncated: the
        next `add` needs a `start_episode` first."""
        prev = (self.cur - 1) % self.slots
        if self.episode_open and self.valid[prev] and self.episode[prev] == self.current_episode:
            self.truncated[prev] = True
        self.cur = -1

    def start_episode(self, obs0: Observation) -> None:
        """Begin a new episode from its first observation o_0."""
        obs0 = self._check_obs(obs0, "obs0")
        self.end_episode()
        self.current_episode = self.next_episode
        self.next_episode += 1
        self.cur = self._write_frame(obs0)

    def add(
        self,
        action: np.ndarray,
        mpc_action: np.ndarray,
        reward: float,
        next_obs: Observation,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """Store the step taken from the current observation; `next_obs` becomes current."""
        if not self.episode_open:
            raise RuntimeError("no open episode: call start_episode(obs0) before add()")
        next_obs = self._check_obs(next_obs, "next_obs")
        action = np.asarray(action, dtype=np.float32)
        mpc_action = np.asarray(mpc_action, dtype=np.float32)
        for name, a in (("action", action), ("mpc_action", mpc_action)):
            if a.shape != (self.action_dim,):
                raise ValueError(f"{name} must have shape ({self.action_dim},), got {a.shape}")
        s = self.cur
        nxt = self._write_frame(next_obs)  # successor first, then mark s valid
        self.actions[s] = action
        self.mpc_actions[s] = mpc_action
        self.rewards[s] = reward
        self.terminated[s] = bool(terminated)
        self.truncated[s] = bool(truncated)
        self.valid[s] = True
        self.count += 1
        self.cur = -1 if (terminated or truncated) else nxt

    def _draw(self, batch_size: int) -> np.ndarray:
        if self.count == 0:
            raise ValueError("the replay buffer holds no transitions yet")
        return self.rng.choice(np.flatnonzero(self.valid), size=batch_size)

    def sample(self, batch_size: int, device: str | torch.device = "cpu") -> ReplayBatch:
        """Uniform minibatch of transitions (with replacement)."""
        idx = self._draw(batch_size)
        nxt = (idx + 1) % self.slots

        def t(a: np.ndarray) -> Tensor:
            return torch.from_numpy(a).to(device)

        return ReplayBatch(
            obs=self.frames(idx, device),
            actions=t(self.actions[idx]),
            mpc_actions=t(self.mpc_actions[idx]),
            rewards=t(self.rewards[idx]),
            next_obs=self.frames(nxt, device),
            terminated=t(self.terminated[idx].astype(np.float32)),
        )

    def frames(self, slots: np.ndarray, device: str | torch.device = "cpu",
               ) -> dict[str, Tensor]:
        """The stored observations of ``slots`` (any index shape), one tensor per key."""
        return {k: torch.from_numpy(a[slots]).to(device) for k, a in self.obs.items()}

    def sample_sequences(
        self, batch_size: int, seq_len: int, burn_in: int, device: str | torch.device = "cpu",
        from_start: bool = False,
    ) -> SequenceBatch:
        """Windows whose first trained step t0 is uniform over all stored transitions.

        The window starts up to `burn_in` steps before t0, but never before the episode's
        first stored step (at a true episode start the zero initial state is exact).
        With `from_start`, every window starts at its episode's first stored step (episodes
        drawn in proportion to their length), `burn_in` is ignored, all of its first
        `seq_len` steps are trained, and the windows are cut to the longest of them.
        """
        if seq_len < 1 or burn_in < 0:
            raise ValueError(f"need seq_len >= 1 and burn_in >= 0, got {seq_len}, {burn_in}")
        n = self.slots
        t0 = self._draw(batch_size)
        ep = self.episode[t0][:, None]

        def same_episode_run(slots: np.ndarray) -> np.ndarray:
            ok = self.valid[slots] & (self.episode[slots] == ep)
            return np.cumprod(ok, axis=1).sum(axis=1)

        if from_start:
            before = np.zeros(batch_size, dtype=np.int64)  # t0's episode's steps before t0
            active = np.ones(batch_size, dtype=bool)
            while active.any():  # look back in chunks until every episode's start is found
                chunk = min(_LOOK_BACK, n - 1 - int(before[active].max()))
                run = same_episode_run(((t0 - before)[:, None] - np.arange(1, chunk + 1)) % n)
                before += np.where(active, run, 0)
                active &= (run == chunk) & (before < n - 1)
            start = (t0 - before)[:, None]
            k = same_episode_run((start + np.arange(seq_len)) % n)[:, None]
            b = np.zeros(batch_size, dtype=np.int64)  # no burn-in: train from the first step
            length = int(k.max())
        else:
            back = (t0[:, None] - np.arange(1, burn_in + 1)) % n
            b = same_episode_run(back) if burn_in else np.zeros(batch_size, dtype=np.int64)
            start = (t0 - b)[:, None]
            length = burn_in + seq_len
            k = same_episode_run((start + np.arange(length)) % n)[:, None]  # >= b + 1
        pos = np.arange(length)
        steps = (start + np.minimum(pos, k - 1)) % n
        frames = (start + np.minimum(np.arange(length + 1), k)) % n
        mask = (pos >= b[:, None]) & (pos < b[:, None] + seq_len) & (pos < k)

        def t(a: np.ndarray) -> Tensor:
            return torch.from_numpy(a).to(device)

        return SequenceBatch(
            obs=self.frames(frames, device),
            actions=t(self.actions[steps]),
            mpc_actions=t(self.mpc_actions[steps]),
            rewards=t(self.rewards[steps]),
            terminated=t(self.terminated[steps].astype(np.float32)),
            mask=t(mask.astype(np.float32)),
        )

    def save(self, path: str | os.PathLike[str]) -> None:
        """Atomically write an uncompressed .npz (only the written part of the ring)."""
        m = self.size
        arrays = {name: getattr(self, name)[:m] for name in _ARRAYS}
        arrays.update({f"obs.{k}": a[:m] for k, a in self.obs.items()})
        arrays["keys"] = np.array(json.dumps(list(self.keys)))
        arrays.update({name: np.array(getattr(self, name)) for name in _SCALARS})
        arrays["format"] = np.array(f"{BUFFER_FORMAT}/{BUFFER_VERSION}")
        arrays["rng"] = np.array(json.dumps(self.rng.bit_generator.state))
        atomic_write(path, lambda f: np.savez(f, **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ReplayBuffer:
        """Read a buffer written by `save`; bad files raise CheckpointError."""
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise CheckpointError(f"{path}: no such file") from None
        except Exception as e:
            raise CheckpointError(f"{path}: unreadable replay buffer ({e})") from None
        fmt = str(data.get("format", ""))
        if fmt in (f"{BUFFER_FORMAT}/1", f"{BUFFER_FORMAT}/2") and "obs" in data:
            data["obs.image"] = data.pop("obs")
            lag = data.pop("shot_lag", np.zeros(len(data["obs.image"]), dtype=np.float32))
            data["obs.shot_lag"] = lag.reshape(-1, 1) if lag.ndim == 1 else lag
            data["keys"] = np.array(json.dumps(["image", "shot_lag"]))
        elif fmt != f"{BUFFER_FORMAT}/{BUFFER_VERSION}":
            raise CheckpointError(
                f"{path}: format {fmt!r}, expected {BUFFER_FORMAT}/{BUFFER_VERSION}")
        missing = [k for k in (*_ARRAYS, *_SCALARS, "rng", "keys", "obs.image") if k not in data]
        if missing:
            raise CheckpointError(f"{path}: missing entries {missing}")
        try:
            keys = tuple(json.loads(str(data["keys"])))
            shot_type = data.get("obs.shot_type")
            buf = cls(int(data["capacity"]), data["obs.image"].shape[1:],
                      data["actions"].shape[1], keys=keys,
                      shot_type_size=1 if shot_type is None else shot_type.shape[-1])
        except (ValueError, TypeError) as e:
            raise CheckpointError(f"{path}: bad observation keys ({e})") from None
        m = int(data["size"])
        targets = [(name, buf, name) for name in _ARRAYS]
        targets += [(f"obs.{k}", buf.obs, k) for k in buf.keys]
        for entry, owner, name in targets:
            arr = data.pop(entry, None)
            mine = owner[name] if isinstance(owner, dict) else getattr(owner, name)
            if arr is None or arr.shape != (m, *mine.shape[1:]) or arr.dtype != mine.dtype:
                got = "missing" if arr is None else f"{arr.dtype} {arr.shape}"
                raise CheckpointError(
                    f"{path}: {entry} is {got}, expected {mine.dtype} {(m, *mine.shape[1:])}")
            if m == len(mine):  # full ring: adopt the array, no second copy in RAM
                if isinstance(owner, dict):
                    owner[name] = arr
                else:
                    setattr(owner, name, arr)
            else:
                mine[:m] = arr
        for name in _SCALARS:
            setattr(buf, name, int(data[name]))
        buf.rng.bit_generator.state = json.loads(str(data["rng"]))
        return buf

"""orbit_trainer: replay buffer, OU noise, and the MPC-distilled DDPG update."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from orbit_policy.checkpoint import load_training_state, save_training_state
from orbit_policy.config import PolicyConfig
from orbit_trainer import (
    DDPGAgent,
    DDPGConfig,
    OUNoise,
    ReplayBatch,
    ReplayBuffer,
    SequenceBatch,
)
from orbit_trainer.config import TrainConfig

SHAPE = (4, 4, 3)  # tiny frames for buffer tests


LAG_KEYS = ("image", "shot_lag")
"""What the buffer tests store: the image and one vector key."""


def image(fid: int, episode: int = 0) -> np.ndarray:
    """A frame whose pixels encode its id and episode."""
    f = np.zeros(SHAPE, dtype=np.uint8)
    f[0, 0] = (fid % 256, fid // 256, episode % 256)
    return f


def frame(fid: int, episode: int = 0) -> dict[str, np.ndarray]:
    """The observation of frame ``fid``: its image and shot lag."""
    return {"image": image(fid, episode), "shot_lag": np.array([lag_of(fid)], np.float32)}


def fid(f: np.ndarray) -> int:
    return int(f[..., 0, 0, 0]) + 256 * int(f[..., 0, 0, 1])


def lag_of(fid: int) -> float:
    """The shot lag stored with frame ``fid`` in these tests."""
    return float(np.float32(fid * 1e-3))


def fill(buf: ReplayBuffer, n_steps: int, max_len: int, seed: int = 0) -> list[dict]:
    """Random-length episodes; returns one record per step, indexed by step id."""
    rng = np.random.default_rng(seed)
    ref: list[dict] = []
    next_fid, episode = 0, 0
    while len(ref) < n_steps:
        length = int(rng.integers(1, max_len + 1))
        obs_id = next_fid
        buf.start_episode(frame(obs_id, episode))
        next_fid += 1
        for t in range(length):
            step, nxt = len(ref), next_fid
            next_fid += 1
            end = t == length - 1
            term = end and rng.random() < 0.5
            trunc = end and not term
            buf.add(np.array([step, 0, 0]), np.array([0, step, 0]), float(step),
                    frame(nxt, episode), term, trunc)
            ref.append(dict(obs=obs_id, next=nxt, term=term, trunc=trunc, episode=episode, t=t))
            obs_id = nxt
        episode += 1
    return ref


@pytest.mark.parametrize(("capacity", "max_len"), [(25, 7), (30, 80), (1000, 9)])
def test_buffer_next_obs_by_index(capacity: int, max_len: int) -> None:
    buf = ReplayBuffer(capacity, SHAPE, seed=0, keys=LAG_KEYS)
    ref = fill(buf, 300, max_len)
    n = capacity + 1
    stored = sorted(int(buf.actions[i, 0]) for i in np.flatnonzero(buf.valid))
    assert len(buf) == len(stored) <= capacity
    assert stored == list(range(len(ref) - len(buf), len(ref)))  # the newest transitions
    for i in np.flatnonzero(buf.valid):
        r = ref[int(buf.actions[i, 0])]
        img = buf.obs["image"]
        assert fid(img[i]) == r["obs"] and fid(img[(i + 1) % n]) == r["next"]
        assert (buf.terminated[i], buf.truncated[i]) == (r["term"], r["trunc"])
        assert buf.mpc_actions[i, 1] == buf.actions[i, 0] == buf.rewards[i]
    batch = buf.sample(200)
    assert isinstance(batch, ReplayBatch) and batch.obs["image"].dtype == torch.uint8
    assert set(batch.obs) == set(batch.next_obs) == set(LAG_KEYS)
    for k in range(200):
        r = ref[int(batch.actions[k, 0])]
        assert fid(batch.obs["image"][k].numpy()) == r["obs"]
        assert fid(batch.next_obs["image"][k].numpy()) == r["next"]
        assert batch.terminated[k].item() == float(r["term"])  # truncated -> 0: bootstrap
        assert batch.mpc_actions[k, 1] == batch.actions[k, 0]
        assert (batch.obs["shot_lag"][k, 0].item(), batch.next_obs["shot_lag"][k, 0].item()) == (
            lag_of(r["obs"]), lag_of(r["next"]))


def test_buffer_terminated_and_truncated_kept_apart() -> None:
    buf = ReplayBuffer(10, SHAPE, keys=LAG_KEYS)
    buf.start_episode(frame(0))
    buf.add(np.zeros(3), np.zeros(3), 1.0, frame(1), terminated=False, truncated=True)
    buf.start_episode(frame(2))
    buf.add(np.zeros(3), np.zeros(3), 1.0, frame(3), terminated=True, truncated=False)
    assert buf.truncated[[0, 2]].tolist() == [True, False]
    assert buf.terminated[[0, 2]].tolist() == [False, True]
    assert len(buf) == 2 and not buf.valid[1] and not buf.valid[3]  # final frames stored too
    assert fid(buf.obs["image"][1]) == 1 and fid(buf.obs["image"][3]) == 3


def test_buffer_misuse() -> None:
    buf = ReplayBuffer(10, SHAPE, keys=LAG_KEYS)
    with pytest.raises(RuntimeError, match="start_episode"):
        buf.add(np.zeros(3), np.zeros(3), 0.0, frame(1), False, False)
    with pytest.raises(ValueError, match="uint8"):
        buf.start_episode({**frame(0), "image": image(0).astype(np.float32)})
    with pytest.raises(ValueError, match="shot_lag"):
        buf.start_episode({"image": image(0)})  # a stored key is missing
    with pytest.raises(ValueError, match="observation dict"):
        buf.start_episode(image(0))
    with pytest.raises(ValueError, match="no transitions"):
        buf.sample(4)
    buf.start_episode(frame(0))
    with pytest.raises(ValueError, match="mpc_action"):
        buf.add(np.zeros(3), np.zeros(2), 0.0, frame(1), False, False)
    buf.add(np.zeros(3), np.zeros(3), 0.0, frame(1), False, False)
    buf.add(np.zeros(3), np.zeros(3), 0.0, frame(2), False, False)
    buf.start_episode(frame(3))  # abandoning an open episode truncates its last step
    assert buf.truncated[1] and not buf.terminated[1]
    buf.add(np.zeros(3), np.zeros(3), 0.0, frame(4), True, False)
    with pytest.raises(RuntimeError, match="start_episode"):  # the episode has ended
        buf.add(np.zeros(3), np.zeros(3), 0.0, frame(5), False, False)


def test_buffer_save_load_identical(tmp_path: Path) -> None:
    for capacity in (40, 500):  # wrapped ring and partly filled ring
        buf = ReplayBuffer(capacity, SHAPE, seed=3, keys=LAG_KEYS)
        fill(buf, 120, 9)
        buf.start_episode(frame(999))  # an open episode survives the round trip
        buf.add(np.ones(3), np.ones(3), 0.5, frame(1000), False, False)
        path = tmp_path / f"buf{capacity}.npz"
        buf.save(path)
        back = ReplayBuffer.load(path)
        assert back.keys == buf.keys == LAG_KEYS
        for key in LAG_KEYS:
            assert np.array_equal(back.obs[key], buf.obs[key]), key
        for name in ("actions", "mpc_actions", "rewards", "terminated", "truncated", "valid",
                     "episode"):
            assert np.array_equal(getattr(back, name), getattr(buf, name)), name
        for name in ("head", "size", "count", "cur", "current_episode", "next_episode"):
            assert getattr(back, name) == getattr(buf, name), name
        for b in (buf, back):
            b.add(np.ones(3), np.ones(3), 0.5, frame(1001), False, True)
        a, c = buf.sample(32), back.sample(32)  # same RNG state -> same batch
        for x, y in zip(a, c, strict=True):
            pairs = [(x[k], y[k]) for k in x] if isinstance(x, dict) else [(x, y)]
            assert all(torch.equal(u, v) for u, v in pairs)
    image_only = ReplayBuffer(8, SHAPE)
    image_only.start_episode(frame(0))  # keys it does not store are not looked at
    image_only.save(tmp_path / "image.npz")
    assert set(ReplayBuffer.load(tmp_path / "image.npz").obs) == {"image"}
    with pytest.raises(ValueError, match="finite"):
        buf.start_episode({**frame(1002), "shot_lag": np.array([np.inf], np.float32)})
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04 not a zip")
    from orbit_policy.checkpoint import CheckpointError

    with pytest.raises(CheckpointError):
        ReplayBuffer.load(tmp_path / "bad.npz")


OLD_BUFFER = Path(__file__).parent / "data" / "buffer_v2.npz"
"""Written by the code before per-key storage (``git show b2dfc86:orbit_trainer/buffer.py``):
capacity 12, (4, 4, 3) frames filled with their number v, shot lag 0.1 v, episodes of 3, 5
and 6 steps (the ring wrapped), action (v + 1, 0, 0) from frame v."""


def test_an_old_buffer_loads_per_key(tmp_path: Path) -> None:
    old = ReplayBuffer.load(OLD_BUFFER)
    assert old.keys == LAG_KEYS and old.obs["shot_lag"].shape == (13, 1)
    assert (len(old), old.head, old.size) == (11, 4, 13)
    values = old.obs["image"][:, 0, 0, 0].astype(np.float32)
    np.testing.assert_allclose(old.obs["shot_lag"][:, 0], 0.1 * values, rtol=1e-6)
    for i in np.flatnonzero(old.valid):  # next obs by index, as before
        assert old.actions[i, 0] == values[(i + 1) % 13] == values[i] + 1
    batch = old.sample(16)
    np.testing.assert_allclose(batch.next_obs["shot_lag"][:, 0], 0.1 * batch.actions[:, 0],
                               rtol=1e-6)
    with np.load(OLD_BUFFER) as z:  # a version-1 file (no shot lags) loads with zero lags
        v1 = {k: z[k] for k in z.files if k != "shot_lag"}
    np.savez(tmp_path / "v1.npz", **{**v1, "format": np.array("orbit-replay/1")})
    first = ReplayBuffer.load(tmp_path / "v1.npz")
    assert np.array_equal(first.obs["image"], old.obs["image"])
    assert not first.obs["shot_lag"].any()
    old.save(tmp_path / "v3.npz")  # and is written back in the current version
    with np.load(tmp_path / "v3.npz") as z:
        assert str(z["format"]) == "orbit-replay/3" and "obs.shot_lag" in z.files


@pytest.mark.parametrize(("capacity", "max_len"), [(60, 12), (400, 30)])
def test_sequences_never_cross_episodes(capacity: int, max_len: int) -> None:
    buf = ReplayBuffer(capacity, SHAPE, seed=1, keys=LAG_KEYS)
    ref = fill(buf, 500, max_len, seed=2)
    oldest = len(ref) - len(buf)
    seq_len, burn_in = 5, 3
    b = buf.sample_sequences(300, seq_len, burn_in)
    assert isinstance(b, SequenceBatch)
    img = b.obs["image"]
    assert img.shape == (300, seq_len + burn_in + 1, *SHAPE) and b.mask.shape == (300, 8)
    for row in range(300):
        steps = b.actions[row, :, 0].long().tolist()
        mask = b.mask[row].tolist()
        episode = ref[steps[0]]["episode"]
        assert all(ref[s]["episode"] == episode for s in steps)
        assert {int(f[0, 0, 2]) for f in img[row].numpy()} == {episode % 256}
        k = len(set(steps))  # distinct real steps, then the last one repeated as padding
        assert steps[:k] == list(range(steps[0], steps[0] + k)) and set(steps[k:]) <= {steps[k - 1]}
        for i in range(k):
            assert fid(img[row, i].numpy()) == ref[steps[i]]["obs"]
            assert fid(img[row, i + 1].numpy()) == ref[steps[i]]["next"]
        for i in range(img.shape[1]):  # every frame carries its own shot lag
            assert b.obs["shot_lag"][row, i, 0].item() == lag_of(fid(img[row, i].numpy()))
        first = mask.index(1.0)
        assert first == burn_in or ref[steps[0]]["t"] == 0 or steps[0] == oldest
        on = [i for i, m in enumerate(mask) if m]
        assert on == list(range(first, first + len(on))) and 1 <= len(on) <= seq_len
        assert max(on) < k
        if len(on) < seq_len:  # cut short only by the episode's end
            assert ref[steps[max(on)]]["term"] or ref[steps[max(on)]]["trunc"]
        assert b.terminated[row, max(on)].item() == float(ref[steps[max(on)]]["term"])


@pytest.mark.parametrize(("capacity", "max_len", "seq_len"),
                         [(60, 12, 20), (400, 30, 10), (1000, 200, 150), (50, 600, 80)])
def test_sequences_from_start_train_the_whole_history(capacity: int, max_len: int,
                                                      seq_len: int) -> None:
    buf = ReplayBuffer(capacity, SHAPE, seed=3, keys=LAG_KEYS)
    ref = fill(buf, 600, max_len, seed=4)  # long episodes: several look-backs, or the whole ring
    oldest = len(ref) - len(buf)
    b = buf.sample_sequences(200, seq_len, burn_in=5, from_start=True)
    trained, longest = [], 0
    for row in range(200):
        steps = b.actions[row, :, 0].long().tolist()
        s0 = steps[0]
        assert ref[s0]["t"] == 0 or s0 == oldest  # the episode's first stored step
        stored = sum(1 for i in range(s0, len(ref)) if ref[i]["episode"] == ref[s0]["episode"])
        on = [i for i, m in enumerate(b.mask[row].tolist()) if m]
        assert on == list(range(min(seq_len, stored)))  # trained from the first step, no burn-in
        for i in on:
            assert steps[i] == s0 + i
            assert fid(b.obs["image"][row, i].numpy()) == ref[s0 + i]["obs"]
            assert fid(b.obs["image"][row, i + 1].numpy()) == ref[s0 + i]["next"]
        trained.append(len(on))
        longest = max(longest, stored)
    assert b.mask.shape[1] == max(trained) and b.obs["image"].shape[1] == max(trained) + 1
    assert max(trained) == min(seq_len, longest)


def test_ou_noise_statistics_and_state() -> None:
    ou = OUNoise(3, theta=0.15, sigma=0.0, seed=0)
    ou.x[:] = 1.0
    xs = np.array([ou.sample()[0] for _ in range(10)])
    np.testing.assert_allclose(xs, 0.85 ** np.arange(1, 11), rtol=1e-6)  # mean reversion
    ou.reset()
    assert np.all(ou.x == 0)

    ou = OUNoise(3, theta=0.15, sigma=0.2, seed=42)
    x = np.array([ou.sample() for _ in range(40_000)])
    assert np.all(np.abs(x.mean(0)) < 0.05)
    np.testing.assert_allclose(x.std(0), ou.stationary_std, rtol=0.1)
    lag1 = np.mean([np.corrcoef(x[:-1, j], x[1:, j])[0, 1] for j in range(3)])
    assert abs(lag1 - 0.85) < 0.02

    a, b = OUNoise(seed=7), OUNoise(seed=7)
    np.testing.assert_array_equal([a.sample() for _ in range(5)], [b.sample() for _ in range(5)])
    assert not np.allclose(OUNoise(seed=8).sample(), OUNoise(seed=9).sample())
    c = OUNoise(seed=0)
    c.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(a.sample(), c.sample())


def test_ddpg_config_validation() -> None:
    assert DDPGConfig(distill_lambda=0.0).baseline and not DDPGConfig().baseline
    for field, value in [("gamma", 1.0), ("tau", 0.0), ("batch_size", 0), ("actor_lr", -1.0),
                         ("distill_lambda", -0.1), ("distill_decay", 1.5), ("ou_theta", 2.0),
                         ("grad_clip", 0.0), ("learning_starts", -1), ("q_filter", 1)]:
        with pytest.raises(ValueError, match=field):
            DDPGConfig(**{field: value})
    for field, value in [("episodes", -1), ("eval_every", 0), ("checkpoint_every", 1.5),
                         ("torch_threads", True)]:
        with pytest.raises(ValueError, match=field):
            TrainConfig(**{field: value})


# --- the update ----------------------------------------------------------------------------

TINY = PolicyConfig(image_size=36, hidden=64)
HIGH = torch.tensor(TINY.action_high)


def random_batch(n: int, size: int = 36, seed: int = 0, **fields) -> ReplayBatch:
    g = torch.Generator().manual_seed(seed)
    img = lambda: torch.randint(0, 256, (n, size, size, 3), dtype=torch.uint8, generator=g)  # noqa: E731
    act = lambda: (torch.rand(n, 3, generator=g) * 2 - 1) * HIGH  # noqa: E731
    lag = lambda: (torch.rand(n, 1, generator=g) * 2 - 1) * math.pi  # noqa: E731
    base = dict(obs={"image": img(), "shot_lag": lag()}, actions=act(), mpc_actions=act(),
                rewards=torch.randn(n, generator=g),
                next_obs={"image": img(), "shot_lag": lag()}, terminated=torch.zeros(n))
    return ReplayBatch(**{**base, **fields})


def image_batch(obs: torch.Tensor, actions: torch.Tensor, mpc_actions: torch.Tensor,
                rewards: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor,
                ) -> ReplayBatch:
    """A batch of image-only observations."""
    return ReplayBatch({"image": obs}, actions, mpc_actions, rewards, {"image": next_obs},
                       terminated)


def test_update_reports_every_term() -> None:
    out = DDPGAgent(TINY, DDPGConfig(q_filter=True, normalise_q=True)).update(random_batch(8))
    assert set(out) == {"critic_loss", "actor_q_loss", "distill_loss", "actor_loss", "q_mean",
                        "target_q_mean", "lambda", "q_filter_share", "q_scale"}
    assert all(isinstance(v, float) and np.isfinite(v) for v in out.values())
    expected = out["actor_q_loss"] / out["q_scale"] + out["lambda"] * out["distill_loss"]
    assert out["actor_loss"] == pytest.approx(expected)
    assert out["q_scale"] >= abs(out["actor_q_loss"])  # mean |Q| >= |mean Q|


def test_q_normalisation_only_balances_distillation() -> None:
    """TD3+BC scaling: the actor's step does not depend on the scale of Q when lambda > 0;
    the baseline (lambda = 0) keeps the plain -Q loss."""
    b = random_batch(8)
    baseline = DDPGConfig(distill_lambda=0.0, normalise_q=True)
    assert DDPGAgent(TINY, baseline).update(b)["q_scale"] == 1.0
    grads = []
    for bias in (2.0, 200.0):  # mean |Q| above the floor of 1
        agent = DDPGAgent(TINY, DDPGConfig(normalise_q=True), seed=3)
        with torch.no_grad():
            agent.critic.mlp[-1].weight.mul_(bias)
            agent.critic.mlp[-1].bias.fill_(bias)
        agent.update(b)
        grads.append(torch.cat([p.grad.flatten() for p in agent.actor.mlp.parameters()]))
    assert torch.allclose(grads[0], grads[1], rtol=1e-3, atol=1e-7)


def test_td_target_terminated_vs_truncated() -> None:
    agent = DDPGAgent(TINY, DDPGConfig(gamma=0.9, distill_lambda=0.0), seed=1)
    with torch.no_grad():
        for critic in (agent.critic, agent.critic_target):
            critic.mlp[-1].bias.fill_(5.0)  # Q' ~ 5, so bootstrapping is visible
    b = random_batch(4, rewards=torch.tensor([1.0, 2.0, 3.0, 4.0]),
                     terminated=torch.tensor([1.0, 0.0, 1.0, 0.0]))
    with torch.no_grad():
        q_next, _ = agent.critic_target(b.next_obs, agent.actor_target(b.next_obs)[0])
        q, _ = agent.critic(b.obs, b.actions)
    y = torch.tensor([1.0, 2.0 + 0.9 * q_next[1], 3.0, 4.0 + 0.9 * q_next[3]])  # by hand
    assert q_next.min() > 4.0 and q_next.max() < 6.0
    out = agent.update(b)
    assert out["target_q_mean"] == pytest.approx(y.mean().item(), rel=1e-5)
    assert out["critic_loss"] == pytest.approx(((q - y) ** 2).mean().item(), rel=1e-5)
    assert out["q_mean"] == pytest.approx(q.mean().item(), rel=1e-5)
    all_terminal = random_batch(4, seed=3, terminated=torch.ones(4))
    assert agent.update(all_terminal)["target_q_mean"] == pytest.approx(
        all_terminal.rewards.mean().item(), rel=1e-5)


def test_bandit_critic_learns_reward_and_actor_moves_to_argmax() -> None:
    """1-step episodes (terminated), r(a) known: Q -> r and mu(o) -> argmax r (no teacher)."""
    torch.manual_seed(0)
    cfg = DDPGConfig(critic_lr=1e-2, distill_lambda=0.0, batch_size=32)
    agent = DDPGAgent(TINY, cfg, seed=0)
    best = torch.tensor([0.5, -0.4, 0.3])  # argmax, normalised units
    obs = {"image": random_batch(1).obs["image"].expand(32, -1, -1, -1).contiguous()}

    def reward(a: torch.Tensor) -> torch.Tensor:
        return 1.0 - ((a / HIGH - best) ** 2).sum(-1)

    def distance() -> float:
        with torch.no_grad():
            return (agent.actor({"image": obs["image"][:1]})[0][0] / HIGH - best).norm().item()

    start = distance()
    for _ in range(300):
        a = (torch.rand(32, 3) * 2 - 1) * HIGH
        agent.update(ReplayBatch(obs, a, torch.zeros(32, 3), reward(a), obs, torch.ones(32)))
    a = (torch.rand(32, 3) * 2 - 1) * HIGH
    with torch.no_grad():
        q, _ = agent.critic(obs, a)
    assert (q - reward(a)).abs().mean().item() < 0.15 * reward(a).std().item()
    assert distance() < 0.5 * start


def test_distillation_enters_the_actor_gradient() -> None:
    b = random_batch(16, seed=4)
    grads, critics = {}, {}
    for lam in (0.0, 0.5):  # -Q as is, so that the two losses differ by lambda * l only
        agent = DDPGAgent(TINY, DDPGConfig(distill_lambda=lam), seed=0)
        out = agent.update(b)
        assert out["lambda"] == lam
        grads[lam] = [p.grad.clone() for p in agent.actor_params]
        critics[lam] = [p.detach().clone() for p in agent.critic.parameters()]
    fresh = DDPGAgent(TINY, DDPGConfig(), seed=0)
    mu, _ = fresh.actor(b.obs)
    distill = F.mse_loss(mu / HIGH, b.mpc_actions / HIGH)  # l of eq. 7
    expected = torch.autograd.grad(distill, fresh.actor_params)
    assert any(not torch.allclose(g0, g1) for g0, g1 in zip(grads[0.0], grads[0.5], strict=True))
    for g0, g1, g in zip(grads[0.0], grads[0.5], expected, strict=True):
        torch.testing.assert_close(g1 - g0, 0.5 * g, atol=1e-6, rtol=1e-4)
    for c0, c1 in zip(critics[0.0], critics[0.5], strict=True):  # lambda never touches theta^Q
        assert torch.equal(c0, c1)


def test_zero_critic_actor_moves_to_teacher() -> None:
    target = torch.tensor([0.6, -0.5, 0.4]) * HIGH
    b = random_batch(32, seed=5, mpc_actions=target.expand(32, 3), rewards=torch.zeros(32),
                     terminated=torch.ones(32))
    agent = DDPGAgent(TINY, DDPGConfig(actor_lr=1e-3, distill_lambda=1.0), seed=0)
    with torch.no_grad():
        for critic in (agent.critic, agent.critic_target):
            critic.mlp[-1].weight.zero_()
            critic.mlp[-1].bias.zero_()
    first = agent.update(b)
    assert first["actor_q_loss"] == 0.0 and first["critic_loss"] == 0.0
    for _ in range(50):
        last = agent.update(b)
    assert last["actor_q_loss"] == 0.0  # the critic stayed at zero: only distillation acts
    assert last["distill_loss"] < 0.1 * first["distill_loss"]


def test_q_filter_share() -> None:
    agent = DDPGAgent(TINY, DDPGConfig(q_filter=True), seed=0)
    lin1, lin2 = agent.critic.mlp[0], agent.critic.mlp[-1]
    ax = lin1.in_features - 3  # the normalised a_x input of the critic MLP
    with torch.no_grad():  # Q(o, a) = a_x / high_x exactly
        for p in (lin1.weight, lin1.bias, lin2.weight, lin2.bias):
            p.zero_()
        lin1.weight[0, ax], lin1.weight[1, ax] = 1.0, -1.0
        lin2.weight[0, 0], lin2.weight[0, 1] = 1.0, -1.0
    b = random_batch(64, seed=6)
    with torch.no_grad():
        mu, _ = agent.actor(b.obs)
    expected = (b.mpc_actions[:, 0] > mu[:, 0]).float().mean().item()
    assert 0.2 < expected < 0.8
    assert agent.update(b)["q_filter_share"] == pytest.approx(expected)
    assert DDPGAgent(TINY, DDPGConfig(), seed=0).update(b)["q_filter_share"] == 1.0


def test_act_bounds_noise_and_recurrent_state() -> None:
    agent = DDPGAgent(PolicyConfig(image_size=36, recurrent="gru", hidden=16),
                      DDPGConfig(ou_sigma=5.0), seed=0)
    obs = {"image": random_batch(1).obs["image"][0].numpy()}
    agent.reset_episode()
    a0 = agent.act(obs, noise=False)
    assert a0.shape == (3,) and a0.dtype == np.float32
    assert not np.allclose(agent.act(obs, noise=False), a0)  # the GRU state moved on
    agent.reset_episode()
    np.testing.assert_array_equal(agent.act(obs, noise=False), a0)
    noisy = np.array([agent.act(obs) for _ in range(50)])
    assert np.all(np.abs(noisy) <= HIGH.numpy()) and np.any(np.abs(noisy) == HIGH.numpy())


def test_shared_encoder_trained_by_critic_only() -> None:
    agent = DDPGAgent(PolicyConfig(image_size=36, shared_encoder=True), DDPGConfig(), seed=0)
    enc = {id(p) for p in agent.critic.encoder.parameters()}
    assert agent.actor.encoder is agent.critic.encoder
    assert agent.actor_target.encoder is agent.critic_target.encoder
    assert not enc & {id(p) for g in agent.actor_opt.param_groups for p in g["params"]}
    before = [p.detach().clone() for p in agent.actor_target.encoder.parameters()]
    agent.update(random_batch(8))
    after = list(agent.actor_target.encoder.parameters())
    for p0, p1, p in zip(before, after, agent.critic.encoder.parameters(), strict=True):
        torch.testing.assert_close(p1, p0 + 0.005 * (p - p0))  # soft-updated exactly once


@pytest.mark.parametrize("kind", ["gru", "lstm"])
def test_recurrent_update_ignores_masked_padding(kind: str) -> None:
    pc = PolicyConfig(image_size=36, recurrent=kind, hidden=16)
    buf = ReplayBuffer(100, (36, 36, 3), seed=0)
    rng = np.random.default_rng(0)
    for _ in range(6):
        buf.start_episode({"image": rng.integers(0, 256, (36, 36, 3), dtype=np.uint8)})
        for t in range(5):
            buf.add(rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), rng.normal(),
                    {"image": rng.integers(0, 256, (36, 36, 3), dtype=np.uint8)}, t == 4, False)
    b = buf.sample_sequences(8, seq_len=4, burn_in=2)
    steps = torch.arange(b.mask.shape[1])
    last_trained = (b.mask * steps).max(1).values
    after = steps > last_trained[:, None]  # padding (and real steps) after the trained part
    assert after.any()
    frames_after = torch.arange(b.obs["image"].shape[1]) > last_trained[:, None] + 1
    changed = b._replace(
        obs={"image": torch.where(frames_after[..., None, None, None], 0, b.obs["image"])},
        actions=torch.where(after[..., None], 0.0, b.actions),
        mpc_actions=torch.where(after[..., None], 0.0, b.mpc_actions),
        rewards=torch.where(after, 100.0, b.rewards),
        terminated=torch.where(after, 1.0 - b.terminated, b.terminated),
    )
    outs = [DDPGAgent(pc, DDPGConfig(), seed=0).update(x) for x in (b, changed)]
    assert outs[0] == pytest.approx(outs[1])
    single = DDPGAgent(pc, DDPGConfig(), seed=0).update(buf.sample(8))  # a window of length 1
    assert np.isfinite(single["critic_loss"])


def test_resume_from_training_state(tmp_path: Path) -> None:
    cfg = DDPGConfig(distill_decay=0.9)
    agent = DDPGAgent(TINY, cfg, seed=0)
    for s in range(3):
        agent.update(random_batch(8, seed=s))
        agent.act({"image": random_batch(1).obs["image"][0].numpy()})
    save_training_state(tmp_path / "state.pt", {"agent": agent.state_dict()})
    resumed = DDPGAgent(TINY, cfg, seed=123)
    resumed.load_state_dict(load_training_state(tmp_path / "state.pt")["agent"])
    b = random_batch(8, seed=9)
    assert resumed.update(b) == agent.update(b)
    for p, q in zip(agent.nets.parameters(), resumed.nets.parameters(), strict=True):
        assert torch.equal(p, q)
    obs = {"image": random_batch(1).obs["image"][0].numpy()}
    np.testing.assert_array_equal(agent.act(obs), resumed.act(obs))
    assert resumed.distill_lambda == pytest.approx(0.9**4)


def test_smoke_distillation_learns_teacher_mapping() -> None:
    """300 updates on a fixed batch: the actor fits a fixed image -> a_MPC teacher."""
    torch.manual_seed(0)
    n = 32
    colour = torch.rand(n, 3)
    noise = torch.randint(-20, 21, (n, 36, 36, 3))
    obs = (colour[:, None, None] * 215 + 20 + noise).clamp(0, 255).to(torch.uint8)
    teacher = (colour * 1.6 - 0.8) * HIGH  # fixed mapping: mean colour -> velocity
    batch = image_batch(obs, (torch.rand(n, 3) * 2 - 1) * HIGH, teacher, torch.zeros(n),
                        obs.roll(1, 0), torch.zeros(n))
    agent = DDPGAgent(TINY, DDPGConfig(actor_lr=3e-4, distill_lambda=1.0), seed=0)
    first = agent.update(batch)["distill_loss"]
    for _ in range(300):
        last = agent.update(batch)["distill_loss"]
    assert last < first / 20


def test_update_rounds_follow_learning_starts_and_train_every() -> None:
    from orbit_trainer.loop import update_agent

    cfg = DDPGConfig(batch_size=4, learning_starts=6, train_every=3, updates_per_step=2)
    agent = DDPGAgent(TINY, cfg, seed=0)
    buf = ReplayBuffer(100, (TINY.image_size, TINY.image_size, 3), seed=0)
    rng = np.random.default_rng(0)
    img = lambda: rng.integers(0, 256, buf.obs_shape, dtype=np.uint8)  # noqa: E731
    buf.start_episode({"image": img()})
    ran = []
    for step in range(1, 13):
        buf.add(np.zeros(3), np.zeros(3), 0.0, {"image": img()}, False, False)
        updates = update_agent(agent, buf, cfg, step)
        if updates:
            ran.append(step)
            assert len(updates) == 2  # updates_per_step, each update's losses
    assert ran == [6, 9, 12]  # from learning_starts on, every third step
    assert agent.num_updates == 2 * len(ran)


def test_distillation_learns_a_teacher_that_follows_the_shot_lag() -> None:
    """One image, a teacher action that is a function of the lag alone: the actor that takes
    the lag fits it; the image-only one cannot do better than the mean action."""
    torch.manual_seed(0)
    n = 32
    obs = torch.full((n, 36, 36, 3), 128, dtype=torch.uint8)
    lag = (torch.rand(n) * 2 - 1) * math.pi
    teacher = torch.stack((torch.cos(lag), torch.sin(lag), torch.zeros(n)), 1) * HIGH * 0.8
    o = {"image": obs, "shot_lag": lag[:, None]}
    batch = ReplayBatch(o, teacher, teacher, torch.zeros(n), o, torch.zeros(n))
    last = {}
    for shot_lag in (True, False):
        cfg = dataclasses.replace(TINY, inputs=LAG_KEYS if shot_lag else ("image",))
        agent = DDPGAgent(cfg, DDPGConfig(actor_lr=1e-3, distill_lambda=1.0), seed=0)
        for _ in range(150):
            last[shot_lag] = agent.update(batch)["distill_loss"]
    assert last[True] < 0.1 * last[False]


def test_a_policy_box_other_than_the_scenes_velocity_limit_is_a_config_error(tmp_path):
    """The running subject's scene allows 6 m/s: the default 3 m/s policy box would refuse
    the teacher's faster labels; the error names both, and the matching box trains."""
    from orbit_trainer.config import ConfigError
    from orbit_trainer.loop import Trainer

    scene = str(Path(__file__).resolve().parents[1] / "orbit_sim/scenes/shots/orbit/running.toml")
    cfg, ddpg = TrainConfig(scene=scene, out=str(tmp_path)), DDPGConfig(buffer_size=100)
    with pytest.raises(ConfigError, match=r"action_high \(3.0, 3.0, 1.5\) differs from .*"
                                          r"velocity_limit \(6.0, 6.0, 1.5\)"):
        Trainer(cfg, ddpg, PolicyConfig())
    trainer = Trainer(cfg, ddpg, PolicyConfig(action_high=(6.0, 6.0, 1.5)))
    assert trainer.eval_env.action_space.high.tolist() == [6.0, 6.0, 1.5]


def test_the_training_teacher_keeps_the_teacher_margin_from_the_boxes(tmp_path):
    """--teacher-margin reaches the training teacher's MPC (and only the teacher: the env is
    the scene's): on a long approach with a box on the line in, the teacher with 0.5 m more
    margin passes the box farther away."""
    from orbit_sim.rollout import run_episode
    from orbit_sim.scene import load_scene
    from orbit_trainer.loop import collection_env

    scene = str(Path(__file__).resolve().parents[1] / "orbit_sim/scenes/suite/approach.toml")
    clearance = {}
    for margin in (0.0, 0.5):
        cfg = TrainConfig(scene=scene, out=str(tmp_path), teacher_margin=margin)
        env, teacher = collection_env(cfg, load_scene(scene))
        assert teacher.cfg.sphere_margin == margin and env.scene.sphere_margin == 0.2
        result = run_episode(env, teacher, (-6.4446, 4.0146))
        clearance[margin] = result.metrics["min_clearance_m"]
        env.close()
    assert clearance[0.5] > clearance[0.0] + 0.2, clearance
    with pytest.raises(ValueError, match="teacher_margin must be >= 0"):
        TrainConfig(teacher_margin=-0.1)

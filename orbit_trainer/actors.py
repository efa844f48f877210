"""``orbit train --actors N``: N rollout actors on Ray feeding one learner (Ape-X style).

Each actor (:class:`RolloutActor`, one Ray actor process) owns an OrbitEnv, an MPC teacher
and an acting copy of the actor net with its own OU noise. Asked for a chunk, it collects up
to ``ScaleConfig.chunk_steps`` steps of Algorithm 1's collection (the same
:func:`~orbit_trainer.loop.collect_step` as the single loop: a_t = mu(o_t) + N_t, a_MPC(s_t),
env step) with the weights the call carries, and returns them with their a_MPC labels.

The learner (:class:`ActorTrainer`) is :class:`~orbit_trainer.loop.Trainer` with the
collection replaced: it owns the ReplayBuffer and the DDPGAgent, and runs the same
:func:`~orbit_trainer.loop.update_agent` after every collected step (the replay ratio of
DDPGConfig, as in the single loop). Resume, logs, evaluation and checkpoints are the
Trainer's. The protocol:

- every actor always has one chunk request in flight; the learner takes the chunks in a fixed
  round-robin order, sends the actor its next request at once (so the actor collects while
  the learner updates), then runs the chunk's updates;
- every ``broadcast_every`` updates the learner ``ray.put``s the actor's weights; each request
  carries the latest ones;
- chunks are held per actor until their episode ends, and the whole episode then goes into the
  buffer (so the buffer's episodes never interleave, and an episode is stored or not at all);
- an actor that dies is restarted by Ray (``max_restarts``); its partial episode is dropped
  and counted (``dropped_episodes``, ``dropped_steps`` in episodes.csv). One death more stops
  the run, which its last checkpoint resumes.

Seeds: the k-th episode actor i starts resets its env and reseeds its noise with
``episode_seed(seed, i, session, k)`` (``session``: the episode a (resumed) run started at),
so given the seed and N the runs are repeatable: the round-robin order and the broadcast
points depend only on the learner's own counts, never on timing. Actor deaths break that.
"""

from __future__ import annotations

import logging
import os
import time
import uuid
from typing import Any, NamedTuple

import numpy as np
import ray
import torch
from ray.exceptions import ActorDiedError, ActorUnavailableError, RayActorError
from torch import Tensor

from orbit_policy.config import PolicyConfig
from orbit_trainer.config import DDPGConfig, ScaleConfig, TrainConfig
from orbit_trainer.ddpg import DDPGAgent
from orbit_trainer.loop import (
    EpisodeStats,
    LossLog,
    Step,
    Trainer,
    collect_step,
    collection_env,
    run_scene,
    update_agent,
)

log = logging.getLogger(__name__)

SCALE_KEYS = ("dropped_episodes", "dropped_steps", "actor_restarts")
"""Columns episodes.csv gains with actors."""
RETRY_S = 0.2
"""Pause before a request is sent again to an actor Ray reports unavailable (restarting)."""
RESTART_TIMEOUT_S = 300.0
"""How long an actor's requests may keep failing (a restart takes seconds) before the run
stops."""


def episode_seed(seed: int, actor: int, session: int, k: int) -> int:
    """Reset and noise seed of the ``k``-th episode actor ``actor`` starts in the session that
    began at episode ``session`` of a run of seed ``seed``."""
    return int(np.random.SeedSequence([seed, actor, session, k]).generate_state(1)[0])


class Chunk(NamedTuple):
    """Consecutive steps of one actor episode."""

    seed: int  # the episode's seed: which episode the steps belong to
    instance: str  # of the actor process: it changes when Ray restarts the actor
    steps: list[Step]
    stats: EpisodeStats | None  # the whole episode's, on its last chunk; None before
    teacher_fallbacks: int  # MPC fallbacks during the chunk


class RolloutActor:
    """One rollout actor: env, MPC teacher and a noisy acting actor net (run as a Ray actor)."""

    def __init__(self, cfg: TrainConfig, ddpg: DDPGConfig, policy: PolicyConfig) -> None:
        torch.set_num_threads(1)
        self.env, self.teacher = collection_env(cfg, run_scene(cfg), policy.shots or None)
        self.agent = DDPGAgent(policy, ddpg)  # acts only: its weights come from the learner
        self.instance = uuid.uuid4().hex
        self.version = -1
        self.seed: int | None = None  # of the open episode
        self.obs: Any = None
        self.info: dict[str, Any] = {}
        self.stats = EpisodeStats()

    def collect(self, weights: dict[str, Tensor], version: int, seed: int, max_steps: int,
                fresh: bool = False) -> Chunk:
        """Up to ``max_steps`` steps of the open episode, or of a new one of seed ``seed``
        (always with ``fresh``: the learner lost a chunk of the open one), acting with
        ``weights`` (loaded when ``version`` is new)."""
        if version != self.version:
            self.agent.actor.load_state_dict(weights)
            self.version = version
        if self.seed is None or fresh:
            self.seed = seed
            self.obs, self.info = self.env.reset(seed=seed)
            self.teacher.reset()
            self.agent.reset_episode()
            self.agent.noise.reseed(seed)
            self.stats = EpisodeStats()
        fallbacks = self.teacher.mpc.stats.get("fallbacks", 0)
        steps: list[Step] = []
        done = False
        while len(steps) < max_steps and not done:
            step, self.info = collect_step(self.agent, self.teacher, self.env, self.obs,
                                           self.info)
            self.stats.add(step, self.info)
            steps.append(step)
            self.obs = step.next_obs
            done = step.terminated or step.truncated
        chunk = Chunk(self.seed, self.instance, steps, self.stats if done else None,
                      self.teacher.mpc.stats.get("fallbacks", 0) - fallbacks)
        if done:
            self.seed = None
        return chunk


class ActorTrainer(Trainer):
    """The learner of ``orbit train --actors N``: see the module docstring."""

    collects_locally = False

    def __init__(self, cfg: TrainConfig, ddpg: DDPGConfig, policy: PolicyConfig,
                 scale: ScaleConfig) -> None:
        if scale.actors < 1:
            raise ValueError(f"ActorTrainer needs actors >= 1, got {scale.actors}")
        super().__init__(cfg, ddpg, policy, device=scale.device)
        self.scale = scale
        n = scale.actors
        self.actors: list[Any] = []
        self.inflight: list[Any] = [None] * n
        self.pending: list[list[Step]] = [[] for _ in range(n)]
        self.open_seed: list[int | None] = [None] * n
        self.started = [0] * n
        self.instance: list[str | None] = [None] * n
        self.failing_since: list[float | None] = [None] * n
        """When the actor's first request failed since its last chunk (None: none failed);
        while set, its requests start a new episode."""
        self.deaths = [0] * n
        """Restarts of each actor seen (a chunk from a new actor process)."""
        self.dropped_episodes = self.dropped_steps = 0
        self.restarts_before = 0
        """Actor restarts of the run before this session (its actors start afresh)."""
        self._received = 0
        self.fallbacks = [0] * n
        """MPC fallbacks in each actor's open episode (its chunks received so far)."""
        self._turn = 0
        self._session = 0
        self._weights: Any = None
        self._version = 0
        self._broadcast_at = 0
        self._owns_ray = False

    @property
    def collected_steps(self) -> int:
        """Env steps received from the actors (stored or dropped, or in an episode still open):
        they drive the update schedule."""
        return self._received

    # --- actors -----------------------------------------------------------------------

    def start_actors(self) -> None:
        """Join or start Ray, broadcast the current weights and start the actors, each with
        its first request in flight."""
        if not ray.is_initialized():
            local_cpus = None if self.scale.ray_address else max(os.cpu_count() or 1,
                                                                 self.scale.actors)
            ray.init(address=self.scale.ray_address, num_cpus=local_cpus,
                     include_dashboard=False)
            self._owns_ray = True
        self._session = self.episode
        self._received = self.env_steps
        self.broadcast()
        remote = ray.remote(num_cpus=1, max_restarts=self.scale.max_restarts)(RolloutActor)
        self.actors = [remote.remote(self.cfg, self.ddpg, self.policy)
                       for _ in range(self.scale.actors)]
        for i in range(self.scale.actors):
            self.submit(i)

    def broadcast(self) -> None:
        """Put the learner's actor weights (on the CPU) in the object store for the next
        requests."""
        weights = {k: v.detach().cpu() for k, v in self.agent.actor.state_dict().items()}
        self._weights = ray.put(weights)
        self._version += 1
        self._broadcast_at = self.agent.num_updates

    def offer(self, i: int) -> int:
        """The seed actor ``i`` starts its next episode with."""
        return episode_seed(self.cfg.seed, i, self._session, self.started[i])

    def submit(self, i: int) -> None:
        self.inflight[i] = self.actors[i].collect.remote(
            self._weights, self._version, self.offer(i), self.scale.chunk_steps,
            self.failing_since[i] is not None)

    def drop(self, i: int, why: str) -> None:
        """Forget actor ``i``'s partial episode (counted)."""
        self.dropped_episodes += 1
        self.dropped_steps += len(self.pending[i])
        log.warning("actor %d %s: its partial episode (%d steps received) is dropped (%d so "
                    "far)", i, why, len(self.pending[i]), self.dropped_episodes)
        self.pending[i] = []
        self.fallbacks[i] = 0
        self.open_seed[i] = None

    def receive(self, i: int) -> Chunk | None:
        """Actor ``i``'s chunk, its next request sent; None when the request failed (the
        actor died and is being restarted by Ray, or was unreachable), and then the next
        request starts a new episode. RuntimeError when the actor is dead for good (its
        constructor failed, or it died more than ``max_restarts`` times) or has not answered
        for RESTART_TIMEOUT_S."""
        try:
            chunk: Chunk = ray.get(self.inflight[i])
        except RayActorError as exc:
            now = time.monotonic()
            if self.failing_since[i] is None:
                self.failing_since[i] = now
                log.warning("actor %d: a request failed (%s); retrying", i, type(exc).__name__)
            dead = isinstance(exc, ActorDiedError) and (
                exc.actor_init_failed or self.deaths[i] >= self.scale.max_restarts)
            if dead or now - self.failing_since[i] > RESTART_TIMEOUT_S:
                raise RuntimeError(f"rollout actor {i} is lost after {self.deaths[i]} restarts "
                                   f"(max_restarts {self.scale.max_restarts}, "
                                   f"{type(exc).__name__}); resume from the last checkpoint"
                                   ) from exc
            if isinstance(exc, ActorUnavailableError):
                time.sleep(RETRY_S)
            self.submit(i)
            return None
        if self.instance[i] not in (None, chunk.instance):
            self.deaths[i] += 1
        self.instance[i] = chunk.instance
        if chunk.seed == self.offer(i):
            self.started[i] += 1
        if self.failing_since[i] is not None or self.open_seed[i] not in (None, chunk.seed):
            self.drop(i, "lost a request or was restarted")
        self.failing_since[i] = None
        self.open_seed[i] = None if chunk.stats else chunk.seed
        self.pending[i].extend(chunk.steps)
        self.fallbacks[i] += chunk.teacher_fallbacks
        self.submit(i)
        return chunk

    # --- the learner ------------------------------------------------------------------

    def run_episode(self) -> dict[str, Any]:
        """Take chunks (running the updates of their steps) until an actor's episode ends;
        store that episode and return its log row."""
        if not self.actors:
            self.start_actors()
        losses = LossLog()
        t0 = time.perf_counter()
        update_s = 0.0
        received = 0
        while True:
            i = self._turn
            self._turn = (i + 1) % len(self.actors)
            chunk = self.receive(i)
            if chunk is None:
                continue
            for _ in chunk.steps:
                self._received += 1
                received += 1
                u0 = time.perf_counter()
                losses.add(update_agent(self.agent, self.buffer, self.ddpg,
                                        self._received, self.agent.device))
                update_s += time.perf_counter() - u0
                if self.agent.num_updates - self._broadcast_at >= self.scale.broadcast_every:
                    self.broadcast()
            if chunk.stats is not None:
                break
        for j, step in enumerate(self.pending[i]):
            self.guard.store(self.buffer, *step, first=j == 0)
        self.pending[i] = []
        elapsed = time.perf_counter() - t0
        row = self.episode_row(chunk.stats, losses, elapsed, update_s, self.fallbacks[i])
        self.fallbacks[i] = 0
        row["steps_per_s"] = received / elapsed  # every actor's steps, not this episode's
        row.update(dropped_episodes=self.dropped_episodes, dropped_steps=self.dropped_steps,
                   actor_restarts=self.restarts_before + sum(self.deaths))
        return row

    def counters(self) -> dict[str, Any]:
        return {**super().counters(), "dropped_episodes": self.dropped_episodes,
                "dropped_steps": self.dropped_steps,
                "actor_restarts": self.restarts_before + sum(self.deaths)}

    def restore_counters(self, state: dict[str, Any]) -> None:
        super().restore_counters(state)
        self.dropped_episodes = int(state.get("dropped_episodes", 0))
        self.dropped_steps = int(state.get("dropped_steps", 0))
        self.restarts_before = int(state.get("actor_restarts", 0))

    def episode_fields(self) -> list[str]:
        return [*super().episode_fields(), *SCALE_KEYS]

    def close(self) -> None:
        """Stop the actors (and the Ray instance this trainer started), then the envs."""
        for actor in self.actors:
            ray.kill(actor)
        self.actors = []
        if self._owns_ray:
            ray.shutdown()
            self._owns_ray = False
        super().close()

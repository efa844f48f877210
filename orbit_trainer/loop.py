"""``orbit train``: the fast in-process loop of Algorithm 1 (OrbitEnv + MPC teacher + agent).

Per step, in the paper's order: a_t = mu(o_t) + N_t; a_MPC(s_t) from the full state; execute
a_t; store (o_t, a_t, a_MPC, r_t, o_{t+1}, terminated, truncated); one minibatch update.

A run directory holds everything needed to watch, resume and deploy it::

    config.json          the TrainConfig, DDPGConfig and PolicyConfig of the run
    episodes.csv         one row per training episode: reward terms, losses, speed
    eval.csv             periodic deterministic evaluations from the paper starts
    tb/                  TensorBoard: the same numbers as scalars at the global env step,
                         and the three configs as hparams
    last.safetensors     the latest actor (deployable, orbit_policy.checkpoint format)
    best.safetensors     the actor with the best evaluation score so far
    state.pt, buffer.npz the full training state and replay buffer, for resume

A killed run resumes from its last checkpoint with ``orbit train ... --out DIR`` again.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import logging
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from orbit_mpc.teacher import MPCTeacher
from orbit_policy.checkpoint import (
    CheckpointError,
    NonFiniteError,
    check_finite,
    load_training_state,
    read_policy_file,
    save_policy,
    save_training_state,
)
from orbit_policy.config import PolicyConfig
from orbit_policy.observation import Observation
from orbit_policy.shot import ShotDeclaration
from orbit_sim.env import OrbitEnv
from orbit_sim.generator import LookSampler, SceneSampler
from orbit_sim.rewards import TERMS
from orbit_sim.rollout import run_episode
from orbit_sim.scene import SceneConfig, load_scene
from orbit_sim.shots.base import ShotMix, get_shot
from orbit_trainer.buffer import ReplayBuffer
from orbit_trainer.config import ConfigError, DDPGConfig, ScaleConfig, TrainConfig
from orbit_trainer.ddpg import DDPGAgent
from orbit_trainer.guard import TransitionGuard, health_counters

log = logging.getLogger(__name__)

LOSS_KEYS = ("critic_loss", "actor_q_loss", "distill_loss", "actor_loss", "q_mean",
             "target_q_mean", "lambda", "q_filter_share", "q_scale")
HEALTH_KEYS = ("rejected_transitions", "skipped_updates", "refused_checkpoints")
"""Counters logged per episode (episodes.csv, TensorBoard train/...) next to the losses."""


class ActorController:
    """The agent's deterministic actor as an eval controller (its declared inputs only)."""

    def __init__(self, agent: DDPGAgent) -> None:
        self.agent = agent

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.agent.policy_cfg.inputs

    def reset(self) -> None:
        self.agent.reset_episode()

    def act(self, obs: Observation) -> np.ndarray:
        return self.agent.act(obs, noise=False)


def run_scene(cfg: TrainConfig) -> SceneConfig:
    """The scene of a run with its overrides applied."""
    scene = load_scene(cfg.scene)
    reward = scene.reward
    if cfg.sigma_smooth is not None:
        reward = dataclasses.replace(reward, sigma_smooth=cfg.sigma_smooth)
    jitter = scene.jitter if cfg.jitter is None else cfg.jitter
    scene = dataclasses.replace(scene, reward=reward, jitter=jitter)
    shot = None if cfg.shot == "mix" else cfg.shot
    overrides = (cfg.radius, cfg.altitude, cfg.speed, cfg.direction)
    if shot not in (None, scene.orbit.shot) and overrides == (None,) * 4:
        # another type than the scene's, without its parameters: the type's example command
        cmd = get_shot(shot).example(scene)
        return scene.with_shot(cmd.radius, cmd.altitude, cmd.speed, shot=shot, params=cmd.params)
    return scene.with_shot(*overrides, shot=shot)


def evaluate(agent: DDPGAgent, env: OrbitEnv) -> list[dict[str, Any]]:
    """Deterministic episodes from each of the scene's named starts."""
    ctrl = ActorController(agent)
    return [run_episode(env, ctrl, tuple(s)).metrics for s in env.scene.starts]


def eval_score(metrics: list[dict[str, Any]]) -> float:
    """What 'best' means: the mean per-step reward (no smoothness term) over the starts."""
    return float(np.mean([m["mean_reward"] for m in metrics]))


def run_config(cfg: TrainConfig, ddpg: DDPGConfig, policy: PolicyConfig) -> dict[str, Any]:
    """What config.json of a run directory holds."""
    return {"train": dataclasses.asdict(cfg), "ddpg": ddpg.to_dict(), "policy": policy.to_dict()}


RESUME_MAY_CHANGE = ("train.episodes", "train.out")
"""Fields a resumed run may change: the episode budget, and the directory (moved)."""


def config_changes(theirs: dict[str, Any], mine: dict[str, Any]) -> list[str]:
    """``section.field old -> new`` for every field of two :func:`run_config` dicts that
    differs, except :data:`RESUME_MAY_CHANGE`."""
    changes = []
    for section, values in mine.items():
        for name, value in values.items():
            old = theirs.get(section, {}).get(name)
            key = f"{section}.{name}"
            if isinstance(value, dict) and isinstance(old, dict):  # a nested config
                changes += config_changes({key: old}, {key: value})
            elif old != value and key not in RESUME_MAY_CHANGE:
                changes.append(f"{key} {json.dumps(old)} -> {json.dumps(value)}")
    return changes


def open_run(cfg: TrainConfig, ddpg: DDPGConfig, policy: PolicyConfig) -> dict[str, Any] | None:
    """Create the run directory ``cfg.out``, or check that it holds this run, and write its
    config.json; the training state saved in it (None for a new run).

    The configs are compared after a round trip through the dataclasses, so a run written
    before a field existed matches when the field's default is what it ran with (new fields
    default to the old behaviour); the episode budget may change and the directory may have
    been moved. Any other difference is a ConfigError naming every differing field."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    conf = out / "config.json"
    mine = run_config(cfg, ddpg, policy)
    if conf.exists():
        try:
            saved = json.loads(conf.read_text())
            theirs = run_config(TrainConfig.from_dict(saved["train"]),
                                DDPGConfig.from_dict(saved["ddpg"]),
                                PolicyConfig.from_dict(saved["policy"]))
        except (ValueError, TypeError, KeyError) as exc:  # JSON and config errors are ValueErrors
            raise ConfigError(f"{conf}: not the config of an orbit run ({type(exc).__name__}: "
                              f"{exc}); repair it or choose another --out") from None
        changes = config_changes(theirs, mine)
        if changes:
            raise ConfigError(f"run dir {out} was made with a different config: "
                              f"{', '.join(changes)}; choose another --out")
    conf.write_text(json.dumps(mine, indent=2) + "\n")
    if not (out / "state.pt").exists():
        return None
    return load_training_state(out / "state.pt")


def write_actor(path: Path, agent: DDPGAgent, scene: dict[str, Any], seed: int, episode: int,
                env_steps: int, **extra: Any) -> bool:
    """The actor as a deployable policy file, with the scene it was trained in; False (logged,
    the file left as it was) when its weights are not finite."""
    try:
        save_policy(path, agent.actor, agent.policy_cfg, scene,
                    {"episode": episode, "env_steps": env_steps, "updates": agent.num_updates,
                     "seed": seed, "distill_lambda": agent.distill_lambda, **extra})
    except NonFiniteError as exc:
        log.error("%s not written, the previous one is kept: %s", path, exc)
        return False
    return True


def write_checkpoint(out: Path, agent: DDPGAgent, buffer: ReplayBuffer | None,
                     scene: dict[str, Any], seed: int, progress: dict[str, Any]) -> bool:
    """Atomically write buffer.npz (unless ``buffer`` is None), state.pt (the agent, the
    ``progress`` counters episode, env_steps, best_score, wall_s, env_rng, the torch RNG and
    the episodes the buffer has started, which pair the two files on resume) and
    last.safetensors; False (logged) when the state holds a non-finite weight or value, and
    then none of the three files is touched."""
    state = {"agent": agent.state_dict(), **progress, "torch_rng": torch.get_rng_state(),
             "buffer_episodes": None if buffer is None else buffer.next_episode}
    try:
        check_finite(state)
    except NonFiniteError as exc:
        log.error("checkpoint in %s not written, the previous one is kept: %s", out, exc)
        return False
    if buffer is not None:
        buffer.save(out / "buffer.npz")
    save_training_state(out / "state.pt", state)
    return write_actor(out / "last.safetensors", agent, scene, seed, progress["episode"],
                       progress["env_steps"])


def load_buffer(path: Path, policy: PolicyConfig) -> ReplayBuffer:
    """A saved replay buffer that holds every input of ``policy`` (CheckpointError if not)."""
    buffer = ReplayBuffer.load(path)
    missing = [k for k in policy.inputs if k not in buffer.keys]
    if missing:
        raise CheckpointError(f"{path}: stores {list(buffer.keys)}, not the policy's inputs "
                              f"{missing}")
    if "shot_type" in policy.inputs and buffer.shot_type_size != policy.shot_type_size:
        raise CheckpointError(f"{path}: stores shot_type of {buffer.shot_type_size} values, "
                              f"the policy's declaration has {policy.shot_type_size}")
    return buffer


def update_agent(agent: DDPGAgent, buffer: ReplayBuffer, ddpg: DDPGConfig, env_steps: int,
                 device: str | torch.device = "cpu") -> list[dict[str, float]]:
    """The updates after the ``env_steps``-th collected step: ``updates_per_step`` minibatch
    updates every ``train_every`` steps once the buffer holds ``max(learning_starts,
    batch_size)`` transitions, on minibatches moved to ``device``; the losses of each update
    that ran (none when no round is due; a skipped, non-finite update has none)."""
    if len(buffer) < max(ddpg.learning_starts, ddpg.batch_size) or env_steps % ddpg.train_every:
        return []
    out: list[dict[str, float]] = []
    for _ in range(ddpg.updates_per_step):
        if agent.recurrent:
            batch = buffer.sample_sequences(ddpg.batch_size, ddpg.seq_len, ddpg.burn_in,
                                            device, from_start=ddpg.from_start)
        else:
            batch = buffer.sample(ddpg.batch_size, device)
        losses = agent.update(batch)  # {}: skipped, non-finite
        if losses:
            out.append(losses)
    return out


def collection_env(cfg: TrainConfig, scene: SceneConfig, shots: ShotDeclaration | None = None,
                   ) -> tuple[OrbitEnv, MPCTeacher]:
    """The training env of a run (``scene`` fixed, in a random look per episode with
    ``cfg.generator.appearance``, or a generated scene per episode, flying
    its own Orbit or, with ``cfg.shot``, that type or one drawn from the mix, with a command
    drawn for the scene; its ``shot_type`` over ``shots``, None: every registered type) and
    its MPC teacher."""
    margin = {"sphere_margin": cfg.teacher_margin}
    if cfg.scenes == "random":
        gen = cfg.generator
        sampler = SceneSampler(gen)
        if cfg.shot is not None:
            sampler = ShotMix(scene, sampler, () if cfg.shot == "mix" else (cfg.shot,))
        return (OrbitEnv(scene, scene_sampler=sampler, shots=shots),
                MPCTeacher.for_scene(scene, n_spheres=gen.max_boxes + 1, **margin))
    sampler = ShotMix(scene) if cfg.shot == "mix" else None
    if cfg.generator.appearance:
        sampler = LookSampler(scene, cfg.generator.appearance_share, shots=sampler)
    return (OrbitEnv(scene, scene_sampler=sampler, shots=shots),
            MPCTeacher.for_scene(scene, **margin))


class Step(NamedTuple):
    """One collected transition of Algorithm 1, in ``TransitionGuard.store``'s order."""

    obs: Observation  # o_t
    action: np.ndarray  # a_t = mu(o_t) + N_t, executed
    mpc_action: np.ndarray  # a_MPC(s_t)
    reward: float  # r_t
    next_obs: Observation  # o_{t+1}
    terminated: bool
    truncated: bool


def collect_step(agent: DDPGAgent, teacher: MPCTeacher, env: OrbitEnv, obs: Observation,
                 info: dict[str, Any]) -> tuple[Step, dict[str, Any]]:
    """Act from ``obs`` with the noisy actor, label the state of ``info`` with the teacher and
    step ``env``; the transition and the new step's info."""
    action = agent.act(obs)  # a_t = mu(o_t) + N_t
    a_mpc = teacher.act(info["ground_truth"])  # a_MPC from the full state s_t
    next_obs, reward, terminated, truncated, info = env.step(action)
    return Step(obs, action, a_mpc, reward, next_obs, terminated, truncated), info


class EpisodeStats:
    """What an episode's log row says about its steps (reward terms, visibility, the end)."""

    def __init__(self) -> None:
        self.sums = dict.fromkeys(TERMS, 0.0)
        self.ret = self.ret_no_smooth = 0.0
        self.visible = self.steps = 0
        self.collision = self.terminated = False

    def add(self, step: Step, info: dict[str, Any]) -> None:
        """Count ``step`` and the env's ``info`` after it."""
        for k in TERMS:
            self.sums[k] += info["terms"][k]
        self.ret += step.reward
        self.ret_no_smooth += info["reward_no_smooth"]
        self.visible += int(info["visible"])
        self.steps += 1
        self.collision, self.terminated = bool(info["collision"]), bool(step.terminated)

    def row(self) -> dict[str, Any]:
        """The episode's columns of episodes.csv."""
        n = self.steps
        return {"steps": n, "return": self.ret, "return_no_smooth": self.ret_no_smooth,
                "mean_reward": self.ret_no_smooth / n,
                **{f"mean_{k}": v / n for k, v in self.sums.items()},
                "visible_share": self.visible / n, "collision": int(self.collision),
                "terminated": int(self.terminated)}


class LossLog:
    """The losses of the updates between two log rows, averaged per key."""

    def __init__(self) -> None:
        self.values: dict[str, list[float]] = {k: [] for k in LOSS_KEYS}

    def add(self, updates: list[dict[str, float]]) -> None:
        """Record the losses of each update of a round (:func:`update_agent`)."""
        for losses in updates:
            for k in LOSS_KEYS:
                self.values[k].append(losses[k])

    def means(self) -> dict[str, float]:
        """Key -> mean (NaN when no update ran)."""
        return {k: float(np.mean(v)) if v else float("nan") for k, v in self.values.items()}


HPARAM_METRICS = ("eval/score", "train/mean_reward")
"""Scalars the TensorBoard hparams table shows beside each run's configuration."""


def hparams(cfg: TrainConfig, ddpg: DDPGConfig, policy: PolicyConfig) -> dict[str, Any]:
    """The three configs flattened to ``section.field`` -> a value TensorBoard's hparams
    plugin takes (bool, int, float or str; None and tuples as their text)."""
    flat = {}
    for section, values in run_config(cfg, ddpg, policy).items():
        for name, value in values.items():
            ok = isinstance(value, (bool, int, float, str))
            flat[f"{section}.{name}"] = value if ok else json.dumps(value)
    return flat


def log_hparams(tb: Any, cfg: TrainConfig, ddpg: DDPGConfig, policy: PolicyConfig) -> None:
    """Write the hparams plugin's experiment and session records into the run's own event
    file (``SummaryWriter.add_hparams`` would start a sub-run with its own copies of the
    metrics); the table then takes :data:`HPARAM_METRICS` from the run's scalars."""
    from torch.utils.tensorboard.summary import hparams as hparams_summary

    for summary in hparams_summary(hparams(cfg, ddpg, policy),
                                   dict.fromkeys(HPARAM_METRICS, 0.0)):
        tb.file_writer.add_summary(summary)


@contextlib.contextmanager
def progress_logging() -> Iterator[None]:
    """Log records (the MPC's warnings among them) and Python warnings go through
    ``tqdm.write`` while a progress bar runs, so they print above it instead of breaking it."""
    logging.captureWarnings(True)
    try:
        with logging_redirect_tqdm():
            yield
    finally:
        logging.captureWarnings(False)


class CsvLog:
    """Append-only CSV with a fixed header, flushed per row (a killed run keeps its rows).

    Rows of episodes after ``keep_until`` (those a killed run logged past its last checkpoint,
    which the resumed run plays again) are dropped on open.
    """

    def __init__(self, path: Path, fields: list[str], keep_until: int) -> None:
        new = not path.exists()
        if not new:
            with path.open(newline="") as f:
                kept = [r for r in csv.DictReader(f) if int(r["episode"]) <= keep_until]
            with path.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
                w.writeheader()
                w.writerows(kept)
        self._f = path.open("a", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=fields, extrasaction="ignore")
        if new:
            self._w.writeheader()

    def write(self, row: dict[str, Any]) -> None:
        self._w.writerow(row)
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def check_action_bound(policy: PolicyConfig, scene: SceneConfig) -> None:
    """ConfigError unless the policy's action box (its tanh range, the critic's action scale,
    the transition guard) is the scene's velocity limit, which the env clamps to and the MPC
    teacher labels within: either mismatch biases the data (teacher labels refused as out of
    range, or actions stored that were never executed)."""
    high, limit = tuple(map(float, policy.action_high)), tuple(map(float, scene.velocity_limit))
    if high != limit:
        raise ConfigError(f"policy.action_high {high} differs from scene {scene.name!r}'s "
                          f"velocity_limit {limit}: set policy.action_high to the scene's limit "
                          "(a --config file: policy: {action_high: [...]})")


class Trainer:
    """Owns the env, the teacher, the agent and the buffer of one run; resumable.

    ``device`` holds the learner (nets, minibatches, updates). A subclass that collects
    elsewhere (orbit_trainer.actors) sets ``collects_locally`` False and overrides
    :meth:`run_episode`; everything else (resume, logs, evaluation, checkpoints) is shared.
    """

    collects_locally = True
    """Build the training env and the MPC teacher in this process."""

    def __init__(self, cfg: TrainConfig, ddpg: DDPGConfig, policy: PolicyConfig,
                 device: str = "cpu") -> None:
        self.cfg, self.ddpg, self.policy = cfg, ddpg, policy
        self.out = Path(cfg.out)
        self.scene = run_scene(cfg)
        check_action_bound(policy, self.scene)
        self.env: OrbitEnv | None = None
        self.teacher: MPCTeacher | None = None
        if self.collects_locally:
            self.env, self.teacher = collection_env(cfg, self.scene, policy.shots or None)
        nominal = dataclasses.replace(self.scene, jitter=0.0)  # evaluated on the file's layout
        self.eval_env = OrbitEnv(nominal, shots=policy.shots or None)
        self.agent = DDPGAgent(policy, ddpg, seed=cfg.seed, device=device)
        self.buffer = ReplayBuffer(ddpg.buffer_size,
                                   self.eval_env.observation_space["image"].shape,
                                   seed=cfg.seed, keys=policy.inputs,
                                   shot_type_size=policy.shot_type_size)
        self.guard = TransitionGuard(policy.action_high)
        self.refused_checkpoints = 0
        """Checkpoints (last, best) not written: the weights were not finite."""
        self.episode = 0
        self.env_steps = 0
        self.best_score = -np.inf
        self.wall_s = 0.0
        self._first_reset = True

    @property
    def collected_steps(self) -> int:
        """Env steps collected so far (here all of them stored: ``env_steps``)."""
        return self.env_steps

    # --- persistence ------------------------------------------------------------------

    def prepare(self) -> bool:
        """Create the run directory, or resume from it; True when resumed."""
        state = open_run(self.cfg, self.ddpg, self.policy)
        if state is None:
            return False
        try:
            self.agent.load_state_dict(state["agent"])
            self.episode = int(state["episode"])
            self.env_steps = int(state["env_steps"])
            self.best_score = max(float(state["best_score"]), self.best_file_score())
            self.wall_s = float(state["wall_s"])
            self.restore_counters(state)
            if state["env_rng"] is not None and self.env is not None:  # None: no local env
                self.env.np_random.bit_generator.state = state["env_rng"]
            torch.set_rng_state(state["torch_rng"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{self.out / 'state.pt'}: not a training state of this run "
                                  f"({type(exc).__name__}: {exc})") from None
        self._first_reset = False
        if (self.out / "buffer.npz").exists():
            self.buffer = load_buffer(self.out / "buffer.npz", self.policy)
            saved = state.get("buffer_episodes")  # None: not saved with it (or an older run)
            if saved is not None and saved != self.buffer.next_episode:
                log.warning("%s holds %d episodes, state.pt was saved with %d: a kill between "
                            "the two writes; resuming with the buffer as it is", self.out /
                            "buffer.npz", self.buffer.next_episode, saved)
        elif self.cfg.save_buffer:
            log.warning("%s: no buffer.npz beside state.pt; resuming with an empty replay "
                        "buffer", self.out)
        return True

    def checkpoint(self) -> None:
        """Atomically write the resumable state, the buffer and the latest actor (none of them
        if a weight is not finite: counted in ``refused_checkpoints``)."""
        buffer = self.buffer if self.cfg.save_buffer else None
        self.refused_checkpoints += not write_checkpoint(
            self.out, self.agent, buffer, self.scene.to_dict(), self.cfg.seed, {
                "episode": self.episode, "env_steps": self.env_steps,
                "best_score": self.best_score, "wall_s": self.wall_s,
                **self.counters(),
                "env_rng": None if self.env is None else self.env.np_random.bit_generator.state})

    def counters(self) -> dict[str, Any]:
        """The health counters a checkpoint keeps, so that a resumed run's columns count on
        instead of restarting at 0."""
        return {"rejected": dict(self.guard.rejected),
                "refused_checkpoints": self.refused_checkpoints}

    def restore_counters(self, state: dict[str, Any]) -> None:
        """:meth:`counters` back from a training state (0 where a state from before they were
        kept has none)."""
        self.guard.rejected.update(state.get("rejected", {}))
        self.refused_checkpoints = int(state.get("refused_checkpoints", 0))

    def best_file_score(self) -> float:
        """The evaluation score best.safetensors records (-inf without one): an evaluation
        after the last checkpoint may have written it, so a resumed run must not replace it
        with a worse actor."""
        path = self.out / "best.safetensors"
        if not path.exists():
            return -np.inf
        return float(read_policy_file(path)[1]["training"].get("eval_score", -np.inf))

    def save_actor(self, path: Path, **extra: Any) -> None:
        """The actor as a deployable policy file, with the scene it was trained in (unless its
        weights are not finite: counted in ``refused_checkpoints``)."""
        self.refused_checkpoints += not write_actor(
            path, self.agent, self.scene.to_dict(), self.cfg.seed, self.episode,
            self.env_steps, **extra)

    # --- the loop ---------------------------------------------------------------------

    def run_episode(self) -> dict[str, Any]:
        """One training episode of Algorithm 1; returns its log row."""
        obs, info = self.env.reset(seed=self.cfg.seed if self._first_reset else None)
        self._first_reset = False
        self.teacher.reset()
        self.agent.reset_episode()
        stats = EpisodeStats()
        losses = LossLog()
        t0 = time.perf_counter()
        update_s = 0.0
        fallbacks = self.teacher.mpc.stats.get("fallbacks", 0)
        done = False
        while not done:
            step, info = collect_step(self.agent, self.teacher, self.env, obs, info)
            self.guard.store(self.buffer, *step, first=stats.steps == 0)
            u0 = time.perf_counter()
            losses.add(update_agent(self.agent, self.buffer, self.ddpg,
                                    self.env_steps + stats.steps + 1, self.agent.device))
            update_s += time.perf_counter() - u0
            stats.add(step, info)
            obs = step.next_obs
            done = step.terminated or step.truncated
        return self.episode_row(stats, losses, time.perf_counter() - t0, update_s,
                                self.teacher.mpc.stats.get("fallbacks", 0) - fallbacks)

    def episode_row(self, stats: EpisodeStats, losses: LossLog, elapsed: float,
                    update_s: float, teacher_fallbacks: int) -> dict[str, Any]:
        """Count a finished episode of ``stats.steps`` env steps (``elapsed`` wall seconds, of
        which ``update_s`` in updates, ``teacher_fallbacks`` MPC fallbacks) and return its log
        row."""
        self.episode += 1
        self.env_steps += stats.steps
        self.wall_s += elapsed
        n_updates = len(losses.values["critic_loss"])
        return {
            "episode": self.episode, **stats.row(), "env_steps": self.env_steps,
            "updates": self.agent.num_updates, **losses.means(),
            "steps_per_s": stats.steps / elapsed,
            "updates_per_s": n_updates / update_s if n_updates else 0.0,
            "teacher_fallbacks": teacher_fallbacks,
            **health_counters(self.guard, self.agent),
            "refused_checkpoints": self.refused_checkpoints,
            "wall_s": self.wall_s,
        }

    def episode_fields(self) -> list[str]:
        """The columns of episodes.csv."""
        return ["episode", "steps", "env_steps", "return", "return_no_smooth", "mean_reward",
                *[f"mean_{k}" for k in TERMS], "visible_share", "collision", "terminated",
                "updates", *LOSS_KEYS, "steps_per_s", "updates_per_s", "teacher_fallbacks",
                *HEALTH_KEYS, "wall_s"]

    def close(self) -> None:
        """Release the envs (the end of :meth:`train`)."""
        if self.env is not None:
            self.env.close()
        self.eval_env.close()

    def train(self, progress: bool = True,
              on_episode: Callable[[Trainer], None] | None = None) -> dict[str, Any]:
        """Run (or resume) up to ``cfg.episodes`` episodes; returns the last evaluation.
        ``on_episode(self)`` runs after each episode and its evaluation, before its checkpoint
        (e.g. the dev-suite curve of ``orbit experiment general``)."""
        torch.set_num_threads(self.cfg.torch_threads)
        resumed = self.prepare()
        if resumed:
            log.warning("resuming %s at episode %d", self.out, self.episode)
        from torch.utils.tensorboard import SummaryWriter

        # A resumed run drops the events logged after its checkpoint, as episodes.csv does.
        tb = SummaryWriter(str(self.out / "tb"), purge_step=self.env_steps if resumed else None)
        log_hparams(tb, self.cfg, self.ddpg, self.policy)
        episodes_csv = CsvLog(self.out / "episodes.csv", self.episode_fields(), self.episode)
        eval_fields = ["episode", "env_steps", "wall_s", "start", "mean_reward",
                       "visible_share", "radius_rmse_m", "altitude_rmse_m", "min_clearance_m",
                       "collisions", "mean_cosine_smoothness", "steps", "score"]
        eval_csv = CsvLog(self.out / "eval.csv", eval_fields, self.episode)
        last_eval: list[dict[str, Any]] = []
        bar = tqdm(total=self.cfg.episodes, initial=self.episode, disable=not progress,
                   desc=f"train {'baseline' if self.ddpg.baseline else 'distilled'}",
                   unit="ep")
        redirect = contextlib.ExitStack()
        redirect.enter_context(progress_logging())
        try:
            if not resumed and self.episode >= self.cfg.episodes:
                self.checkpoint()  # --from-bag --episodes 0: keep the pre-filled buffer
            while self.episode < self.cfg.episodes:
                row = self.run_episode()
                episodes_csv.write(row)
                for k, v in row.items():
                    if np.isfinite(v):  # train/episode too: the x-axis is the env step
                        tb.add_scalar(f"train/{k}", v, self.env_steps)
                bar.update(1)
                bar.set_postfix(r=f"{row['mean_reward']:+.2f}", vis=f"{row['visible_share']:.2f}",
                                upd_s=f"{row['updates_per_s']:.0f}")
                final = self.episode >= self.cfg.episodes
                if self.episode % self.cfg.eval_every == 0 or final:
                    last_eval = evaluate(self.agent, self.eval_env)
                    score = eval_score(last_eval)
                    for m in last_eval:
                        eval_csv.write({**m, "episode": self.episode, "env_steps":
                                        self.env_steps, "wall_s": self.wall_s,
                                        "start": "{:g},{:g}".format(*m["start"]), "score": score})
                    tb.add_scalar("eval/score", score, self.env_steps)
                    if score > self.best_score:
                        self.best_score = score
                        self.save_actor(self.out / "best.safetensors", eval_score=score)
                if on_episode is not None:
                    on_episode(self)
                if self.episode == 1 or self.episode % self.cfg.checkpoint_every == 0 or final:
                    self.checkpoint()
        finally:
            redirect.close()
            bar.close()
            episodes_csv.close()
            eval_csv.close()
            tb.close()
            self.close()
        return {"episodes": self.episode, "env_steps": self.env_steps, "wall_s": self.wall_s,
                "best_score": self.best_score, "last_eval": last_eval}


def make_trainer(cfg: TrainConfig, ddpg: DDPGConfig, policy: PolicyConfig,
                 scale: ScaleConfig | None = None) -> Trainer:
    """The trainer of a run: this module's single process for ``scale.actors == 0`` (the
    default; Ray is not imported), else a learner fed by ``scale.actors`` Ray actors."""
    scale = scale or ScaleConfig()
    if scale.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda: torch sees no CUDA device here")
    if scale.actors == 0:
        return Trainer(cfg, ddpg, policy, device=scale.device)
    try:
        from orbit_trainer.actors import ActorTrainer
    except ImportError as exc:
        raise ConfigError(f"--actors {scale.actors} needs Ray: pip install -e '.[scale]' "
                          f"({exc})") from None

    return ActorTrainer(cfg, ddpg, policy, scale)

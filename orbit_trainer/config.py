"""Hyperparameters of MPC-distilled DDPG (paper Algorithm 1)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, TypeVar

import yaml

from orbit_sim.generator import GeneratorConfig

_Config = TypeVar("_Config")
SCENE_MODES = ("fixed", "random")
"""Where ``orbit train`` flies its episodes (TrainConfig.scenes)."""


class ConfigError(ValueError):
    """A configuration (options, a run directory's config.json) is invalid or does not match."""


def integer(name: str, v: int, low: int) -> None:
    """ValueError unless ``v`` is an int (not a bool) >= ``low``."""
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise ValueError(f"{name} must be an int >= {low}, got {v!r}")


def _from_dict(cls: type[_Config], d: dict[str, Any]) -> _Config:
    """``cls(**d)``, refusing keys that are not fields of ``cls`` (a missing key takes the
    field's default)."""
    unknown = set(d) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {sorted(unknown)}")
    return cls(**d)


@dataclass(frozen=True)
class DDPGConfig:
    """DDPG with on-line distillation from the MPC teacher; `distill_lambda=0` is the baseline."""

    actor_lr: float = 1e-4
    """Adam learning rate of the actor (paper V)."""

    critic_lr: float = 2e-4
    """Adam learning rate of the critic (paper V)."""

    gamma: float = 0.99
    """Discount factor of the TD target."""

    tau: float = 0.005
    """Soft target update rate, the epsilon of Algorithm 1: theta' <- tau theta + (1-tau) theta'."""

    batch_size: int = 64
    """Minibatch size L of Algorithm 1."""

    buffer_size: int = 100_000
    """Replay capacity in transitions (84x84x3 uint8 frames: 100k ~ 2.1 GB of RAM)."""

    distill_lambda: float = 1.0
    """Weight lambda of the distillation loss l(mu(o), a_MPC) in the actor loss (eq. 7).

    The paper gives no value. l is the MSE in normalised action units (a / action_high, each
    component in [-1, 1]), so lambda = 1 makes the initial pull towards the teacher O(1),
    the same order as dQ/da of a critic whose per-step rewards are O(1) (eq. 14): early on
    the actor follows the semi-expert, later the Q term can override it where the reward
    disagrees with the MPC (occlusion, LiDAR obstacles). 0 gives baseline DDPG."""

    distill_decay: float = 1.0
    """Multiplicative decay of lambda after every update (1 = constant)."""

    q_filter: bool = False
    """Distil only where the critic prefers the teacher, Q(o, a_MPC) > Q(o, mu(o))
    (Q-filter of Nair et al. 2018)."""

    normalise_q: bool = False
    """Divide the -Q term of eq. 7 by the minibatch's mean |Q| (no gradient through it), as
    TD3+BC does (Fujimoto & Gu 2021), so that lambda sets the balance of the two terms
    whatever the scale of Q, which grows as the critic learns. The divisor is at least 1,
    so the near-zero Q of a fresh critic is not amplified. Only with lambda > 0: the
    baseline is plain DDPG. Off by default: over the first 88 episodes of seed 0 it made
    no measurable difference (mean |Q| stayed within 1-2; docs/training.md)."""

    ou_theta: float = 0.15
    """Ornstein-Uhlenbeck mean-reversion rate."""

    ou_sigma: float = 0.2
    """Ornstein-Uhlenbeck noise scale, in normalised action units (times action_high)."""

    ou_dt: float = 1.0
    """Ornstein-Uhlenbeck time step (in control steps)."""

    learning_starts: int = 1_000
    """Transitions in the replay buffer before the first update (collected steps, less any
    rejected; with rollout actors an episode is stored when it ends)."""

    updates_per_step: int = 1
    """Gradient updates per update round once learning has started."""

    train_every: int = 1
    """Environment steps per update round (SB3's train_freq). Recurrent nets train
    batch_size x seq_len steps per update, so they can update less often for the same
    replay ratio."""

    grad_clip: float | None = None
    """Max global gradient norm per network, or None for no clipping."""

    seq_len: int = 16
    """Recurrent nets only: trained steps per sampled sequence."""

    burn_in: int = 8
    """Recurrent nets only: steps before the trained part that warm up the state; they are
    left out of the losses, while backpropagation through time still reaches them."""

    from_start: bool = False
    """Recurrent nets only: train windows that start at their episode's first step (no
    burn-in) and hold its first ``seq_len`` steps; with ``seq_len`` at least the episode
    length the recurrent state learns from the whole history. The Orbit reference
    q_d(t) moves with time: how far the UAV lags it is only known by integrating since the
    shot started, which windows from a zero state in mid-episode cannot teach."""

    augment: tuple[str, ...] = ()
    """Augmentations of the minibatch images the actor and critic read (orbit_trainer.augment:
    shift, blur, color, noise); () = none. The rewards in the buffer are never touched."""

    def __post_init__(self) -> None:
        def positive(name: str, v: float) -> None:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")

        positive("actor_lr", self.actor_lr)
        positive("critic_lr", self.critic_lr)
        if not (isinstance(self.gamma, (int, float)) and 0 <= self.gamma < 1):
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma!r}")
        if not (isinstance(self.tau, (int, float)) and 0 < self.tau <= 1):
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        integer("batch_size", self.batch_size, 1)
        integer("buffer_size", self.buffer_size, 1)
        if not (
            isinstance(self.distill_lambda, (int, float))
            and math.isfinite(self.distill_lambda)
            and self.distill_lambda >= 0
        ):
            raise ValueError(
                f"distill_lambda must be a finite number >= 0, got {self.distill_lambda!r}"
            )
        if not (isinstance(self.distill_decay, (int, float)) and 0 < self.distill_decay <= 1):
            raise ValueError(f"distill_decay must be in (0, 1], got {self.distill_decay!r}")
        for name in ("q_filter", "normalise_q", "from_start"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        from orbit_trainer.augment import check_names

        object.__setattr__(self, "augment", tuple(self.augment))  # a list from JSON
        check_names(self.augment)
        positive("ou_theta", self.ou_theta)
        positive("ou_dt", self.ou_dt)
        if not (isinstance(self.ou_sigma, (int, float)) and self.ou_sigma >= 0):
            raise ValueError(f"ou_sigma must be >= 0, got {self.ou_sigma!r}")
        if self.ou_theta * self.ou_dt > 1:
            raise ValueError(
                f"ou_theta * ou_dt must be <= 1 (else the process overshoots), "
                f"got {self.ou_theta * self.ou_dt!r}"
            )
        integer("learning_starts", self.learning_starts, 0)
        integer("updates_per_step", self.updates_per_step, 1)
        integer("train_every", self.train_every, 1)
        if self.grad_clip is not None:
            positive("grad_clip", self.grad_clip)
        integer("seq_len", self.seq_len, 1)
        integer("burn_in", self.burn_in, 0)

    @property
    def baseline(self) -> bool:
        """True for plain DDPG without distillation (lambda == 0)."""
        return self.distill_lambda == 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DDPGConfig:
        """Inverse of `to_dict`; unknown keys raise ValueError."""
        return _from_dict(cls, d)


@dataclass(frozen=True)
class TrainConfig:
    """One training run of ``orbit train``."""

    scene: str = "paper"
    """Scene name or TOML path."""
    episodes: int = 200
    """Training episodes in total (a resumed run continues up to this number)."""
    seed: int = 0
    """Seeds the env, the nets, the noise and the buffer sampling."""
    out: str = "runs/distilled"
    """Run directory."""
    sigma_smooth: float | None = None
    """Override of the scene's σ_smooth (eq. 14); the smooth + recurrent run uses 0.2."""
    jitter: float | None = None
    """Override of the scene's training jitter of the box positions (m)."""
    eval_every: int = 10
    """Evaluate from the paper starts every this many episodes (and after the last)."""
    checkpoint_every: int = 10
    """Write state.pt, buffer.npz and last.safetensors after the first episode, then every this
    many episodes (and after the last)."""
    torch_threads: int = 1
    """torch intra-op threads for the updates; the sim and the MPC use the other core."""
    save_buffer: bool = True
    """Store the replay buffer with each checkpoint, for an exact resume."""
    scenes: str = "fixed"
    """``fixed``: every episode in ``scene``; ``random``: a new scene per episode from
    :func:`orbit_sim.generator.generate_scene` (its own shot and jitter, the paper's reward:
    ``sigma_smooth`` and ``jitter`` apply to ``scene`` only, where the evaluation stays);
    with ``shot`` each generated scene flies that type (or, ``mix``, one drawn per episode)
    with a command drawn for it (:class:`orbit_sim.shots.base.ShotMix`)."""
    generator: GeneratorConfig = field(default_factory=GeneratorConfig)
    """With ``scenes='random'``: the scene distribution (boxes, starts, shots, and with
    ``appearance`` the look); a ``--config`` file sets any field (``train: {generator:
    {start_clearance: 0.5}}``), ``--random-appearance`` sets ``appearance``. With
    ``scenes='fixed'`` only the look's fields (``appearance``, ``appearance_share``) apply:
    ``scene`` in a random look each episode (:class:`orbit_sim.generator.LookSampler`)."""
    radius: float | None = None
    """Override of the scene's signed orbit radius (m, PX4: > 0 clockwise)."""
    altitude: float | None = None
    """Override of the scene's orbit altitude (m)."""
    speed: float | None = None
    """Override of the scene's orbit speed (m/s)."""
    direction: str | None = None
    """``cw`` or ``ccw``: sets the sign of the (overridden or scene) radius."""
    shot: str | None = None
    """Override of the scene's shot type (:mod:`orbit_sim.shots`), or ``mix``: each episode
    flies a registered type drawn uniformly, with its example command (with
    ``scenes='random'``: with a command drawn for the episode's scene)."""
    teacher_margin: float = 0.0
    """Extra clearance (m) the training teacher keeps from every obstacle sphere
    (``MPCConfig.sphere_margin``), so that a student's imitation error around its labels
    still clears the boxes; the env, the rewards and the evaluation are unchanged."""

    def __post_init__(self) -> None:
        if self.scenes not in SCENE_MODES:
            raise ValueError(f"scenes must be one of {SCENE_MODES}, got {self.scenes!r}")
        shot = (self.radius, self.altitude, self.speed, self.direction)
        if self.scenes == "random" and any(v is not None for v in shot):
            raise ValueError("scenes='random' draws each episode's shot: drop the shot "
                             "overrides (radius, altitude, speed, direction)")
        if isinstance(self.generator, dict):  # from JSON / YAML
            object.__setattr__(self, "generator", _from_dict(GeneratorConfig, self.generator))
        default = GeneratorConfig()
        geometry = replace(self.generator, appearance=default.appearance,
                           appearance_share=default.appearance_share)
        if self.scenes != "random" and geometry != default:
            raise ValueError("generator settings other than the look (appearance, "
                             "appearance_share) shape the generated scenes: they need "
                             "scenes='random'")
        if not self.teacher_margin >= 0:
            raise ValueError(f"teacher_margin must be >= 0 m, got {self.teacher_margin}")
        integer("episodes", self.episodes, 0)  # 0: only what --from-bag pre-fills
        for name in ("eval_every", "checkpoint_every", "torch_threads"):
            integer(name, getattr(self, name), 1)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Inverse of ``dataclasses.asdict``; unknown keys raise ValueError."""
        return _from_dict(cls, d)


DEVICES = ("cpu", "cuda")
"""Where ``orbit train``'s learner runs (ScaleConfig.device)."""


@dataclass(frozen=True)
class ScaleConfig:
    """How ``orbit train`` spreads a run over processes (orbit_trainer.actors): not part of the
    run's config.json, so a run may resume with another number of actors or device."""

    actors: int = 0
    """Rollout actors on Ray; 0: the single-process loop, which never imports Ray."""
    ray_address: str | None = None
    """Address of a running Ray cluster to join (``ray.init(address=...)``); None starts a
    local instance."""
    device: str = "cpu"
    """Device of the learner (nets, minibatches, updates); the actors act on the CPU."""
    broadcast_every: int = 10
    """Learner updates between two weight broadcasts to the actors (``ray.put``)."""
    chunk_steps: int = 20
    """Env steps an actor collects per call at most (an episode's end cuts a chunk short);
    each call carries the latest broadcast weights."""
    max_restarts: int = 3
    """Times Ray restarts each dead actor (its partial episode is dropped and counted);
    one more death stops the run (its last checkpoint resumes it)."""

    def __post_init__(self) -> None:
        integer("actors", self.actors, 0)
        for name in ("broadcast_every", "chunk_steps"):
            integer(name, getattr(self, name), 1)
        integer("max_restarts", self.max_restarts, 0)
        if self.device not in DEVICES:
            raise ValueError(f"device must be one of {DEVICES}, got {self.device!r}")


def config_sections() -> dict[str, type]:
    """The sections of a run's configuration and their dataclasses (config.json's keys)."""
    from orbit_policy.config import PolicyConfig

    return {"train": TrainConfig, "ddpg": DDPGConfig, "policy": PolicyConfig}


def load_config_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """``orbit train --config FILE``: section -> field -> value, from JSON or YAML (YAML
    reads both) shaped like a run's config.json (``{train: {...}, ddpg: {...}, policy:
    {...}}``, any section or field may be left out). ConfigError naming the file and the
    first unknown section or ``section.field``; values are checked by the dataclasses."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"--config {path}: cannot read it ({exc})") from None
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(f"--config {path}: expected a mapping of sections, got "
                          f"{type(data).__name__}")
    sections = config_sections()
    out: dict[str, dict[str, Any]] = {}
    for section, values in data.items():
        if section not in sections:
            raise ConfigError(f"--config {path}: unknown section {section!r} (sections: "
                              f"{', '.join(sections)})")
        if not isinstance(values, dict):
            raise ConfigError(f"--config {path}: section {section} must be a mapping")
        known = [f.name for f in fields(sections[section])]
        for key in values:
            if key not in known:
                raise ConfigError(f"--config {path}: unknown key {section}.{key} "
                                  f"({section} fields: {', '.join(known)})")
        out[section] = dict(values)
    return out


def build_configs(file_values: dict[str, dict[str, Any]], flags: dict[str, dict[str, Any]],
                  ) -> dict[str, Any]:
    """Section -> config: each dataclass from its defaults, then the ``--config`` file's
    values, then the command-line ``flags`` (both section -> field -> value)."""
    def merged(section: str) -> dict[str, Any]:
        out = dict(file_values.get(section, {}))
        for name, value in flags.get(section, {}).items():  # a nested config merges per field
            both = isinstance(value, dict) and isinstance(out.get(name), dict)
            out[name] = {**out[name], **value} if both else value
        return out

    values = {section: merged(section) for section in config_sections()}
    values["policy"] = with_shot_types(values["policy"])
    return {section: cls.from_dict(values[section]) for section, cls in config_sections().items()}


def with_shot_types(policy: dict[str, Any]) -> dict[str, Any]:
    """The policy section with ``shots`` declaring every registered shot type
    (:func:`orbit_sim.shots.base.registered_shots`) when it takes ``shot_type`` and declares
    none."""
    from orbit_sim.shots.base import registered_shots

    if "shot_type" not in policy.get("inputs", ()) or policy.get("shots"):
        return policy
    return {**policy, "shots": registered_shots()}


@dataclass(frozen=True)
class RunSpec:
    """One training run of the experiment."""

    name: str
    """Variant: distilled, baseline, smooth or lag."""
    seed: int
    """Training seed."""
    episodes: int
    """Episode budget."""
    args: tuple[str, ...]
    """Extra ``orbit train`` arguments of the variant."""

    def directory(self, runs: Path) -> Path:
        """Where the run lives."""
        return runs / self.name / f"seed{self.seed}"


@dataclass(frozen=True)
class ExperimentConfig:
    """What ``orbit experiment paper`` runs."""

    scene: str = "paper"
    """Scene name."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Seeds of the distilled and baseline runs."""
    distilled_episodes: int = 200
    """Episode budget of MPC-distilled DDPG (the paper learns in about 200)."""
    baseline_episodes: int = 1000
    """Episode budget of baseline DDPG (λ = 0): 5x the distilled one, as its episodes mostly
    end in an early crash (the report gives both runs' environment steps)."""
    smooth_episodes: int = 200
    """Episode budget of the smooth + recurrent runs (σ_smooth = 0.2, GRU), one per seed;
    0 skips them."""
    lag_episodes: int = 100
    """Episode budget of the distilled runs that also take the onboard shot-lag estimate
    (``--shot-lag``): our target, >= MPC from both starts within 100 episodes; 0 skips them."""
    lag_distill_lambda: float = 5.0
    """λ of eq. 7 for the shot-lag runs. With the lag the MPC's action can be imitated almost
    exactly (``orbit imitate --oracle``: held-out loss 0.025), so a heavier pull towards it
    pays: in the seed-0 trials (results/trials) λ 5 scored 1.28 / 1.21 at episode 100 against
    λ 1's 1.17 / 1.08 (λ 10: 1.29 / 1.22); over five seeds of 150 episodes 1.24 ± 0.01
    against 1.07 ± 0.19 at episode 100."""
    lag_updates_per_step: int = 4
    """Minibatch updates per environment step of the shot-lag runs. With λ 5, five seeds of
    100 episodes each (results/trials), the seeds at or above the MPC from both starts at an
    evaluation by episode 100: none with 1 update per step, four with 2 (one of them then
    collides), all five with 4 (14-25 min per run, two at a time, against 8-12 min with 2)."""
    lag_ou_sigma: float = 0.05
    """Ornstein-Uhlenbeck noise scale of the shot-lag runs. With the lag the learner can
    follow the teacher closely, and less noise keeps it nearer the teacher's paths: with 4
    updates per step, five seeds of 100 episodes (results/trials), σ 0.05 leaves every final
    policy at or above the MPC from both starts, σ 0.1 three of five (the other two 0.001
    and 0.002 short from [0, 20])."""
    runs: str = "runs/paper"
    """Where the run directories go."""
    out: str = "results/paper"
    """Where the report goes (committed)."""
    jobs: int = 2
    """Training processes at a time (one torch thread each)."""
    install_default: bool = False
    """Copy the best distilled seed's last checkpoint to the package's default policy
    (``orbit_policy/checkpoints/default.safetensors``, and the best shot-lag seed's to
    ``shot_lag.safetensors``): off by default, so that reproducing the experiment leaves the
    committed policies (and what ``make demo`` flies) as they are."""
    eval_every: int = 10
    """Evaluation period of every run (episodes)."""
    distill_lambda: float = DDPGConfig.distill_lambda
    """λ of eq. 7 for the distilled and smooth runs."""
    learning_starts: int = 250
    """Environment steps before the first update, in every run. Lower than ``orbit train``'s
    default: in the warm-up trials (results/trials) updates from step 250 learnt faster."""
    normalise_q: bool = True
    """TD3+BC normalisation of the -Q term in the distilled and smooth runs (as in the
    warm-up trials; no effect at λ = 0)."""
    ou_sigma: float = 0.1
    """Ornstein-Uhlenbeck noise scale of the distilled and smooth runs. Half of DDPGConfig's
    0.2: with the teacher to follow, in the noise trials (results/trials) the lower noise kept
    the learner near the teacher's paths and scored 0.79 against 0.51 at episode 150 over 5
    seeds. The baseline keeps 0.2, the usual DDPG value: noise is all it explores with."""
    smooth_batch_size: int = 8
    """Sequences per minibatch of the smooth + recurrent run (each trains seq_len steps)."""
    smooth_train_every: int = 2
    """Environment steps per update of the smooth + recurrent run: 8 sequences x 16 steps
    every 2 steps replays 64 steps per environment step, as the feed-forward runs do (an
    update costs ~3.5x theirs on this machine's CPU, so ~1.7x per environment step)."""

    def specs(self) -> list[RunSpec]:
        """Every run, in the order they are started: seed by seed, the smooth + recurrent run
        (the longest per episode), then distilled and baseline, so that a cut-short experiment
        still has complete sets."""
        common = ("--eval-every", str(self.eval_every),
                  "--learning-starts", str(self.learning_starts))
        normalise = ("--normalise-q",) if self.normalise_q else ()
        lam = (*common, "--distill-lambda", f"{self.distill_lambda:g}",
               "--ou-sigma", f"{self.ou_sigma:g}", *normalise)
        lag = (*common, "--distill-lambda", f"{self.lag_distill_lambda:g}",
               "--ou-sigma", f"{self.lag_ou_sigma:g}", *normalise,
               "--shot-lag", "--updates-per-step", str(self.lag_updates_per_step))
        smooth = (*lam, "--recurrent", "gru", "--sigma-smooth", "0.2",
                  "--batch-size", str(self.smooth_batch_size),
                  "--train-every", str(self.smooth_train_every))
        out = []
        for s in self.seeds:
            out.append(RunSpec("smooth", s, self.smooth_episodes, smooth))
            out.append(RunSpec("lag", s, self.lag_episodes, lag))
            out.append(RunSpec("distilled", s, self.distilled_episodes, lam))
            out.append(RunSpec("baseline", s, self.baseline_episodes, (*common, "--baseline")))
        return [s for s in out if s.episodes > 0]

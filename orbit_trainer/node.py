"""The trainer node: MPC-distilled DDPG (Algorithm 1) on the topics of the graph.

It subscribes the image, ``/orbit/step_info``, ``/orbit/reward``, ``/teacher/cmd_vel`` and,
for a policy that takes odometry keys, ``/odom``. Step k (stamp t_k) is acted on once its
image, its info, its reward (from step 1 on), its odometry (if taken) and, with
``wait_for_teacher`` (default), the teacher's a_MPC_k are in: a_k = mu(o_k) + N_k
(``DDPGAgent.act``; the OU noise restarts at every step 0) is published on ``/cmd_vel``. A
terminal step is answered with a zero Twist, on which the lockstep sim starts the next
episode. Each stamp is acted on once; the image of the stamp answered last, published again
(lockstep re-publication: the sim got no command), gets the same command again, except at
the first re-publication after an acknowledged answer, which crossed it
(:class:`~orbit_msgs_py.runtime.StepAnswer`).

All pieces, a_k included, go to a :class:`~orbit_trainer.assembly.TransitionAssembler`, which
joins them by exact stamp; every complete transition goes into the ReplayBuffer and is
followed by the updates of ``orbit train`` (:func:`orbit_trainer.loop.update_agent`). The
transition of step k is complete before step k+1 is acted on, so under lockstep acts, stores
and updates come in the order of the in-process loop.

Parameters: every DDPGConfig field with its default (``baseline:=true`` sets distill_lambda
to 0 and stores a missing a_MPC as zeros), ``trunk``, ``recurrent`` and ``inputs`` of
PolicyConfig (``shot_lag:=true`` is an alias of ``inputs:=[image,shot_lag]``; the shot lag
and the shot come from the step info, which records the sim's estimate and the command, the
odometry keys from ``/odom`` as the policy node computes them: :data:`NODE_INPUTS`), and
``scene``, ``seed``, ``out``, ``checkpoint_every`` (episodes), ``torch_threads`` and
``save_buffer`` of TrainConfig. ``out`` is a run directory of ``orbit train``: config.json
is checked and written, last.safetensors, state.pt and buffer.npz are written every
``checkpoint_every`` episodes and at shutdown (state.pt's env_rng is None: the sim owns the
env), and a run resumes from them. The checkpoint due at an episode's end is written after
the answer to its terminal step has gone out: a slow write (longer than the sim's
``lockstep_resend``) then delays the answer to the next episode's step 0, which the sim
re-publishes meanwhile, and the answer's late arrival is kept from shifting a step by
:class:`~orbit_msgs_py.runtime.StepAnswer` and the sim. The node neither evaluates nor has
an episode budget: the sim's ``episodes`` or ``max_steps`` end the run.

With ``graphs:=K`` (K >= 1) the node learns from K graphs at once, each a sim and a teacher in
its own namespace ``drone1`` ... ``droneK`` (relative to the trainer's, as ``orbit launch train
--graphs K`` starts them): per graph its own subscriptions, :class:`GraphLink` (assembler,
acting state, OU noise and recurrent state) and ``cmd_vel`` publisher, so no stamp or piece of
one graph meets another's; every graph acts with the same current policy. With more than one
graph an episode's transitions are held until it ends and then stored together (the buffer's
episodes never interleave; an episode still open at shutdown is not stored); the updates still
follow every transition as it completes.
``graphs:=0`` (default) is the single graph on the node's own topics.

``/trainer/stats`` (DiagnosticArray, one per stored transition, stamped t_k) reports buffer
size, transitions, episodes, updates, dropped steps and the last losses by name; the losses
are also logged every ``log_period`` s and at every episode end. Malformed messages are
logged and dropped; a step waiting longer than ``teacher_timeout`` for a_MPC is warned about.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image

from orbit_msgs_py import codecs
from orbit_msgs_py.contract import TOPICS
from orbit_msgs_py.names import GRAPH_NAMESPACE
from orbit_msgs_py.runtime import (
    NodeStartError,
    OrbitNode,
    Settable,
    StepAnswer,
    run,
    stats_message,
)
from orbit_policy.checkpoint import CheckpointError
from orbit_policy.config import PolicyConfig
from orbit_policy.nets import Hidden
from orbit_policy.observation import IMAGE_ONLY, ODOMETRY_KEYS, odometry_keys
from orbit_sim.scene import SceneError
from orbit_trainer import assembly
from orbit_trainer.assembly import StepInfo, StepParts, Transition, TransitionAssembler
from orbit_trainer.buffer import ReplayBuffer
from orbit_trainer.config import DDPGConfig, TrainConfig
from orbit_trainer.ddpg import DDPGAgent
from orbit_trainer.guard import TransitionGuard, health_counters
from orbit_trainer.loop import (
    load_buffer,
    open_run,
    run_scene,
    update_agent,
    write_checkpoint,
)
from orbit_trainer.noise import OUNoise

STATS_TOPIC = "trainer/stats"
TRAIN_PARAMS = ("scene", "seed", "out", "checkpoint_every", "torch_threads", "save_buffer")
POLICY_PARAMS = ("trunk", "recurrent")
NODE_INPUTS = ("image", "shot_lag", "shot", *ODOMETRY_KEYS)
"""Observation keys the node can give a policy: the image, what the step info records and
the odometry keys."""
WARN_THROTTLE_S = 2.0
WATCH_PERIOD_S = 0.5
INPUT_ROLES = ("step_info", "reward", "teacher_cmd_vel", "odom", "image")
"""The trainer's subscriptions per graph, in creation order (``odom`` only for a policy that
takes odometry keys; the image last: the sim's start-up barrier counts image subscriptions
as "ready")."""


class GraphLink:
    """One graph the trainer learns from: where its topics are, the assembly of its
    transitions and the state of the step it acts on."""

    def __init__(self, prefix: str, step_ns: int, require_mpc: bool, require_odom: bool,
                 noise: OUNoise) -> None:
        self.prefix = prefix
        """Prefix of its topic names (``drone1/``), or "" for the node's own topics."""
        self.assembler = TransitionAssembler(step_ns, require_mpc=require_mpc,
                                             require_odom=require_odom)
        self.noise = noise
        self.hidden: Hidden = None
        self.answer: StepAnswer | None = None
        """The ``cmd_vel`` answers to the graph's steps."""
        self.acting_episode: int | None = None
        self.waiting: tuple[int, float] | None = None
        self.held: list[Transition] = []
        """Transitions of the open episode not stored yet (with more than one graph)."""
        self.episode_return = 0.0


class TrainerNode(OrbitNode):
    """Acts, stores and learns on every lockstep step of the graph."""

    def __init__(self) -> None:
        super().__init__("orbit_trainer")
        self.ddpg, self.train, self.policy = self.configs()
        self.takes_odometry = any(k in ODOMETRY_KEYS for k in self.policy.inputs)
        self.wait_for_teacher = self.param("wait_for_teacher", True,
                                           "act only once a_MPC of the step is in")
        self.teacher_timeout = self.param("teacher_timeout", 2.0,
                                          "warn when a step waits this long for a_MPC (s)",
                                          dynamic=Settable("teacher_timeout", low=0.0))
        self.log_period = self.param("log_period", 10.0, "log the losses every N s",
                                     dynamic=Settable("log_period", low=0.0))
        try:
            scene = run_scene(self.train)
        except (SceneError, FileNotFoundError) as exc:
            raise NodeStartError(f"scene {self.train.scene!r}: {exc}") from None
        if self.train.checkpoint_every < 1 or self.train.torch_threads < 1:
            raise NodeStartError("checkpoint_every and torch_threads must be >= 1")
        torch.set_num_threads(self.train.torch_threads)
        self.scene = scene.to_dict()
        self.size = scene.camera.size
        self.out = Path(self.train.out)
        self.agent = DDPGAgent(self.policy, self.ddpg, seed=self.train.seed)
        self.buffer = ReplayBuffer(self.ddpg.buffer_size, (self.size, self.size, 3),
                                   seed=self.train.seed, keys=self.policy.inputs)
        self.guard = TransitionGuard(self.policy.action_high)
        self.episode = 0
        self.env_steps = 0
        self.best_score = -math.inf
        self.wall_s0 = 0.0
        self.resume()
        graphs = self.param("graphs", 0, "0: the graph on this node's own topics; K: the K "
                            "graphs in the namespaces drone1 ... droneK (relative)")
        if graphs < 0:
            raise NodeStartError(f"graphs must be >= 0, got {graphs}")
        self.links = self.graph_links(graphs, codecs.sec_to_ns(scene.dt))

        for link in self.links:
            link.answer = StepAnswer(self.contract_publisher("cmd_vel",
                                                             self.link_topic(link, "cmd_vel")))
        self.stats_pub = self.stats_publisher(STATS_TOPIC)
        callbacks = {"step_info": self.on_info, "reward": self.on_reward,
                     "teacher_cmd_vel": self.on_teacher, "odom": self.on_odom,
                     "image": self.on_image}
        for role in (r for r in INPUT_ROLES if r != "odom" or self.takes_odometry):
            for link in self.links:
                self.contract_subscription(role, functools.partial(callbacks[role], link),
                                           self.link_topic(link, role))
        self.steady_timer(WATCH_PERIOD_S, self.on_watch)

        self.t0 = time.perf_counter()
        self.losses: dict[str, float] = {}
        self.unsaved = False
        self.checkpoint_due = False
        """An episode ended on a ``checkpoint_every`` boundary: checkpoint once answered."""
        self.get_logger().info(
            f"{'baseline' if self.ddpg.baseline else 'distilled'} DDPG into {self.out}: "
            f"{len(self.buffer)} transitions, episode {self.episode}, learning after "
            f"{max(self.ddpg.learning_starts, self.ddpg.batch_size)}, wait_for_teacher="
            f"{self.wait_for_teacher}, graphs {[link.prefix or '.' for link in self.links]}")

    def graph_links(self, graphs: int, step_ns: int) -> list[GraphLink]:
        """One link on the node's own topics (``graphs`` 0, acting with the agent's own noise
        process, which a checkpoint saves), else one per namespace, each with its own OU
        noise seeded from the run's seed and the graph's index."""
        require = (not self.ddpg.baseline, self.takes_odometry)
        if graphs == 0:
            return [GraphLink("", step_ns, *require, self.agent.noise)]
        d = self.ddpg
        return [GraphLink(GRAPH_NAMESPACE.format(i) + "/", step_ns, *require,
                          OUNoise(3, d.ou_theta, d.ou_sigma, d.ou_dt,
                                  seed=int(np.random.SeedSequence([self.train.seed, i])
                                           .generate_state(1)[0])))
                for i in range(1, graphs + 1)]

    def link_topic(self, link: GraphLink, role: str) -> str | None:
        """The topic of ``role`` in the graph of ``link`` (None: the ``<role>_topic``
        parameter's, for the node's own graph)."""
        return self.resolve_topic_name(link.prefix + TOPICS[role].name) if link.prefix else None

    def configs(self) -> tuple[DDPGConfig, TrainConfig, PolicyConfig]:
        """The run's configurations from the parameters (defaults of the dataclasses)."""
        ddpg = self.fields(DDPGConfig)
        if self.param("baseline", False, "plain DDPG: distill_lambda = 0"):
            ddpg["distill_lambda"] = 0.0
        inputs = list(self.param("inputs", list(IMAGE_ONLY), "PolicyConfig.inputs: observation "
                                 f"keys of the policy, of {NODE_INPUTS}"))
        if self.param("shot_lag", False, "alias of inputs:=[image,shot_lag]"):
            inputs = [*inputs, *(["shot_lag"] if "shot_lag" not in inputs else [])]
        unknown = [k for k in inputs if k not in NODE_INPUTS]
        if unknown:
            raise NodeStartError(f"inputs {unknown}: the trainer node can only give "
                                 f"{NODE_INPUTS}")
        try:
            return (DDPGConfig(**ddpg), TrainConfig(**self.fields(TrainConfig, TRAIN_PARAMS)),
                    PolicyConfig(**self.fields(PolicyConfig, POLICY_PARAMS),
                                 inputs=tuple(inputs)))
        except (TypeError, ValueError) as exc:
            raise NodeStartError(f"training parameters: {exc}") from None

    def fields(self, cls: type, names: tuple[str, ...] | None = None) -> dict[str, Any]:
        """Parameters for the fields ``names`` (default: all) of a config dataclass."""
        return {f.name: self.param(f.name, f.default, f"{cls.__name__}.{f.name}")
                for f in dataclasses.fields(cls) if names is None or f.name in names}

    def resume(self) -> None:
        """Open the run directory; continue the run saved in it, if any."""
        try:
            state = open_run(self.train, self.ddpg, self.policy)
            if state is None:
                return
            self.agent.load_state_dict(state["agent"])
            if (self.out / "buffer.npz").exists():
                self.buffer = load_buffer(self.out / "buffer.npz", self.policy)
        except (ValueError, CheckpointError) as exc:
            raise NodeStartError(str(exc)) from None
        self.episode = int(state["episode"])
        self.env_steps = int(state["env_steps"])
        self.best_score = float(state["best_score"])
        self.wall_s0 = float(state["wall_s"])
        torch.set_rng_state(state["torch_rng"])
        self.get_logger().warn(f"resuming {self.out} at episode {self.episode}")

    # --- inputs -------------------------------------------------------------------------------

    def on_image(self, link: GraphLink, msg: Image) -> None:
        self.take(link, msg, "image",
                  lambda m: {"obs": codecs.decode_image(m, self.size, self.size).copy()})

    def on_info(self, link: GraphLink, msg: DiagnosticArray) -> None:
        self.take(link, msg, "step info",
                  lambda m: {"info": StepInfo.from_dict(codecs.decode_step_info(m))})

    def on_reward(self, link: GraphLink, msg: DiagnosticArray) -> None:
        self.take(link, msg, "reward", lambda m: {"reward": codecs.decode_reward(m)["total"]})

    def on_odom(self, link: GraphLink, msg: Odometry) -> None:
        def keys(m: Odometry) -> dict[str, Any]:
            odom = codecs.decode_odom(m)
            return {"odom": odometry_keys(odom.position[2], odom.velocity, odom.yaw)}

        self.take(link, msg, "odometry", keys)

    def on_teacher(self, link: GraphLink, msg: TwistStamped) -> None:
        self.take(link, msg, "teacher action",
                  lambda m: {"mpc_action": codecs.decode_twist_stamped(m)})

    def take(self, link: GraphLink, msg: Any, what: str,
             decode: Callable[[Any], dict[str, Any]]) -> None:
        """Decode one piece of ``link``'s graph (malformed ones are dropped), store, learn,
        answer its step, then write a checkpoint that came due."""
        try:
            pieces = decode(msg)
            ns = codecs.stamp_ns(msg)
        except ValueError as exc:
            self.reject(what, exc)
            return
        if "obs" in pieces and ns == link.answer.ns:
            link.answer.resend(ns)
            return
        parts = link.assembler.add(ns, **pieces)
        self.learn(link, link.assembler.drain())
        if parts is not None:
            self.answer(link, parts)
        if self.checkpoint_due:
            self.checkpoint()

    def on_watch(self) -> None:
        """Warn while a step waits for the teacher's action."""
        for link in self.links:
            if link.waiting is None:
                continue
            ns, since = link.waiting
            age = time.perf_counter() - since
            if age > self.teacher_timeout:
                topic = self.resolve_topic_name(link.prefix + TOPICS["teacher_cmd_vel"].name)
                self.get_logger().warn(
                    f"{link.prefix}step at {codecs.ns_to_sec(ns):.1f} s waits for {topic} for "
                    f"{age:.1f} s (is the teacher running? wait_for_teacher:=false acts "
                    "without)", throttle_duration_sec=WARN_THROTTLE_S)

    # --- acting and learning ------------------------------------------------------------------

    def answer(self, link: GraphLink, step: StepParts) -> None:
        """Publish the command of a step once its inputs are in, once per stamp."""
        if step.ns == link.answer.ns or step.obs is None or step.info is None:
            return
        if step.info.final:
            link.answer.publish(step.ns, Twist())
            return
        if (step.action is not None or (step.info.step > 0 and step.reward is None)
                or (self.takes_odometry and step.odom is None)):
            return
        if self.wait_for_teacher and step.mpc_action is None:
            if link.waiting is None or link.waiting[0] != step.ns:
                link.waiting = (step.ns, time.perf_counter())
            return
        if step.info.episode != link.acting_episode:  # noise and recurrent state restart
            link.noise.reset()
            link.hidden = None
            link.acting_episode = step.info.episode
        obs = step.observation()
        missing = [k for k in self.policy.inputs if k not in obs]
        if missing:
            self.get_logger().error(
                f"the policy takes {missing}, and the step info does not carry it: not acting",
                throttle_duration_sec=WARN_THROTTLE_S)
            return
        action, link.hidden = self.agent.act_from(obs, link.hidden, link.noise)
        link.answer.publish(step.ns, codecs.encode_twist(action))
        link.waiting = None
        link.assembler.add(step.ns, action=action)

    def learn(self, link: GraphLink, transitions: list[Transition]) -> None:
        """Store each transition (with several graphs: its whole episode, once it ends) and
        run the updates of ``orbit train`` after it."""
        for t in transitions:
            link.held.append(t)
            if len(self.links) == 1 or t.terminated or t.truncated:
                for held in link.held:
                    assembly.store(self.buffer, held, self.guard)
                link.held = []
            self.env_steps += 1
            link.episode_return += t.reward
            self.unsaved = True
            updates = update_agent(self.agent, self.buffer, self.ddpg, self.env_steps)
            if updates:
                self.losses = updates[-1]
                self.get_logger().info(f"{self.progress()}; {self.loss_text()}",
                                       throttle_duration_sec=self.log_period)
            if t.terminated or t.truncated:
                self.end_episode(link, t)
            self.stats_pub.publish(stats_message("orbit/trainer", t.ns, {
                "buffer": len(self.buffer), "transitions": self.env_steps,
                "episodes": self.episode, "updates": self.agent.num_updates,
                "dropped_steps": sum(self.dropped().values()),
                "late_pieces": sum(link.assembler.late for link in self.links),
                "bad_msgs": self.bad_msgs,
                **health_counters(self.guard, self.agent),
                **self.losses}))

    def end_episode(self, link: GraphLink, t: Transition) -> None:
        """Count and log the episode; every ``checkpoint_every`` episodes a checkpoint is due
        (written by :meth:`take` once the step is answered)."""
        self.episode += 1
        end = "terminated" if t.terminated else "truncated"
        self.get_logger().info(
            f"{link.prefix}sim episode {t.episode} {end} after {t.step + 1} steps, return "
            f"{link.episode_return:+.3f}: {self.episode} episodes, {self.progress()}; "
            f"{self.loss_text()}")
        link.episode_return = 0.0
        if self.episode % self.train.checkpoint_every == 0:
            self.checkpoint_due = True

    def dropped(self) -> Counter[str]:
        """Steps the assemblers dropped, by reason, over every graph."""
        return sum((link.assembler.dropped for link in self.links), Counter())

    def progress(self) -> str:
        dropped = dict(self.dropped())
        return (f"{self.env_steps} transitions, buffer {len(self.buffer)}, "
                f"{self.agent.num_updates} updates, dropped steps {dropped or 0}")

    def loss_text(self) -> str:
        if not self.losses:
            return "no updates yet"
        return " ".join(f"{k}={v:.4g}" for k, v in self.losses.items())

    def checkpoint(self) -> None:
        """Write state.pt, buffer.npz and last.safetensors as ``orbit train`` does."""
        write_checkpoint(self.out, self.agent, self.buffer if self.train.save_buffer else None,
                         self.scene, self.train.seed, {
                             "episode": self.episode, "env_steps": self.env_steps,
                             "best_score": self.best_score,
                             "wall_s": self.wall_s0 + time.perf_counter() - self.t0,
                             "env_rng": None})
        self.unsaved = self.checkpoint_due = False
        self.get_logger().info(f"checkpoint in {self.out}: {self.progress()}")

    def on_shutdown(self) -> None:
        """Leave a zero command behind and checkpoint what was learnt since the last one."""
        for link in self.links:
            link.answer.final_zero()
        if self.unsaved:
            self.checkpoint()


def main(args: list[str] | None = None) -> int:
    """Console script ``orbit-trainer``."""
    return run(TrainerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

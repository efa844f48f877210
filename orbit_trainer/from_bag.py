"""Replay transitions from recorded runs (``orbit train --from-bag``, ``orbit bench bag``).

Only the five topics a transition is made of are read (six for a policy that takes odometry
keys: ``/odom`` too): the other channels of a recording are
skipped inside each chunk before anything is parsed (:meth:`BagReader.messages` in file
order), and the messages are decoded straight from their CDR bytes
(:data:`orbit_msgs_py.codecs.CDR_READERS`) unless ``decoder="rclpy"`` asks for rclpy's
deserialisation. Both give the same fields, so the same transitions. The pieces are joined by
stamp with the trainer node's :class:`~orbit_trainer.assembly.TransitionAssembler`, at the
step period the bag itself records (:func:`step_period_ns`). The module imports no rclpy
and no message package (rclpy only once ``decoder="rclpy"`` is used).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Any, Literal

from orbit_msgs_py import cdr
from orbit_msgs_py.bag_reader import BagError, BagReader
from orbit_msgs_py.names import IMAGE_HEIGHT, IMAGE_WIDTH, TOPIC_NAMES, TOPIC_TYPES, absolute_name
from orbit_msgs_py.validate import MessageError
from orbit_policy.config import PolicyConfig
from orbit_policy.observation import ODOMETRY_KEYS, odometry_keys
from orbit_trainer.assembly import StepInfo, Transition, TransitionAssembler, store
from orbit_trainer.buffer import ReplayBuffer
from orbit_trainer.guard import TransitionGuard

Decoder = Literal["cdr", "rclpy"]
IMAGE_TOPIC, STEP_INFO_TOPIC, REWARD_TOPIC, CMD_TOPIC = (
    absolute_name(TOPIC_NAMES[role]) for role in ("image", "step_info", "reward", "cmd_vel"))
TRANSITION_TOPICS = {absolute_name(TOPIC_NAMES[role]): TOPIC_TYPES[role]
                     for role in ("image", "step_info", "reward", "teacher_cmd_vel", "cmd_vel")}
"""Topic -> expected type of every piece of a transition."""
ODOM_TOPIC = absolute_name(TOPIC_NAMES["odom"])
STEP_TOPICS = (STEP_INFO_TOPIC, IMAGE_TOPIC)
"""The topics that mark a step as seen: ``/cmd_vel`` answers the newest of them."""


def _pieces(topic: str, msg: Any) -> tuple[int, dict[str, Any]]:
    """Stamp and assembler pieces of a decoded message (``/cmd_vel`` has no stamp: -1)."""
    if topic == CMD_TOPIC:
        return -1, {"action": cdr.decode_twist(msg)}
    ns = cdr.stamp_ns(msg)
    if topic == IMAGE_TOPIC:
        return ns, {"obs": cdr.decode_image(msg, IMAGE_HEIGHT, IMAGE_WIDTH).copy()}
    if topic == STEP_INFO_TOPIC:
        return ns, {"info": StepInfo.from_dict(cdr.decode_step_info(msg))}
    if topic == REWARD_TOPIC:
        return ns, {"reward": cdr.decode_reward(msg)["total"]}
    if topic == ODOM_TOPIC:
        odom = cdr.decode_odom(msg)
        return ns, {"odom": odometry_keys(odom.position[2], odom.velocity, odom.yaw)}
    return ns, {"mpc_action": cdr.decode_twist_stamped(msg)}


def _rclpy_reader(type_name: str) -> Callable[[bytes], Any]:
    from rclpy.serialization import deserialize_message

    from orbit_msgs_py.contract import msg_class

    cls = msg_class(type_name)

    def deserialize(data: bytes) -> Any:
        try:
            return deserialize_message(data, cls)
        except RuntimeError as exc:  # rclpy's RMWError on a short or corrupt payload
            raise MessageError(f"rclpy cannot deserialize it: {exc}") from None

    return deserialize


def _readers(reader: BagReader, decoder: Decoder, odometry: bool,
             ) -> dict[str, Callable[[Any], Any]]:
    """Topic -> payload reader for the transition topics the bag has (with ``odometry``,
    ``/odom`` too); BagError on a topic recorded with another type than the contract's."""
    topics = {**TRANSITION_TOPICS, **({ODOM_TOPIC: TOPIC_TYPES["odom"]} if odometry else {})}
    readers = {}
    for topic, type_name in reader.topics.items():
        expected = topics.get(topic)
        if expected is None:
            continue
        if type_name != expected:
            raise BagError(f"{reader.path}: topic {topic} has type {type_name or '(none)'}, "
                           f"expected {expected}")
        readers[topic] = (cdr.CDR_READERS[type_name] if decoder == "cdr"
                          else _rclpy_reader(type_name))
    return readers


def step_period_ns(reader: BagReader, read: Callable[[Any], Any]) -> int | None:
    """The step period T (ns) of a recording, from its step infos (``read`` turns a payload
    into a message): step k of an episode is stamped ``offset + k * T``, so two step infos of
    one episode, steps k < j, give T = (t_j - t_k) / (j - k) exactly. That is the period the
    recording's stamps were made with, whatever scene the reader has. Only the first steps are
    read (file order). None when no episode has two steps (then there is no transition either);
    BagError when the stamps are not whole steps apart. Malformed step infos are skipped."""
    first: dict[int, tuple[int, int]] = {}
    for m in reader.messages(topics=STEP_INFO_TOPIC, decode="raw", log_time_order=False):
        try:
            msg = read(m.message)
            info = cdr.decode_step_info(msg)
        except MessageError:
            continue
        k, ns = int(info["step"]), cdr.stamp_ns(msg)
        k0, ns0 = first.setdefault(int(info["episode"]), (k, ns))
        if k == k0:
            continue
        period, rest = divmod(ns - ns0, k - k0)
        if period <= 0 or rest:
            raise BagError(f"{reader.path}: steps {k0} and {k} of episode {info['episode']} are "
                           f"stamped {ns0} and {ns} ns: not whole steps of one period apart")
        return period
    return None


def bag_transitions(paths: list[str], require_mpc: bool = True, decoder: Decoder = "cdr",
                    odometry: bool = False) -> tuple[list[Transition], dict[str, int]]:
    """The replay transitions of recorded runs, joined by stamp; with ``odometry`` each
    observation also holds the odometry keys of its step's ``/odom``.

    Image, step info, reward, ``/teacher/cmd_vel`` and ``/odom`` carry the stamp of their step;
    the action of step k is the sim's record of the command it executed, in the step info
    of step k + 1. Bags without that record fall back to ``/cmd_vel``, which has no stamp
    and, as in the sim, is the action of the newest step whose step info or image was
    received before it (both are published after everything a responder acts on, and the
    next step's only after the sim took the command); a recorder under load may receive
    topics out of order, and such a step is dropped for lack of an action. Each bag is assembled
    on its own (stamps restart per run). A malformed message is dropped and counted. Returns
    the transitions and the counts of dropped steps and malformed messages by reason; a bag
    that cannot be read raises :class:`BagError`. Each bag is joined at its own step period
    (:func:`step_period_ns`).
    """
    if decoder not in ("cdr", "rclpy"):
        raise ValueError(f"decoder must be 'cdr' or 'rclpy', not {decoder!r}")
    transitions: list[Transition] = []
    dropped: Counter[str] = Counter()
    for path in paths:
        newest = -1
        with BagReader(path) as reader:
            readers = _readers(reader, decoder, odometry)
            step_ns = (step_period_ns(reader, readers[STEP_INFO_TOPIC])
                       if STEP_INFO_TOPIC in readers else None)
            if step_ns is None:
                continue
            if odometry and ODOM_TOPIC not in readers:
                raise BagError(f"{path}: the policy takes odometry keys and the bag has no "
                               f"{ODOM_TOPIC}")
            assembler = TransitionAssembler(step_ns, require_mpc=require_mpc,
                                            require_odom=odometry)
            for m in reader.messages(topics=list(readers), decode="raw", log_time_order=False):
                try:
                    ns, pieces = _pieces(m.topic, readers[m.topic](m.message))
                except ValueError:  # MessageError, or StepInfo's own check
                    dropped[f"malformed {m.topic}"] += 1
                    continue
                if m.topic == CMD_TOPIC:
                    ns = newest
                elif m.topic in STEP_TOPICS:
                    newest = max(newest, ns)
                if ns >= 0 and assembler.add(ns, **pieces) is not None:
                    transitions.extend(assembler.drain())
        transitions.extend(assembler.drain(final=True))
        dropped.update(assembler.dropped)
    return transitions, dict(dropped)


def prefill(buffer: ReplayBuffer, paths: list[str], require_mpc: bool = True,
            guard: TransitionGuard | None = None) -> dict[str, Any]:
    """Store the transitions of recorded runs in a replay buffer through ``guard`` (None: one
    with the default policy's velocity box); what was stored, dropped and rejected.
    Every observation must hold the keys the buffer stores (the step infos record the shot
    lag and the shot, ``/odom`` gives the odometry keys), else BagError and nothing is
    stored."""
    guard = guard or TransitionGuard(PolicyConfig().action_high)
    odometry = any(k in ODOMETRY_KEYS for k in buffer.keys)
    transitions, dropped = bag_transitions(paths, require_mpc, odometry=odometry)
    missing = sorted({k for t in transitions for o in (t.obs, t.next_obs)
                      for k in buffer.keys if k not in o})
    if missing:
        raise BagError(f"the policy takes {missing}, and these bags' step infos do not record "
                       "it (recorded before the sim published it)")
    stored = [t for t in transitions if store(buffer, t, guard)]
    return {"transitions": len(stored), "episodes": sum(t.first for t in stored),
            "dropped": dropped, "rejected": dict(guard.rejected)}

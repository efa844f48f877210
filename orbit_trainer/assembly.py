"""Replay transitions from per-step pieces joined by their exact stamp (ROS-free).

Step k of an episode is stamped ``t_k`` (integer ns, ``t_{k+1} = t_k + step_ns``; see
``orbit_msgs_py.names``). Its pieces are the image, the step info (episode, step index k,
terminated, truncated, and the onboard keys it records: the shot lag and the commanded shot),
for a policy that takes them the odometry keys of the step's ``/odom``
(:func:`orbit_policy.observation.odometry_keys`), the reward r_k of the transition that led
to it (from step 1 on), the teacher's a_MPC for o_k and the executed action a_k (the command
answering step k; the sim's record of it in the step info of step k + 1, when present,
replaces a command attributed by arrival order). The transition of step k is

    (o_k, a_k, a_MPC_k, r_{k+1}, o_{k+1}, terminated_{k+1}, truncated_{k+1})

with the pieces of step k+1 at ``t_k + step_ns``; a terminal step (terminated or truncated)
ends the transition before it and starts none, and step 0 ends none.

Pieces may arrive in any order. :meth:`TransitionAssembler.add` stores one piece by stamp in
a :class:`~orbit_msgs_py.stamp_join.StampJoin` (the first value of a piece wins: it is what
the node acted on; the join has no bound of its own, stale steps are dropped here);
:meth:`drain` resolves the pending steps oldest first and returns the completed transitions
in stamp order. A step is waited for until a piece at least ``max_lag`` steps newer has been
seen (or more than ``4 * max_lag`` steps are pending); then it is dropped and counted in
``dropped`` by what it lacked, e.g. ``"no action"``, ``"no previous step"`` (a step k > 0
whose step k - 1 never came, as when joining mid-episode) or ``"episode cut"`` (the next
stamp starts a new episode, the sim's ``~/reset``). A piece for a stamp already resolved is
ignored and counted in ``late`` (e.g. the teacher's answer to a terminal step). A step-0
info older than every resolved stamp means the source restarted (its stamps begin again):
the pending steps are dropped (``"restart"``) and assembly starts over.

:func:`store` appends a transition to a :class:`~orbit_trainer.buffer.ReplayBuffer` through
a :class:`~orbit_trainer.guard.TransitionGuard` (which rejects and counts corrupt ones); a
transition marked ``first`` (an episode start, or the step after a gap) opens a new buffer
episode with its o_k. The observation o_k of a transition is the image with the step info's
onboard keys (:meth:`StepInfo.observation`) and the odometry keys
(:meth:`StepParts.observation`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from orbit_msgs_py.names import STEP_INFO_ACTION, STEP_INFO_SHOT
from orbit_msgs_py.stamp_join import StampJoin
from orbit_policy.observation import Observation
from orbit_trainer.buffer import ReplayBuffer
from orbit_trainer.guard import TransitionGuard

MAX_LAG_STEPS = 8
"""Steps a pending step is waited for, counted from the newest stamp seen."""
EPISODE_CUT = "episode cut"


@dataclass(frozen=True)
class StepInfo:
    """What the trainer needs of a step's info: its place and whether it ends the episode."""

    episode: int
    step: int
    terminated: bool = False
    truncated: bool = False
    action: tuple[float, float, float] | None = None
    """The command the sim executed in the previous step, when the info records it."""
    shot_lag: float | None = None
    """The onboard shot-lag estimate of the step (rad), when the info records it."""
    shot: tuple[float, float, float] | None = None
    """The commanded shot (signed radius, altitude, speed), when the info records it."""

    def observation(self) -> dict[str, np.ndarray]:
        """The onboard observation keys this info records (``shot_lag``, ``shot``)."""
        out = {}
        if self.shot_lag is not None:
            out["shot_lag"] = np.array([self.shot_lag], np.float32)
        if self.shot is not None:
            out["shot"] = np.array(self.shot, np.float32)
        return out

    @property
    def final(self) -> bool:
        """The episode ends with this step: no action is taken from it."""
        return self.terminated or self.truncated

    @classmethod
    def from_dict(cls, info: Mapping[str, Any]) -> StepInfo:
        """From a decoded step info dict; ValueError unless the flags are booleans."""
        flags = {k: info.get(k, False) for k in ("terminated", "truncated")}
        for key in ("episode", "step"):
            if isinstance(info.get(key), bool) or not isinstance(info.get(key), int):
                raise ValueError(f"step info {key} = {info.get(key)!r} is not an integer")
        for key, value in flags.items():
            if not isinstance(value, bool):
                raise ValueError(f"step info {key} = {value!r} is not a boolean")
        action, shot = (_triple(info, keys, what) for keys, what in (
            (STEP_INFO_ACTION, "action"), (STEP_INFO_SHOT, "shot")))
        lag = info.get("shot_lag")
        if lag is not None and not (isinstance(lag, float) and math.isfinite(lag)):
            raise ValueError(f"step info shot_lag = {lag!r} is not a finite float")
        return cls(int(info["episode"]), int(info["step"]), **flags, action=action,
                   shot_lag=lag, shot=shot)


def _triple(info: Mapping[str, Any], keys: tuple[str, str, str], what: str,
            ) -> tuple[float, float, float] | None:
    """Three finite floats of ``info`` under ``keys`` (None if none is there)."""
    if not any(k in info for k in keys):
        return None
    values = [info.get(k) for k in keys]
    if not all(isinstance(v, float) and math.isfinite(v) for v in values):
        raise ValueError(f"step info {what} {values} is not three finite floats")
    return (values[0], values[1], values[2])


@dataclass
class StepParts:
    """The pieces of one step that have arrived so far (None: not yet)."""

    ns: int
    obs: np.ndarray | None = None
    info: StepInfo | None = None
    reward: float | None = None
    mpc_action: np.ndarray | None = None
    action: np.ndarray | None = None
    odom: dict[str, np.ndarray] | None = None
    """The odometry keys of the step's ``/odom``."""

    def observation(self) -> dict[str, np.ndarray]:
        """o_k: the image, the step info's onboard keys and the odometry keys that are in."""
        return {"image": self.obs, **self.info.observation(), **(self.odom or {})}


@dataclass(frozen=True)
class Transition:
    """One complete transition of step ``step`` (stamp ``ns`` of o_k) of ``episode``."""

    ns: int
    episode: int
    step: int
    obs: Observation
    """o_k: the image, the onboard keys of the step info and the odometry keys."""
    action: np.ndarray
    mpc_action: np.ndarray
    reward: float
    next_obs: Observation
    terminated: bool
    truncated: bool
    first: bool
    """Does not continue the previous transition (an episode start or a gap before it)."""


class TransitionAssembler:
    """Joins step pieces by stamp into transitions; see the module docstring."""

    def __init__(self, step_ns: int, require_mpc: bool = True, require_odom: bool = False,
                 max_lag: int = MAX_LAG_STEPS) -> None:
        if step_ns <= 0 or max_lag < 1:
            raise ValueError(f"need step_ns > 0 and max_lag >= 1, got {step_ns}, {max_lag}")
        self.step_ns = int(step_ns)
        self.require_mpc = require_mpc
        """Without it a missing a_MPC is stored as zeros (baseline DDPG ignores it)."""
        self.require_odom = require_odom
        """A step waits for its odometry keys (the policy takes them)."""
        self.max_lag = max_lag
        self.max_pending = 4 * max_lag
        self._steps = StampJoin(max_pending=None, restarts_on=(), first_wins=True)
        """The pieces by stamp; its ``last``: every stamp up to it was emitted or dropped."""
        self.dropped: Counter[str] = self._steps.dropped
        self._newest = -1
        self._chain: int | None = None
        """The stamp a transition must have to continue the last one."""

    def __len__(self) -> int:
        """Pending steps."""
        return len(self._steps)

    @property
    def late(self) -> int:
        """Pieces ignored because their stamp was already resolved."""
        return self._steps.late

    def add(self, ns: int, *, obs: np.ndarray | None = None, info: StepInfo | None = None,
            reward: float | None = None, mpc_action: np.ndarray | None = None,
            action: np.ndarray | None = None, odom: dict[str, np.ndarray] | None = None,
            ) -> StepParts | None:
        """Store the given pieces of step ``ns``; its parts, or None for a resolved stamp."""
        if info is not None and info.step == 0 and ns < self._steps.last:
            self._steps.restart(ns)
            self._newest = -1
            self._chain = None
        if ns > self._steps.last and self._steps.peek(ns) is None:
            self._newest = max(self._newest, ns)
        if self._steps.add(ns, obs=obs, info=info, reward=reward, mpc_action=mpc_action,
                           action=action, odom=odom) is None:
            return None
        if info is not None and info.action is not None and info.step > 0:
            # the sim's record of the command it executed in the previous step replaces any
            # action attributed to that step by arrival order
            self._steps.replace(ns - self.step_ns,
                                action=np.asarray(info.action, dtype=np.float32))
        return self._step(ns)

    def _step(self, ns: int) -> StepParts | None:
        """The pieces of pending step ``ns`` so far (None: not pending)."""
        parts = self._steps.peek(ns)
        return None if parts is None else StepParts(ns, **parts)

    def drain(self, final: bool = False) -> list[Transition]:
        """Resolve pending steps oldest first: the completed transitions, in stamp order.

        With ``final`` (the end of a recording) every step still incomplete is dropped.
        """
        out: list[Transition] = []
        while self._steps:
            ns = self._steps.oldest()
            parts = self._step(ns)
            need = self._needs(parts)
            stale = (final or self._newest - ns >= self.max_lag * self.step_ns
                     or len(self._steps) > self.max_pending)
            if need is None:
                transition = self._transition(parts)
                if transition is not None:
                    out.append(transition)
            elif need == "previous step" and stale:
                self.dropped["no previous step"] += 1
                self._steps.take(ns - self.step_ns)
                continue
            elif need == EPISODE_CUT:
                self.dropped[EPISODE_CUT] += 1
            elif stale:
                self.dropped[f"no {need}"] += 1
            else:
                break
            self._steps.take(ns)
        return out

    def _needs(self, p: StepParts) -> str | None:
        """What step ``p`` still lacks (None: it can be resolved now)."""
        if p.info is None:
            return "info"
        if p.info.step > 0 and p.ns - self.step_ns > self._steps.last:
            return "previous step"
        if p.info.final:
            return None
        nxt = self._step(p.ns + self.step_ns)
        nxt_info = nxt.info if nxt is not None else None
        if nxt_info is not None and (nxt_info.episode, nxt_info.step) != (p.info.episode,
                                                                         p.info.step + 1):
            return EPISODE_CUT
        for name, value in (("image", p.obs), ("action", p.action),
                            ("teacher action", p.mpc_action if self.require_mpc else 0),
                            ("odometry", p.odom if self.require_odom else 0),
                            ("next info", nxt_info), ("next image", nxt and nxt.obs),
                            ("next odometry", nxt and nxt.odom if self.require_odom else 0),
                            ("reward", nxt and nxt.reward)):
            if value is None:
                return name
        return None

    def _transition(self, p: StepParts) -> Transition | None:
        """The transition of a complete step (None for a terminal one)."""
        if p.info.final:
            return None
        nxt = self._step(p.ns + self.step_ns)
        first = self._chain != p.ns
        self._chain = None if nxt.info.final else nxt.ns
        mpc = p.mpc_action if p.mpc_action is not None else np.zeros_like(p.action)
        return Transition(p.ns, p.info.episode, p.info.step, p.observation(), p.action, mpc,
                          nxt.reward, nxt.observation(), nxt.info.terminated,
                          nxt.info.truncated, first)


def store(buffer: ReplayBuffer, t: Transition, guard: TransitionGuard) -> bool:
    """Append a transition to the replay buffer through ``guard`` (a first one starts a buffer
    episode; one without a key the buffer stores is rejected); False when it was rejected."""
    return guard.store(buffer, t.obs, t.action, t.mpc_action, t.reward, t.next_obs,
                       t.terminated, t.truncated, first=t.first)

"""One join of per-stamp parts, for every node that acts on a complete step (ROS-free).

Every per-step message carries its step's exact stamp (integer ns, see
:mod:`orbit_msgs_py.names`), and a node that needs several of them (the teacher: odometry,
reference path and step info; the policy: image, heading and step) joins them by that stamp,
never by arrival order. :class:`StampJoin` holds the parts of each pending stamp until the
caller takes one:

* **parts required per stamp**: :meth:`StampJoin.add` stores parts (a later value replaces
  the earlier, or with ``first_wins`` the first one stays: what the node acted on) and
  :meth:`StampJoin.ready` says when a stamp has every required one; the stamp stays pending
  until :meth:`StampJoin.take`, so a caller that still waits for something else (the
  teacher: its episode's obstacles) finds it again in :meth:`StampJoin.ready_stamps`;
* **bounded pending stamps**: beyond ``max_pending`` the oldest inserted stamp is dropped
  (counted in ``dropped["evicted"]``; None: the caller bounds them, as the trainer's
  assembler does by dropping stale steps);
* **drop older-than-last**: taking a stamp drops every older pending one, and a part for the
  stamp last taken or an older one is ignored and counted in ``late`` (e.g. a lockstep
  re-publication of the step already answered);
* **restart detection**: a part in ``restarts_on`` (None: any part) for a stamp older than the
  last one taken means the source restarted and its stamps begin again: the pending stamps
  newer than it (of the old run) are dropped (``dropped["restart"]``), ``restarts`` counts it,
  and joining starts over from that stamp (:meth:`StampJoin.restart` does it for a caller
  that tells a restart by a part's value, as the trainer's assembler by a step-0 info).

A drone's camera and flight controller stamp their messages apart, so onboard an image has no
odometry of its exact stamp. :class:`NearestStamp` pairs each stamp of one stream with the
value of another stream nearest it within a tolerance (message_filters' ApproximateTime for
two topics, with the faster one cached); equal stamps, as the sim's, always pair exactly.
"""

from __future__ import annotations

import bisect
from collections import Counter
from collections.abc import Iterable
from typing import Any


class StampJoin:
    """Joins the parts of each stamp in any arrival order; see the module docstring."""

    def __init__(self, required: Iterable[str] = (), max_pending: int | None = 16,
                 restarts_on: Iterable[str] | None = None, first_wins: bool = False) -> None:
        self.required = tuple(required)
        """The parts a stamp needs to be ready."""
        if max_pending is not None and max_pending < 1:
            raise ValueError(f"need max_pending >= 1 or None, got {max_pending}")
        self.max_pending = max_pending
        self.first_wins = first_wins
        self.restarts_on = None if restarts_on is None else frozenset(restarts_on)
        """Parts that, at a stamp older than :attr:`last`, mean a restart (None: any)."""
        self.last = -1
        """The stamp last taken (-1: none since the start or the last restart)."""
        self.late = 0
        self.restarts = 0
        self.dropped: Counter[str] = Counter()
        self._pending: dict[int, dict[str, Any]] = {}

    def __len__(self) -> int:
        """Pending stamps."""
        return len(self._pending)

    def add(self, ns: int, **parts: Any) -> dict[str, Any] | None:
        """Store the given parts (None values are ignored) of stamp ``ns``; the stamp's parts
        so far, or None for a late part (or a stamp dropped at once as the oldest)."""
        parts = {k: v for k, v in parts.items() if v is not None}
        if ns < self.last and (self.restarts_on is None or not self.restarts_on.isdisjoint(parts)):
            self.restart(ns)
        if ns <= self.last:
            self.late += 1
            return None
        stored = self._pending.setdefault(ns, {})
        for key, value in parts.items():
            if not (self.first_wins and key in stored):
                stored[key] = value
        while self.max_pending is not None and len(self._pending) > self.max_pending:
            del self._pending[next(iter(self._pending))]
            self.dropped["evicted"] += 1
        return self._pending.get(ns)

    def replace(self, ns: int, **parts: Any) -> None:
        """Set parts of stamp ``ns`` over any earlier value (even with ``first_wins``); nothing
        for a stamp up to :attr:`last`."""
        if ns > self.last:
            self._pending.setdefault(ns, {}).update(parts)

    def ready(self, ns: int) -> bool:
        """Whether pending stamp ``ns`` has every required part."""
        stored = self._pending.get(ns)
        return stored is not None and all(k in stored for k in self.required)

    def peek(self, ns: int) -> dict[str, Any] | None:
        """The parts of pending stamp ``ns`` so far (None: not pending)."""
        return self._pending.get(ns)

    def ready_stamps(self) -> list[int]:
        """The pending stamps that have every required part, oldest first."""
        return sorted(ns for ns in self._pending if self.ready(ns))

    def oldest(self) -> int | None:
        """The oldest pending stamp (None: none)."""
        return min(self._pending, default=None)

    def take(self, ns: int) -> dict[str, Any] | None:
        """Remove stamp ``ns`` and every older pending one, and make ``ns`` :attr:`last`; its
        parts (None: it was not pending)."""
        parts = self._pending.pop(ns, None)
        for old in [s for s in self._pending if s < ns]:
            del self._pending[old]
        self.last = ns
        return parts

    def restart(self, ns: int) -> None:
        """The source restarted at stamp ``ns``: drop the pending stamps newer than it and
        join from scratch."""
        newer = [s for s in self._pending if s > ns]
        for old in newer:
            del self._pending[old]
        self.dropped["restart"] += len(newer)
        self.restarts += 1
        self.last = -1


class NearestStamp:
    """Pairs stamps (the images') with the cached value (odometry) of the nearest stamp within
    ``tolerance_ns``, values arriving in stamp order.

    :meth:`want` answers a stamp at once with the nearest value known when one at or after it
    is in (nothing nearer can come) or when the latest value before it lies within the
    tolerance (the latest odometry: no wait); otherwise the stamp waits, and :meth:`add`
    answers it with the first value at or after it. A stamp whose nearest value is farther
    than the tolerance is counted in ``unmatched`` and never answered. ``keep`` values are
    cached and ``max_waiting`` stamps wait (the oldest beyond it unmatched). A value older
    than the latest (or a stamp older than the whole cache) means its source restarted: the
    cache starts over.
    """

    def __init__(self, tolerance_ns: int, keep: int = 64, max_waiting: int = 16) -> None:
        if tolerance_ns < 0 or keep < 1 or max_waiting < 1:
            raise ValueError(f"need tolerance_ns >= 0, keep >= 1 and max_waiting >= 1, got "
                             f"{tolerance_ns}, {keep}, {max_waiting}")
        self.tolerance_ns, self.keep, self.max_waiting = tolerance_ns, keep, max_waiting
        self.unmatched = 0
        """Stamps no value came near enough to."""
        self._stamps: list[int] = []
        self._values: list[Any] = []
        self._waiting: list[int] = []

    def want(self, ns: int) -> Any | None:
        """The value paired with stamp ``ns``, or None (it waits, or is unmatched)."""
        if self._stamps and ns < self._stamps[0] - self.tolerance_ns:
            self._clear()  # older than everything cached: the stamps began again
        i = bisect.bisect_left(self._stamps, ns)
        if i < len(self._stamps) or (i and ns - self._stamps[i - 1] <= self.tolerance_ns):
            return self._nearest(ns, i)
        if ns not in self._waiting:  # a stamp asked again (a re-published image) waits once
            self._waiting.append(ns)
        if len(self._waiting) > self.max_waiting:
            self._waiting.pop(0)
            self.unmatched += 1
        return None

    def add(self, ns: int, value: Any) -> list[tuple[int, Any]]:
        """Cache ``value`` of stamp ``ns``; the waiting stamps it settles, each with its value
        (unmatched ones left out)."""
        if self._stamps and ns < self._stamps[-1]:
            self._clear()
        self._stamps.append(ns)
        self._values.append(value)
        if len(self._stamps) > self.keep:
            del self._stamps[0], self._values[0]
        settled = [w for w in self._waiting if w <= ns]
        self._waiting = [w for w in self._waiting if w > ns]
        paired = ((w, self._nearest(w, bisect.bisect_left(self._stamps, w))) for w in settled)
        return [(w, v) for w, v in paired if v is not None]

    def _nearest(self, ns: int, i: int) -> Any | None:
        """The value nearest ``ns`` among the cached ones around index ``i`` (bisect's), if
        within the tolerance; else counted unmatched."""
        near = min((j for j in (i - 1, i) if 0 <= j < len(self._stamps)),
                   key=lambda j: abs(self._stamps[j] - ns))
        if abs(self._stamps[near] - ns) > self.tolerance_ns:
            self.unmatched += 1
            return None
        return self._values[near]

    def _clear(self) -> None:
        self._stamps, self._values, self._waiting = [], [], []

"""StampJoin: the one per-stamp join of the policy, teacher and trainer nodes (plain pytest)."""

from __future__ import annotations

import pytest

from orbit_msgs_py.stamp_join import NearestStamp, StampJoin

T = 400_000_000


def test_parts_join_in_any_order_and_stay_until_taken():
    join = StampJoin(("a", "b"))
    assert join.add(2 * T, b=2) == {"b": 2} and not join.ready(2 * T)
    assert join.add(T, a=1, b=None) == {"a": 1}  # None values are no parts
    assert join.add(T, b=1) == {"a": 1, "b": 1} and join.ready(T)
    join.add(2 * T, a=2)
    assert join.ready_stamps() == [T, 2 * T] and join.oldest() == T
    assert join.add(T, a=10) == {"a": 10, "b": 1}  # a later value replaces the earlier
    assert join.take(2 * T) == {"a": 2, "b": 2}
    assert len(join) == 0 and join.last == 2 * T  # taking a stamp drops the older ones
    assert join.take(3 * T) is None and join.last == 3 * T


def test_first_wins_and_replace():
    join = StampJoin(first_wins=True)
    join.add(T, a=1)
    assert join.add(T, a=2, b=3) == {"a": 1, "b": 3}
    join.replace(T, a=4)
    assert join.peek(T) == {"a": 4, "b": 3}
    join.take(T)
    join.replace(T, a=5)  # a resolved stamp stays resolved
    assert join.peek(T) is None and len(join) == 0


def test_a_part_for_the_last_or_an_older_stamp_is_late():
    join = StampJoin(("a",), restarts_on=("restart",))
    join.add(3 * T, a=3)
    join.take(3 * T)
    assert join.add(3 * T, a=3) is None and join.add(2 * T, a=2) is None
    assert join.late == 2 and len(join) == 0 and join.restarts == 0
    assert join.add(4 * T, a=4) == {"a": 4} and join.ready(4 * T)


def test_pending_stamps_are_bounded_oldest_inserted_first():
    join = StampJoin(("a", "b"), max_pending=3)
    for k in range(5):
        join.add(k * T, a=k)
    assert len(join) == 3 and join.dropped["evicted"] == 2
    assert join.peek(0) is None and join.peek(T) is None and join.peek(2 * T) == {"a": 2}
    join.add(4 * T, b=4)
    assert join.ready_stamps() == [4 * T]
    unbounded = StampJoin(max_pending=None)
    for k in range(100):
        unbounded.add(k * T, a=k)
    assert len(unbounded) == 100


def test_an_older_stamp_of_a_restart_part_starts_over():
    join = StampJoin(("a", "b"), restarts_on=("a",))
    join.add(5 * T, a=5, b=5)
    join.take(5 * T)
    join.add(6 * T, b=6)  # the old run's next step, never completed
    assert join.add(0, b=0) is None  # not a restart part: late
    assert join.late == 1 and join.restarts == 0
    assert join.add(0, a=0) == {"a": 0}  # a restart; b of stamp 0 came before it, and is lost
    assert join.restarts == 1 and join.last == -1 and join.dropped["restart"] == 1
    assert join.peek(6 * T) is None
    join.add(0, b=0)
    assert join.ready(0)


def test_any_part_restarts_by_default():
    join = StampJoin(("a", "b"))
    join.add(5 * T, a=5, b=5)
    join.take(5 * T)
    assert join.add(0, b=0) == {"b": 0} and join.restarts == 1 and join.late == 0
    join.add(0, a=0)
    assert join.take(0) == {"a": 0, "b": 0}


def test_bad_arguments():
    with pytest.raises(ValueError):
        StampJoin(("a",), max_pending=0)


MS = 1_000_000


def test_nearest_stamp_pairs_equal_stamps_exactly_in_either_order() -> None:
    near = NearestStamp(50 * MS)
    assert near.want(400 * MS) is None  # the image first: it waits for its odometry
    assert near.add(400 * MS, "odom400") == [(400 * MS, "odom400")]
    assert near.add(800 * MS, "odom800") == []  # the odometry first: cached
    assert near.want(800 * MS) == "odom800"
    assert near.unmatched == 0


def test_nearest_stamp_takes_the_latest_odometry_within_tolerance_at_once() -> None:
    near = NearestStamp(50 * MS)
    for t in range(0, 200, 20):  # 50 Hz odometry, stamped apart from the camera
        near.add(t * MS, t)
    assert near.want(193 * MS) == 180  # no later value yet: the latest, 13 ms old
    assert near.want(171 * MS) == 180  # both sides known: the nearer
    assert near.want(150 * MS) == 140  # a tie goes to the earlier one
    assert near.want(5 * MS) == 0


def test_nearest_stamp_waits_then_pairs_or_gives_up() -> None:
    near = NearestStamp(50 * MS)
    near.add(0, "a")
    assert near.want(100 * MS) is None  # the latest is 100 ms old: wait for a later one
    assert near.want(100 * MS) is None  # asked again (a re-published image): still one wait
    assert near.want(200 * MS) is None
    assert near.add(130 * MS, "b") == [(100 * MS, "b")]  # 30 ms after the first stamp
    assert near.add(300 * MS, "c") == []  # 200 ms: 70 ms from b, 100 ms from c
    assert near.unmatched == 1
    many = NearestStamp(10 * MS, max_waiting=2)
    for t in (100, 200, 300):
        assert many.want(t * MS) is None
    assert many.unmatched == 1  # the oldest of three waiting stamps
    assert many.add(300 * MS, "x") == [(300 * MS, "x")]
    assert many.unmatched == 2  # 200 ms: 100 ms from x


def test_nearest_stamp_starts_over_when_its_source_restarts() -> None:
    near = NearestStamp(50 * MS, keep=4)
    for t in (1000, 1400, 1800, 2200, 2600):
        near.add(t * MS, t)
    assert near.want(1000 * MS) is None  # older than the cache (keep 4): a restart, it waits
    assert near.add(1000 * MS, "new") == [(1000 * MS, "new")]
    assert near.add(0, "again") == []  # an older value: the odometry restarted
    assert near.want(0) == "again"
    with pytest.raises(ValueError, match="tolerance_ns >= 0"):
        NearestStamp(-1)

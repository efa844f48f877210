"""The onboard LiDAR collision shield: its core (plain pytest), the node, the fly wiring."""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist

from orbit_cli.launch import load_profile, publishes_command, set_start_barrier
from orbit_msgs_py import codecs
from orbit_msgs_py.contract import TOPICS
from orbit_msgs_py.runtime import STATS_QOS, stats_values
from orbit_policy.shield import Received, Shield, ShieldConfig, ShieldInputs

ANGLES = 2 * math.pi * np.arange(360) / 360
RANGE_MAX = 10.0
CFG = ShieldConfig()
TAU = CFG.period + CFG.margin
START_TIMEOUT = 90.0


def wall(distance: float, bearing: float) -> np.ndarray:
    """Ranges of a flat wall ``distance`` m away, its normal at ``bearing`` (rad)."""
    c = np.cos(ANGLES - bearing)
    r = np.where(c > 1e-9, distance / np.maximum(c, 1e-9), np.inf)
    return np.where(r < RANGE_MAX, r, RANGE_MAX)


def now_ns(ros) -> int:
    """The test node's (wall) clock: the stamp of a fresh message for the shield node."""
    return ros.node.get_clock().now().nanoseconds


def limit(cmd, ranges, altitude: float = 2.5, age: float | None = 0.0, cfg: ShieldConfig = CFG):
    return Shield(cfg).limit(np.array(cmd, float), ranges, ANGLES, altitude, age, RANGE_MAX)


def test_a_wall_ahead_limits_the_forward_speed_and_keeps_the_lateral() -> None:
    res = limit([3.0, 1.0, 0.2], wall(1.5, 0.0))
    assert res.velocity == pytest.approx([(1.5 - CFG.clearance) / TAU, 1.0, 0.2])
    assert res.changed and res.reason == "obstacle"
    assert res.removed == pytest.approx(math.hypot(3, 1, 0.2) - np.linalg.norm(res.velocity))


def test_a_wall_to_the_side_or_behind_leaves_forward_flight_alone() -> None:
    for bearing in (math.pi / 2, -math.pi / 2, math.pi):
        res = limit([2.5, 0.0, 0.0], wall(1.2, bearing))
        assert res.velocity == pytest.approx([2.5, 0.0, 0.0]) and not res.changed, bearing
    res = limit([1.0, 3.0, 0.0], wall(1.2, math.pi / 2))  # toward the side wall: limited
    assert res.velocity == pytest.approx([1.0, (1.2 - CFG.clearance) / TAU, 0.0])


def test_a_return_inside_the_clearance_allows_no_approach_but_leaving() -> None:
    ranges = np.full(360, np.inf)
    ranges[0] = 0.5 * CFG.clearance  # a post ahead, too close
    assert limit([2.0, 0.0, 0.0], ranges).velocity[0] == pytest.approx(0.0, abs=1e-9)
    assert limit([-2.0, 0.5, 0.0], ranges).velocity == pytest.approx([-2.0, 0.5, 0.0])
    out = limit([1.0, 1.0, 0.0], ranges).velocity
    assert out[0] <= 1e-9 and out[1] == pytest.approx(1.0)


def test_the_floor_and_the_ceiling_limit_the_vertical_speed() -> None:
    free = np.full(360, RANGE_MAX)
    res = limit([0.0, 0.0, -1.5], free, altitude=CFG.floor + 0.2)
    assert res.velocity[2] == pytest.approx(-0.2 / TAU) and res.reason == "floor"
    assert limit([0.0, 0.0, -1.0], free, altitude=CFG.floor - 0.5).velocity[2] == 0.0
    assert limit([0.0, 0.0, 1.0], free, altitude=CFG.floor - 0.5).velocity[2] == 1.0
    res = limit([1.0, 0.0, 1.5], free, altitude=CFG.ceiling - 0.1)
    assert res.velocity == pytest.approx([1.0, 0.0, 0.1 / TAU]) and res.reason == "ceiling"


def test_a_stale_or_missing_scan_or_altitude_means_hover() -> None:
    free = np.full(360, RANGE_MAX)
    for res, reason in ((limit([1, 1, 1], free, age=CFG.scan_timeout + 0.1), "stale scan"),
                        (Shield().limit(np.ones(3), None, None, 2.5, None), "no scan"),
                        (limit([1, 1, 1], free, altitude=None), "no altitude")):
        assert res.velocity.tolist() == [0, 0, 0] and res.changed and res.reason == reason
        assert res.removed == pytest.approx(math.sqrt(3))


def test_disabled_passes_every_command_through() -> None:
    cfg = ShieldConfig(enabled=False)
    res = limit([3.0, 0.0, -1.5], np.full(360, 0.1), altitude=0.0, age=None, cfg=cfg)
    assert res.velocity.tolist() == [3.0, 0.0, -1.5] and not res.changed


def test_it_never_adds_speed_and_always_keeps_the_clearance() -> None:
    """Random walls-and-posts scans: |out| <= |cmd|, and along the straight path of the
    limited command (sampled) no return comes closer than the clearance, or than it was."""
    rng = np.random.default_rng(0)
    shield = Shield()
    u = np.stack([np.cos(ANGLES), np.sin(ANGLES)], axis=1)
    for _ in range(300):
        ranges = np.full(360, RANGE_MAX)
        for _ in range(rng.integers(1, 4)):
            ranges = np.minimum(ranges, wall(rng.uniform(0.3, 3.0), rng.uniform(-np.pi, np.pi)))
        ranges[rng.integers(0, 360, 5)] = rng.uniform(0.2, 3.0, 5)
        cmd = rng.uniform(-3, 3, 3)
        res = shield.limit(cmd, ranges, ANGLES, rng.uniform(0, 8), 0.0, RANGE_MAX)
        assert np.linalg.norm(res.velocity) <= np.linalg.norm(cmd) + 1e-9
        pts = u * ranges[:, None]
        ret = ranges < RANGE_MAX
        keep = np.minimum(ranges[ret], CFG.clearance)
        for s in np.linspace(0, 1, 11):
            d = np.linalg.norm(pts[ret] - s * TAU * res.velocity[:2], axis=1)
            assert np.all(d >= keep - 1e-6)


def post(distance: float, bearing: float) -> np.ndarray:
    """Ranges of a thin post ``distance`` m away at ``bearing`` (rad), nothing else."""
    ranges = np.full(360, RANGE_MAX)
    ranges[round(math.degrees(bearing)) % 360] = distance
    return ranges


def test_a_box_top_below_the_lidar_plane_is_remembered_until_the_uav_is_clear_above_it() -> None:
    """A wall seen 1.5 m ahead at 2.5 m; the UAV climbs to 3.2 m, where the horizontal scan
    passes over the box top: the remembered wall still limits the forward speed and allows no
    descent; from 3.6 m (its top is below 3.2 m, more than the radius below) it no longer
    counts."""
    shield, free = Shield(), np.full(360, RANGE_MAX)
    shield.remember(0.0, wall(1.5, 0.0), ANGLES, RANGE_MAX, (0.0, 0.0, 0.0), 2.5)
    shield.remember(0.4, free, ANGLES, RANGE_MAX, (0.0, 0.0, 0.0), 3.2)
    res = shield.limit(np.array([3.0, 1.0, 0.0]), free, ANGLES, 3.2, 0.0, RANGE_MAX,
                       (0.0, 0.0, 0.0))
    assert res.velocity == pytest.approx([(1.5 - CFG.clearance) / TAU, 1.0, 0.0])
    assert res.reason == "obstacle"
    unaware = Shield().limit(np.array([3.0, 1.0, 0.0]), free, ANGLES, 3.2, 0.0, RANGE_MAX)
    assert not unaware.changed  # what the scan alone allows
    shield.remember(0.8, free, ANGLES, RANGE_MAX, (0.0, 0.0, 0.0), 3.6)
    res = shield.limit(np.array([3.0, 1.0, -0.5]), free, ANGLES, 3.6, 0.0, RANGE_MAX,
                       (0.0, 0.0, 0.0))
    assert not res.changed


def test_the_uav_stays_above_a_hidden_return_under_it() -> None:
    """A post seen 0.5 m away at 2.5 m, passed over from 3.0 m: over it, the UAV may descend
    only as far as 3.0 m + its radius."""
    shield, free = Shield(), np.full(360, RANGE_MAX)
    shield.remember(0.0, post(0.5, 0.0), ANGLES, RANGE_MAX, (0.0, 0.0, 0.0), 2.5)
    shield.remember(0.4, free, ANGLES, RANGE_MAX, (0.0, 0.0, 0.0), 3.0)
    res = shield.limit(np.array([0.0, 0.0, -1.5]), free, ANGLES, 3.5, 0.0, RANGE_MAX,
                       (0.0, 0.0, 0.0))
    assert res.velocity[2] == pytest.approx(-(3.5 - CFG.uav_radius - 3.0) / TAU)
    assert res.reason == "below"


def test_remembered_returns_follow_the_odometry_and_expire() -> None:
    """A post seen 1.5 m ahead from the origin; the UAV moves 0.5 m forward, turns left by 90
    degrees and climbs above it: the post is now 1.0 m to its right, so only a command to the
    right is limited; after ``memory`` seconds it is forgotten."""
    shield, free = Shield(), np.full(360, RANGE_MAX)
    shield.remember(0.0, post(1.5, 0.0), ANGLES, RANGE_MAX, (0.0, 0.0, 0.0), 2.5)
    pose = (0.5, 0.0, math.pi / 2)
    shield.remember(0.4, free, ANGLES, RANGE_MAX, pose, 3.0)
    right = shield.limit(np.array([0.0, -2.0, 0.0]), free, ANGLES, 3.0, 0.0, RANGE_MAX, pose)
    assert right.velocity == pytest.approx([0.0, -(1.0 - CFG.clearance) / TAU, 0.0], abs=1e-3)
    ahead = shield.limit(np.array([2.0, 0.0, 0.0]), free, ANGLES, 3.0, 0.0, RANGE_MAX, pose)
    assert not ahead.changed
    shield.remember(CFG.memory + 0.1, free, ANGLES, RANGE_MAX, pose, 3.0)
    assert not shield.limit(np.array([0.0, -2.0, 0.0]), free, ANGLES, 3.0, 0.0, RANGE_MAX,
                            pose).changed


S = 1_000_000_000
"""One second in ns."""


def inputs(cfg: ShieldConfig = CFG) -> ShieldInputs:
    return ShieldInputs(Shield(cfg))


def test_an_inputs_age_is_the_longer_of_its_stamp_age_and_its_receipt_age() -> None:
    rx = Received(stamp_ns=10 * S, receipt_s=100.0)
    assert rx.age(10 * S + S // 2, 100.1) == pytest.approx(0.5)  # the stamp is older
    assert rx.age(10 * S, 101.5) == pytest.approx(1.5)  # the node clock stopped
    assert rx.age(0, 100.2) == pytest.approx(0.2)  # the node clock reads 0 (no /clock yet)


def test_a_stopped_clock_makes_the_scan_stale_by_its_arrival() -> None:
    """A sim stops at t = 10 s (its clock with it): by stamp the last scan stays 0 s old; by
    arrival it ages, so commands hover and the watchdog's age passes scan_timeout."""
    state = inputs()
    free = np.full(360, RANGE_MAX)
    state.add_odom((0.0, 0.0, 0.0), 2.5, 10 * S, 10 * S, 50.0)
    state.add_scan(free, 0.0, ANGLES[1], RANGE_MAX, 10 * S, 10 * S, 50.0)
    assert state.limit(np.ones(3), 10 * S, 50.5).reason == "clear"
    assert state.age(10 * S, 50.5) == pytest.approx(0.5)
    res = state.limit(np.ones(3), 10 * S, 50.0 + CFG.scan_timeout + 0.1)
    assert res.reason == "stale scan" and not res.velocity.any()
    assert state.age(10 * S, 50.0 + CFG.scan_timeout + 0.1) > CFG.scan_timeout
    state.add_scan(free, 0.0, ANGLES[1], RANGE_MAX, 10 * S, 10 * S, 51.5)  # scan alive, odom not
    assert state.limit(np.ones(3), 10 * S, 51.5).reason == "no altitude"


def test_a_scan_stamped_ahead_of_the_clock_is_refused_and_counted() -> None:
    """Before the first /clock the node clock reads 0: a scan stamped 5 s is 5 s in the
    future, which used to count as fresh (age -5 s <= scan_timeout)."""
    state = inputs()
    free = np.full(360, RANGE_MAX)
    with pytest.raises(ValueError, match="ahead of the node clock"):
        state.add_scan(free, 0.0, ANGLES[1], RANGE_MAX, 5 * S, 0, 0.0)
    with pytest.raises(ValueError, match="ahead of the node clock"):
        state.add_odom((0.0, 0.0, 0.0), 2.5, 5 * S, 0, 0.0)
    assert state.future_stamps == 2 and state.scan is None and state.age(0, 0.0) is None
    assert state.limit(np.ones(3), 0, 0.0).reason == "no scan"
    ahead = int(CFG.future_tolerance * S)  # within the tolerance: taken
    state.add_scan(free, 0.0, ANGLES[1], RANGE_MAX, 5 * S + ahead, 5 * S, 0.0)
    assert state.scan is not None and state.future_stamps == 2


def test_a_scan_is_remembered_with_the_odometry_of_its_own_stamp() -> None:
    """Step 1's scan (a post 1.5 m ahead) arrives before step 1's odometry (the UAV moved from
    x = 0 to x = 2): it is remembered at x = 2 + 1.5, not at the step-0 pose (1.5), and the
    memory lookup waits for that pose."""
    state = inputs()
    state.add_odom((0.0, 0.0, 0.0), 2.5, 0, 0, 0.0)
    state.add_scan(post(1.5, 0.0), 0.0, ANGLES[1], RANGE_MAX, 1 * S, 1 * S, 0.4)
    assert len(state.shield.memory.t) == 0 and state.scan_pose is None
    state.add_odom((2.0, 0.0, 0.0), 2.5, 1 * S, 1 * S, 0.4)
    np.testing.assert_allclose(state.shield.memory.xy, [[3.5, 0.0]], atol=1e-9)
    assert state.shield.memory.t.tolist() == [1.0] and state.scan_pose == (2.0, 0.0, 0.0)
    state.add_scan(post(1.5, 0.0), 0.0, ANGLES[1], RANGE_MAX, 1 * S, 1 * S, 0.8)  # re-sent
    assert state.scan_pose == (2.0, 0.0, 0.0) and len(state.shield.memory.t) == 1
    assert state.scan.receipt_s == 0.8  # a re-sent step is a sign of life


def test_the_fly_profiles_put_the_shield_between_policy_and_sim() -> None:
    for name in ("fly", "fly-compare"):
        profile = load_profile(name)
        policy, shield = profile.node("policy"), profile.node("shield")
        assert policy.params["cmd_vel_topic"] == TOPICS["policy_cmd_vel"].name == "policy/cmd_vel"
        assert shield.module == "orbit_policy.shield_node" and shield.params["enabled"] is True
        assert not publishes_command(policy) and publishes_command(shield)
        set_start_barrier(profile)
        sim = profile.node("sim").params
        assert sim["wait_for_command"] is True and sim["wait_for_subscribers"] == 1


def start_shield_node(procs, ros, scan_timeout: float):
    """A shield node process, the test's publishers of its inputs (by role) and what it
    publishes on /cmd_vel and shield/stats (in the root namespace)."""
    node = procs.node("orbit_policy.shield_node", "-p", f"scan_timeout:={scan_timeout}")
    pubs = {role: ros.node.create_publisher(TOPICS[role].msg_type, TOPICS[role].name,
                                            TOPICS[role].qos)
            for role in ("scan", "odom", "policy_cmd_vel")}
    out: list[Twist] = []
    ros.node.create_subscription(Twist, "/cmd_vel", out.append, TOPICS["cmd_vel"].qos)
    stats: list[DiagnosticArray] = []
    ros.node.create_subscription(DiagnosticArray, "/shield/stats", stats.append, STATS_QOS)
    return node, pubs, out, stats


def test_the_shield_node_limits_toward_a_close_return_and_hovers_on_a_stale_scan(
        procs, ros) -> None:
    timeout = 0.6
    node, pubs, out, stats = start_shield_node(procs, ros, timeout)
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                          and ros.node.count_publishers("/cmd_vel") > 0, START_TIMEOUT), \
        procs.output(node)
    ros.spin_for(0.5)
    ranges = wall(1.5, 0.0)
    bad = codecs.encode_scan(ranges[:100], now_ns(ros), RANGE_MAX, angle_min=0.0)  # 100 beams
    pubs["scan"].publish(bad)
    pubs["scan"].publish(codecs.encode_scan(ranges, now_ns(ros), RANGE_MAX, angle_min=0.0))
    future = codecs.encode_scan(np.full(360, RANGE_MAX), now_ns(ros) + 10 * S, RANGE_MAX,
                                angle_min=0.0)  # the latest, but 10 s ahead: not taken
    pubs["scan"].publish(future)
    pubs["odom"].publish(codecs.encode_odom(np.array([0.0, 0.0, 2.5]), 0.0, np.zeros(3),
                                            now_ns(ros)))
    ros.spin_for(0.2)
    pubs["policy_cmd_vel"].publish(codecs.encode_twist(np.array([3.0, 1.0, 0.0])))
    assert ros.spin_until(lambda: len(out) >= 1, 5.0), procs.output(node)
    want = [(1.5 - CFG.clearance) / TAU, 1.0, 0.0]  # float32 ranges
    assert codecs.decode_twist(out[0]) == pytest.approx(want, abs=1e-4)
    ros.spin_until(lambda: len(stats) >= 1, 2.0)
    values = stats_values(stats[-1])
    assert values["bad_msgs"] == "2" and values["future_stamps"] == "1", values
    assert values["active_steps"] == "1", values
    ros.spin_for(2 * timeout)  # no scan since: the watchdog hovers
    assert len(out) >= 2 and all(codecs.decode_twist(m).tolist() == [0, 0, 0] for m in out[1:])
    code, log = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, log


def test_the_shield_is_transparent_in_the_graph_from_the_first_step(procs, ros) -> None:
    """The sim (lockstep, paper scene from [0, 0], no return near) flies what the policy
    commands, step by step, through the shield, even though the policy's command link to the
    shield is made 3 s after the sim could start: the shield advertises /cmd_vel only once its
    inputs are connected, so the sim's start barrier waits for the whole command path. (Before,
    step 0 went out while the policy's commands still reached nobody, and it was never flown.)
    The answer to step 2 comes 1.5 s late, beyond scan_timeout: the lockstep sim's clock waits
    with it (by stamp the scan stays fresh), and it re-publishes the waiting step every
    ``resend`` s, more often than scan_timeout (so by arrival it stays fresh too): no
    watchdog zero is flown instead."""
    steps, slow_step, delay, resend = 6, 2, 1.5, 0.4
    assert delay > CFG.scan_timeout > resend
    sim = procs.node("orbit_sim.node", "-p", "mode:=lockstep", "-p", "start:=0,0",
                     "-p", f"max_steps:={steps}", "-p", "wait_for_subscribers:=1",
                     "-p", f"lockstep_resend:={resend}")
    shield = procs.node("orbit_policy.shield_node", "-p", "use_sim_time:=true")
    step_ns = codecs.sec_to_ns(0.4)
    sent: dict[int, list[float]] = {}
    unanswered: list[int] = []
    infos: list[dict] = []
    policy: list = []
    late: list[tuple[float, np.ndarray]] = []

    def on_image(msg) -> None:
        ns = codecs.stamp_ns(msg)
        if ns in sent or ns in unanswered:
            return  # a re-published step: answered once, as the policy node does
        if not policy:
            unanswered.append(ns)
            return
        sent[ns] = [0.3, 0.1 * (len(sent) % 3) - 0.1, 0.05 * (len(sent) % 2)]
        if ns == slow_step * step_ns:
            late.append((time.monotonic() + delay, codecs.encode_twist(np.array(sent[ns]))))
        else:
            policy[0].publish(codecs.encode_twist(np.array(sent[ns])))

    def finished() -> bool:
        """Publish the late answer when it is due; whether the last step is in."""
        if late and time.monotonic() >= late[0][0]:
            policy[0].publish(late.pop()[1])
        return any(i["step"] == steps for i in infos)

    image = TOPICS["image"]
    ros.node.create_subscription(image.msg_type, image.name, on_image, image.qos)
    info = TOPICS["step_info"]
    ros.node.create_subscription(
        info.msg_type, info.name,
        lambda m: infos.append({**codecs.decode_step_info(m), "ns": codecs.stamp_ns(m)}),
        info.qos)
    assert ros.spin_until(lambda: ros.node.count_publishers(image.name) > 0
                          and ros.node.count_subscribers("/policy/cmd_vel") > 0,
                          START_TIMEOUT), procs.output(sim) + procs.output(shield)
    ros.spin_for(3.0)  # the sim sees our image subscription: it could start by now
    cmd = TOPICS["policy_cmd_vel"]
    policy.append(ros.node.create_publisher(cmd.msg_type, cmd.name, cmd.qos))
    done = ros.spin_until(finished, 60.0)
    assert not unanswered, f"steps published before the command path existed: {unanswered}"
    assert done, procs.output(sim)
    flown = list({i["ns"]: i for i in infos if i["step"] >= 1}.values())  # once per re-send
    assert len(flown) == steps
    for i in flown:
        want = sent[i["ns"] - step_ns]
        got = [i[k] for k in ("action_x", "action_y", "action_z")]
        assert got == pytest.approx(want, abs=1e-6), (i["step"], got, want)
    assert procs.wait(sim, 30)[0] == 0
    code, log = procs.stop(shield, signal.SIGINT, ros, 15.0)
    assert code == 0, log


def test_the_shield_node_hovers_while_the_odometry_is_stale(procs, ros) -> None:
    """Fresh scans but no odometry for longer than scan_timeout: no altitude, so hover (each
    command answered by zero, and the watchdog's zeros); fresh odometry lets commands through
    again."""
    timeout = 0.6
    node, pubs, out, stats = start_shield_node(procs, ros, timeout)
    assert ros.spin_until(lambda: ros.node.count_publishers("/cmd_vel") > 0
                          and ros.node.count_subscribers("/cmd_vel") > 0, START_TIMEOUT), \
        procs.output(node)
    ros.spin_for(0.5)
    free = np.full(360, RANGE_MAX)

    def scan() -> None:
        pubs["scan"].publish(codecs.encode_scan(free, now_ns(ros), RANGE_MAX, angle_min=0.0))

    def command(v: list[float], with_odom: bool) -> np.ndarray:
        """Publish a fresh scan (and odometry), then the command; the shield's answer."""
        n = len(out)
        scan()
        if with_odom:
            pubs["odom"].publish(codecs.encode_odom(np.array([0.0, 0.0, 2.5]), 0.0, np.zeros(3),
                                                    now_ns(ros)))
        ros.spin_for(0.1)
        pubs["policy_cmd_vel"].publish(codecs.encode_twist(np.array(v)))
        assert ros.spin_until(lambda: len(out) > n, 5.0), procs.output(node)
        return codecs.decode_twist(out[-1])

    assert command([1.0, 0.5, 0.2], True).tolist() == pytest.approx([1.0, 0.5, 0.2])
    for _ in range(int(2 * timeout / 0.2)):  # scans keep coming, odometry does not
        scan()
        ros.spin_for(0.2)
    assert command([1.0, 0.5, 0.2], False).tolist() == [0.0, 0.0, 0.0]
    assert ros.spin_until(lambda: stats and stats_values(stats[-1])["reason"] == "no altitude",
                          2.0)
    assert int(stats_values(stats[-1])["stale_zeros"]) >= 1  # the watchdog hovered meanwhile
    assert command([1.0, 0.5, 0.2], True).tolist() == pytest.approx([1.0, 0.5, 0.2])
    code, log = procs.stop(node, signal.SIGINT, ros, 15.0)
    assert code == 0, log

"""Tests of the MPC teacher (orbit_mpc): closed loop, solvers, fallbacks, smoothing, frames."""

from __future__ import annotations

import logging

import casadi as ca
import numpy as np
import pytest

from orbit_mpc import MPCConfig, MPCResult, OrbitMPC, base_to_world, world_to_base
from orbit_mpc.bench import (
    ORBIT_RADIUS,
    TARGET,
    bench_mpc,
    clearance,
    closed_loop,
    default_scenario,
)
from orbit_mpc.model import kinematics, stage_cost

STEPS = 150


@pytest.fixture(scope="module")
def scenario():
    return default_scenario()


@pytest.fixture(scope="module")
def fatrop_loop(scenario):
    q0, reference, spheres = scenario
    mpc = OrbitMPC(MPCConfig())
    return mpc, closed_loop(mpc, q0, reference, spheres, STEPS)


def _bearing(xy: np.ndarray) -> np.ndarray:
    return np.arctan2(xy[..., 1] - TARGET[1], xy[..., 0] - TARGET[0])


def _mean_cosine(actions: np.ndarray) -> float:
    a, b = actions[1:], actions[:-1]
    norms = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    return float(np.mean(np.sum(a * b, axis=1) / np.maximum(norms, 1e-9)))


def _ref_window(reference, k: int, cfg: MPCConfig) -> np.ndarray:
    return np.stack([reference((k + j + 1) * cfg.dt) for j in range(cfg.horizon)])


# ----------------------------------------------------------------------------- closed loop
def test_closed_loop_avoids_spheres_and_tracks_orbit(fatrop_loop, scenario):
    mpc, out = fatrop_loop
    _, _, spheres = scenario
    pos = out["positions"]
    assert out["success_rate"] == 1.0
    assert out["fallbacks"] == 0 and mpc.stats["fallbacks"] == 0
    assert mpc.stats["solves"] == STEPS
    assert out["min_clearance_m"] >= -1e-3
    assert min(clearance(p, spheres) for p in pos) == pytest.approx(out["min_clearance_m"])
    assert out["min_z"] >= mpc.cfg.z_min - 1e-4
    # The orbit passes 0.5 m from the obstacle centre: the MPC must have touched the sphere.
    assert out["min_clearance_m"] < 0.05

    radius = np.linalg.norm(pos[:, :2] - TARGET, axis=1)
    converged = int(np.argmax(np.abs(radius - ORBIT_RADIUS) < 0.5))
    assert converged < 30
    # Steps where the obstacle is not in the way: bearing > 0.6 rad (3.6 m of arc) from it.
    obstacle = _bearing(spheres[0, :2])
    gap = np.abs((_bearing(pos[:, :2]) - obstacle + np.pi) % (2 * np.pi) - np.pi)
    free = np.arange(len(pos)) >= converged
    free &= gap > 0.6
    rmse = float(np.sqrt(np.mean((radius[free] - ORBIT_RADIUS) ** 2)))
    assert free.sum() > 80
    assert rmse < 0.5, rmse
    # Near the obstacle the vehicle really deviates from the circle.
    assert np.max(np.abs(radius[converged:] - ORBIT_RADIUS)) > 0.5


def test_actions_respect_velocity_box(fatrop_loop):
    mpc, out = fatrop_loop
    assert np.all(np.abs(out["actions"]) <= np.asarray(mpc.cfg.v_max) + 1e-6)


def test_ipopt_and_fatrop_agree(scenario, fatrop_loop):
    _, reference, spheres = scenario
    _, out = fatrop_loop
    cfg = MPCConfig()
    fatrop, ipopt = OrbitMPC(cfg), OrbitMPC(MPCConfig(solver="ipopt"))
    for mpc in (fatrop, ipopt):
        mpc.set_spheres(spheres)
    # Cold starts at the start, mid-convergence and near the obstacle (steps 0, 10, 33).
    for k in (0, 10, 33):
        q = out["positions"][k]
        a_prev = out["actions"][k - 1] if k else np.zeros(3)
        q_ref = _ref_window(reference, k, cfg)
        fatrop.reset()
        ipopt.reset()
        r_f, r_i = fatrop.solve(q, a_prev, q_ref), ipopt.solve(q, a_prev, q_ref)
        assert r_f.success and r_i.success
        np.testing.assert_allclose(r_f.action, r_i.action, atol=5e-3)
        np.testing.assert_allclose(r_f.plan, r_i.plan, atol=5e-3)


# ----------------------------------------------------------------------------- fallbacks
def _trapped(mpc: OrbitMPC) -> tuple[np.ndarray, np.ndarray]:
    """q at the centre of a 5 m sphere: q_1 is at most |v_max| T = 1.8 m away, so eq. 5
    cannot hold at k = 1 and the NLP is infeasible."""
    q = np.array([0.0, 0.0, 2.5])
    mpc.set_spheres(np.array([[0.0, 0.0, 2.5, 5.0]]))
    return q, np.tile([8.0, 0.0, 2.5], (mpc.cfg.horizon, 1))


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_infeasible_without_plan_hovers(solver, caplog):
    mpc = OrbitMPC(MPCConfig(solver=solver))
    q, q_ref = _trapped(mpc)
    with caplog.at_level(logging.WARNING, logger="orbit_mpc.solver"):
        res = mpc.solve(q, np.zeros(3), q_ref)
    assert isinstance(res, MPCResult)
    assert not res.success and res.fallback == "hover"
    np.testing.assert_array_equal(res.action, np.zeros(3))
    assert res.plan.shape == (mpc.cfg.horizon, 3)
    assert mpc.stats == {"solves": 1, "fallbacks": 1, "failures": 1, "rejected": 0,
                         "timeouts": 0}
    assert any("fallback=hover" in rec.getMessage() for rec in caplog.records)


def test_infeasible_after_good_solve_uses_shifted_plan():
    mpc = OrbitMPC(MPCConfig())
    q = np.array([0.0, 0.0, 2.5])
    q_ref = np.tile([8.0, 0.0, 2.5], (mpc.cfg.horizon, 1))
    good = mpc.solve(q, np.zeros(3), q_ref)
    assert good.success and good.fallback == ""
    mpc.set_spheres(np.array([[0.0, 0.0, 2.5, 5.0]]))
    res = mpc.solve(q, good.action, q_ref)
    assert not res.success and res.fallback == "shifted"
    np.testing.assert_allclose(res.action, good.plan[1])
    np.testing.assert_allclose(res.plan[:-1], good.plan[1:])
    assert mpc.stats["fallbacks"] == 1 and mpc.stats["failures"] == 1


def test_solver_exception_never_escapes(monkeypatch):
    mpc = OrbitMPC(MPCConfig())
    q = np.array([0.0, 0.0, 2.5])
    q_ref = np.tile([8.0, 0.0, 2.5], (mpc.cfg.horizon, 1))
    good = mpc.solve(q, np.zeros(3), q_ref)

    def boom(*_args):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(mpc, "_solver", boom)
    results = [mpc.solve(q, good.action, q_ref) for _ in range(mpc.cfg.horizon + 1)]
    kinds = [r.fallback for r in results]
    # The plan lasts N - 1 more steps, then the vehicle brakes to a hover.
    assert kinds == ["shifted"] * (mpc.cfg.horizon - 1) + ["hover", "hover"]
    for k, r in enumerate(results[: mpc.cfg.horizon - 1]):
        np.testing.assert_allclose(r.action, good.plan[k + 1])
    assert mpc.stats["fallbacks"] == mpc.cfg.horizon + 1
    assert mpc.stats["failures"] == mpc.cfg.horizon + 1
    assert mpc.stats["solves"] == mpc.cfg.horizon + 2


def test_reset_drops_previous_plan_and_nan_input_falls_back():
    mpc = OrbitMPC(MPCConfig())
    q = np.array([0.0, 0.0, 2.5])
    q_ref = np.tile([8.0, 0.0, 2.5], (mpc.cfg.horizon, 1))
    assert mpc.solve(q, np.zeros(3), q_ref).success
    mpc.reset()
    res = mpc.solve(np.array([np.nan, 0.0, 2.5]), np.zeros(3), q_ref)
    assert res.fallback == "hover"
    assert mpc.stats["fallbacks"] == 1 and mpc.stats["failures"] == 0
    assert mpc.solve(q, np.zeros(3), q_ref).success


def test_set_spheres_validation_and_margin():
    mpc = OrbitMPC(MPCConfig(n_spheres=2, sphere_margin=0.3))
    with pytest.raises(ValueError, match="n_spheres"):
        mpc.set_spheres(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="radius"):
        mpc.set_spheres(np.array([[0.0, 0.0, 0.0, -1.0]]))
    mpc.set_spheres(np.array([[4.0, 0.0, 2.5, 1.0]]))
    q, q_ref = np.array([0.0, 0.0, 2.5]), np.tile([4.0, 0.0, 2.5], (mpc.cfg.horizon, 1))
    res = mpc.solve(q, np.zeros(3), q_ref)
    assert res.success
    traj = q + mpc.cfg.dt * np.cumsum(res.plan, axis=0)
    assert np.min(np.linalg.norm(traj - [4.0, 0.0, 2.5], axis=1)) >= 1.3 - 1e-3


# ----------------------------------------------------------------------------- smoothing
def test_delta_smoothing_is_smoother_than_literal(scenario, fatrop_loop):
    q0, reference, spheres = scenario
    _, delta = fatrop_loop
    literal = closed_loop(OrbitMPC(MPCConfig(smoothing="literal")), q0, reference, spheres, STEPS)
    assert literal["success_rate"] == 1.0
    stats = {}
    for name, out in (("delta", delta), ("literal", literal)):
        a = out["actions"][10:]
        stats[name] = (_mean_cosine(a), float(np.mean(np.linalg.norm(np.diff(a, axis=0), axis=1))))
    print(f"mean cos(a_k, a_k-1) / mean |a_k - a_k-1| [m/s]: {stats}")
    # Observed (defaults, w_action=0.1, w_smooth=1): delta ~0.99 / ~0.3, literal ~-0.6 / ~6.6.
    # The printed a_{k-1}^T a_k rewards reversing the action, so literal oscillates.
    assert stats["delta"][0] > 0.95
    assert stats["delta"][0] > stats["literal"][0] + 0.5
    assert stats["delta"][1] < 0.5 * stats["literal"][1]


# ----------------------------------------------------------------------------- model
def test_model_is_numpy_and_casadi_polymorphic():
    q, a = np.array([1.0, 2.0, 3.0]), np.array([0.5, -1.0, 0.25])
    np.testing.assert_allclose(kinematics(q, a, 0.4), [1.2, 1.6, 3.1])  # eq. 3
    sym = ca.SX.sym("a", 3)
    f = ca.Function("f", [sym], [kinematics(q, sym, 0.4)])
    np.testing.assert_allclose(np.asarray(f(a)).ravel(), [1.2, 1.6, 3.1])

    q_d, a_prev = np.array([1.0, 2.0, 4.0]), np.array([1.0, 0.0, 0.0])
    delta_cfg = MPCConfig(w_track=2.0, w_action=0.5, w_smooth=3.0)
    literal_cfg = MPCConfig(w_track=2.0, w_action=0.5, w_smooth=3.0, smoothing="literal")
    base = 2.0 * 1.0 + 0.5 * float(a @ a)
    assert stage_cost(q, q_d, a, a_prev, delta_cfg) == pytest.approx(
        base + 3.0 * float((a - a_prev) @ (a - a_prev))
    )
    assert stage_cost(q, q_d, a, a_prev, literal_cfg) == pytest.approx(base + 3.0 * 0.5)
    g = ca.Function("g", [sym], [stage_cost(q, q_d, sym, a_prev, delta_cfg)])
    assert float(g(a)) == pytest.approx(stage_cost(q, q_d, a, a_prev, delta_cfg))


# ----------------------------------------------------------------------------- frames
def test_frames_round_trip_and_90_degrees():
    rng = np.random.default_rng(0)
    vecs, yaws = rng.normal(size=(20, 3)), rng.uniform(-np.pi, np.pi, 20)
    for v, yaw in zip(vecs, yaws, strict=True):
        np.testing.assert_allclose(base_to_world(world_to_base(v, yaw), yaw), v, atol=1e-12)
        np.testing.assert_allclose(world_to_base(base_to_world(v, yaw), yaw), v, atol=1e-12)
    # Facing +y (yaw = 90 deg): world +x is on the vehicle's right, i.e. base -y.
    np.testing.assert_allclose(
        world_to_base(np.array([1.0, 0.0, 0.5]), np.pi / 2), [0.0, -1.0, 0.5], atol=1e-12
    )
    np.testing.assert_allclose(
        base_to_world(np.array([1.0, 0.0, -0.3]), np.pi / 2), [0.0, 1.0, -0.3], atol=1e-12
    )
    batch = world_to_base(vecs, np.pi / 2)
    np.testing.assert_allclose(batch[:, 0], vecs[:, 1])
    np.testing.assert_allclose(batch[:, 1], -vecs[:, 0])


# ----------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("horizon", 0),
        ("horizon", 2.5),
        ("dt", 0.0),
        ("w_track", -1.0),
        ("w_action", -0.1),
        ("w_smooth", float("nan")),
        ("smoothing", "cross"),
        ("solver", "snopt"),
        ("z_min", 0.0),
        ("v_max", (3.0, 3.0)),
        ("v_max", (3.0, 0.0, 1.0)),
        ("n_spheres", -1),
        ("sphere_margin", -0.5),
    ],
)
def test_config_validation_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        MPCConfig(**{field: value})


def test_config_defaults():
    cfg = MPCConfig()
    assert (cfg.horizon, cfg.dt, cfg.smoothing, cfg.solver) == (10, 0.4, "delta", "fatrop")
    assert cfg.v_max == (3.0, 3.0, 1.5) and cfg.n_spheres == 8 and cfg.z_min == 0.5


# ----------------------------------------------------------------------------- bench
def test_bench_mpc_keys():
    out = bench_mpc(steps=15)
    required = {"median_ms", "p99_ms", "max_ms", "success_rate", "ipopt_median_ms", "speedup"}
    assert required <= set(out)
    assert out["success_rate"] == 1.0
    # a ratio of two measured times: its value is the benchmark's to report, not a test's
    assert out["speedup"] == out["ipopt_median_ms"] / out["median_ms"] > 0
    assert all(isinstance(v, (int, float)) for v in out.values())

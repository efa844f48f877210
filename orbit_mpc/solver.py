"""Orbit-tracking MPC teacher (paper sec. IV.A, eqs. 3-6) solved with fatrop or IPOPT."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from orbit_mpc.config import MPCConfig
from orbit_mpc.model import kinematics, stage_cost

logger = logging.getLogger(__name__)

NQ = 3
"""Position / action dimension."""
NX = 2 * NQ
"""Augmented state x_k = [q_k, a_{k-1}]: keeps the eq.-6 smoothing term stage-wise."""
STAGE = NX + NQ
"""Decision variables per stage (x_k, a_k)."""
DUMMY_SPHERE = (0.0, 0.0, -100.0, 0.0)
"""Padding sphere: a point 100 m below ground, never active since z >= z_min > 0."""
INPUT_LIMIT_M = 1000.0
"""Half-width of the input box about the origin when the config names no arena (m)."""
SOLVE_POLL_S = 0.05
"""How often a running solve looks at :attr:`OrbitMPC.abandon`."""
A_PREV_SLACK = 2.0
"""A previous action with a component beyond this times ``max(v_max)`` is not a velocity the
drone flew (the world-frame velocity of a clamped base_link command is at most sqrt(2) times
the limit)."""

FATROP_OPTIONS: dict = {"print_level": 0, "tol": 1e-4, "mu_init": 1e-3, "max_iter": 100}
"""Options passed to fatrop. It ignores dual warm starts, so a small mu_init does the work.
tol = 1e-4: when the path slides along a sphere the Lagrangian is indefinite, fatrop's
inertia regularisation makes the last digits converge linearly (1e-6 can take 1000
iterations); 1e-4 changes the action by ~1e-4 m/s. max_iter bounds the worst case."""
IPOPT_OPTIONS: dict = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-4,
    "max_iter": 100,
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
    "mu_init": 1e-3,
}
"""Options passed to IPOPT: same tolerance as fatrop, primal-dual warm start."""


@dataclass(frozen=True)
class MPCResult:
    """Outcome of one :meth:`OrbitMPC.solve` call (world frame, ENU)."""

    action: np.ndarray
    """First action a_0 (3,) in m/s, world frame."""
    plan: np.ndarray
    """Planned actions (N, 3), world frame."""
    success: bool
    """True if the NLP solver converged."""
    fallback: str = ""
    """"" (solver result), "shifted" (previous plan shifted) or "hover" (zero action)."""
    solve_ms: float = 0.0
    """Wall time of the whole :meth:`OrbitMPC.solve` call in milliseconds."""


@dataclass
class _WarmStart:
    """Last primal/dual solution (already shifted after a fallback) and its plan length."""

    w: np.ndarray
    lam_w: np.ndarray | None
    """Bound multipliers (IPOPT only; fatrop ignores dual warm starts)."""
    lam_g: np.ndarray | None
    """Constraint multipliers (IPOPT only)."""
    valid: int
    """Number of not-yet-applied actions of the stored plan, counting the current one."""


class OrbitMPC:
    """Receding-horizon orbit tracker: eq. 6 cost, eqs. 4-5 constraints, eq. 3 model.

    Decision vector in fatrop stage order: w = [x_0, a_0, x_1, a_1, ..., x_N] with the
    augmented state x_k = [q_k, a_{k-1}]; x_0 is pinned to (q, a_prev) by an equality.
    The NLP is built once; q, a_prev, the reference, the spheres and their velocities are
    parameters.
    ``stats`` counts solve() calls, fallback results, solver failures (bad status or
    exception), inputs rejected without a solve (non-finite, outside the arena box, see
    :meth:`input_error`) and solves abandoned after ``cfg.max_solve_s`` or on
    :attr:`abandon` (timeouts).
    """

    def __init__(self, cfg: MPCConfig, solver_options: dict | None = None) -> None:
        """Build the NLP once; ``solver_options`` are merged over the plugin defaults
        (FATROP_OPTIONS or IPOPT_OPTIONS), e.g. for tuning or benchmarks."""
        self.cfg = cfg
        self._solver_options = dict(solver_options or {})
        self._n = cfg.horizon
        self._m = cfg.n_spheres
        self._spheres = np.tile(np.asarray(DUMMY_SPHERE, dtype=float), (self._m, 1))
        self._velocities = np.zeros((self._m, NQ))
        """Sphere velocities (m/s): sphere i is at its centre + k T v_i at stage k."""
        self._n_set = 0
        """Spheres given to :meth:`set_spheres` (the rest of ``_spheres`` is padding)."""
        self.stats: dict[str, int] = {"solves": 0, "fallbacks": 0, "failures": 0,
                                      "rejected": 0, "timeouts": 0}
        self._warm: _WarmStart | None = None
        self._abandoned: threading.Thread | None = None
        """The worker of an abandoned solve (no solve until it ends)."""
        self.abandon: Callable[[], bool] | None = None
        """Polled every ``SOLVE_POLL_S`` while a solve runs: True abandons it for the fallback
        (a node sets its stop request here, so a signal ends it mid-solve)."""
        if cfg.arena is None:
            self._lo, self._hi = np.full(NQ, -INPUT_LIMIT_M), np.full(NQ, INPUT_LIMIT_M)
        else:
            x0, x1, y0, y1, z1 = cfg.arena
            margin = cfg.arena_margin
            self._lo = np.array([x0, y0, 0.0]) - margin
            self._hi = np.array([x1, y1, z1]) + margin
        self._max_radius = float(np.max(self._hi - self._lo)) * np.sqrt(NQ)
        """The box's diagonal bounds a sphere's radius (computed without overflow)."""
        self._build()

    # ------------------------------------------------------------------ build
    def _build(self) -> None:
        cfg, n = self.cfg, self._n
        xs = [ca.SX.sym(f"x{k}", NX) for k in range(n + 1)]
        us = [ca.SX.sym(f"a{k}", NQ) for k in range(n)]
        q0, a_prev = ca.SX.sym("q0", NQ), ca.SX.sym("a_prev", NQ)
        q_ref = ca.SX.sym("q_ref", NQ, n)
        sph = ca.SX.sym("spheres", 4, self._m)
        sph_v = ca.SX.sym("sphere_velocities", NQ, self._m)

        g: list[ca.SX] = []
        equality: list[bool] = []
        tags: list[tuple[str, int, int]] = []

        def add(expr: ca.SX, is_eq: bool, kind: str, k: int) -> None:
            """Append expr == 0 (is_eq) or expr >= 0 with a (kind, stage, index) tag."""
            for i in range(expr.numel()):
                g.append(expr[i])
                equality.append(is_eq)
                tags.append((kind, k, i))

        def add_spheres(q: ca.SX, k: int) -> None:
            d = ca.vertcat(
                *(
                    ca.sumsqr(q - sph[:3, i] - k * cfg.dt * sph_v[:, i]) - sph[3, i] ** 2  # eq. 4
                    for i in range(self._m)
                )
            )
            add(d, False, "sph", k)  # eq. 5: d_i >= 0

        # Constraints stage by stage (dynamics first) so fatrop detects the OCP structure.
        cost = 0
        for k in range(n):
            q, a_km1, a = xs[k][:NQ], xs[k][NQ:], us[k]
            add(xs[k + 1] - ca.vertcat(kinematics(q, a, cfg.dt), a), True, "dyn", k)  # eq. 3
            if k == 0:
                add(xs[0] - ca.vertcat(q0, a_prev), True, "init", 0)
            elif self._m:
                add_spheres(q, k)
            cost += stage_cost(xs[k + 1][:NQ], q_ref[:, k], a, a_km1, cfg)  # eq. 6
        if self._m:
            add_spheres(xs[n][:NQ], n)

        size = self._n_w = STAGE * n + NX
        lbw, ubw = np.full(size, -np.inf), np.full(size, np.inf)
        v_max = np.asarray(cfg.v_max, dtype=float)
        stages = lbw[: STAGE * n].reshape(n, STAGE), ubw[: STAGE * n].reshape(n, STAGE)
        stages[0][:, NX:], stages[1][:, NX:] = -v_max, v_max  # |a_k| <= v_max
        stages[0][1:, 2] = cfg.z_min  # eq. 5: z_k >= z_min for k = 1..N-1 ...
        lbw[STAGE * n + 2] = cfg.z_min  # ... and k = N
        if cfg.z_max is not None:
            stages[1][1:, 2] = ubw[STAGE * n + 2] = cfg.z_max
        lbg_arr = np.zeros(len(g))
        ubg_arr = np.where(np.asarray(equality), 0.0, np.inf)
        self._shift_g = self._shift_index(tags)

        w = []
        for k in range(n):
            w += [xs[k], us[k]]
        w.append(xs[n])
        nlp = {
            "x": ca.vertcat(*w),
            "p": ca.vertcat(q0, a_prev, ca.vec(q_ref), ca.vec(sph), ca.vec(sph_v)),
            "f": cost,
            "g": ca.vertcat(*g),
        }
        opts: dict = {"print_time": False, "expand": True}
        if cfg.solver == "fatrop":
            opts.update(
                structure_detection="auto",
                equality=equality,
                fatrop={**FATROP_OPTIONS, **self._solver_options},
            )
        else:
            opts["ipopt"] = {**IPOPT_OPTIONS, "max_wall_time": cfg.max_solve_s,
                             **self._solver_options}
        self._nlpsol = ca.nlpsol("orbit_mpc", cfg.solver, nlp, opts)

        # Thin wrapper with the constant bounds baked in: fewer conversions per call. Only
        # IPOPT gets the (shifted) multipliers; fatrop 1.1 does not use them.
        self._warm_duals = cfg.solver == "ipopt"
        self._n_g = len(g)
        w0, p = ca.MX.sym("w0", size), ca.MX.sym("p", nlp["p"].numel())
        lam_w0, lam_g0 = ca.MX.sym("lam_w0", size), ca.MX.sym("lam_g0", self._n_g)
        bounds = {"lbx": lbw, "ubx": ubw, "lbg": lbg_arr, "ubg": ubg_arr}
        if self._warm_duals:
            sol = self._nlpsol(x0=w0, p=p, lam_x0=lam_w0, lam_g0=lam_g0, **bounds)
            ins, outs = [w0, p, lam_w0, lam_g0], [sol["x"], sol["lam_x"], sol["lam_g"]]
        else:
            ins, outs = [w0, p], [self._nlpsol(x0=w0, p=p, **bounds)["x"]]
        self._solver = ca.Function("orbit_mpc_solve", ins, outs)

    @staticmethod
    def _shift_index(tags: list[tuple[str, int, int]]) -> np.ndarray:
        """Index map g_j <- g_src(j) that shifts constraint multipliers one stage earlier."""
        pos = {tag: j for j, tag in enumerate(tags)}
        return np.array([pos.get((kind, k + 1, i), j) for j, (kind, k, i) in enumerate(tags)])

    # ------------------------------------------------------------------ API
    def set_spheres(self, spheres: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Set obstacle spheres (M, 4) rows (x, y, z, r), M <= cfg.n_spheres (eq. 4), and
        optionally their velocities (M, 3), m/s (None: still): over the horizon each moves at
        constant velocity, sphere i at stage k centred at c_i + k T v_i (a moving subject)."""
        s = np.asarray(spheres, dtype=float).reshape(-1, 4)
        if s.shape[0] > self._m:
            raise ValueError(f"got {s.shape[0]} spheres but cfg.n_spheres is {self._m}")
        if not np.all(np.isfinite(s)) or np.any(s[:, 3] < 0.0):
            raise ValueError("spheres must be finite with radius >= 0")
        v = np.zeros((s.shape[0], NQ)) if velocities is None else np.asarray(velocities, float)
        if v.shape != (s.shape[0], NQ) or not np.all(np.isfinite(v)):
            raise ValueError(f"sphere velocities must be finite, shape {(s.shape[0], NQ)}")
        padded = np.tile(np.asarray(DUMMY_SPHERE, dtype=float), (self._m, 1))
        padded[: s.shape[0]] = s
        padded[: s.shape[0], 3] += self.cfg.sphere_margin
        self._spheres = padded
        self._velocities = np.zeros((self._m, NQ))
        self._velocities[: s.shape[0]] = v
        self._n_set = s.shape[0]

    def reset(self) -> None:
        """Forget the warm start and the previous plan (call at episode start)."""
        self._warm = None

    def solve(self, q: np.ndarray, a_prev: np.ndarray, q_ref: np.ndarray) -> MPCResult:
        """Solve from position q (3,) and previous action a_prev (3,) for the reference
        q_d at steps 1..N (N, 3). Never raises on solver failure: falls back instead."""
        t0 = time.perf_counter()
        q = np.asarray(q, dtype=float).reshape(NQ)
        a_prev = np.asarray(a_prev, dtype=float).reshape(NQ)
        q_ref = np.asarray(q_ref, dtype=float).reshape(self._n, NQ)
        self.stats["solves"] += 1
        reason = self.input_error(q, a_prev, q_ref)
        if reason:
            self.stats["rejected"] += 1
            return self._fallback(reason, t0)
        if self._abandoned is not None and self._abandoned.is_alive():
            self.stats["rejected"] += 1
            return self._fallback("an abandoned solve is still running", t0)
        p = np.concatenate([q, a_prev, q_ref.ravel(), self._spheres.ravel(),
                            self._velocities.ravel()])
        try:
            args = [self._initial_guess(q, a_prev), p]
            if self._warm_duals:
                args += self._initial_duals()
            out, solver_stats = self._bounded_call(args)
        except TimeoutError as exc:
            self.stats["timeouts"] += 1
            return self._fallback(str(exc), t0)
        except Exception as exc:  # nothing may escape the control loop
            self.stats["failures"] += 1
            return self._fallback(f"exception: {exc}", t0)
        if not solver_stats.get("success", False):
            self.stats["failures"] += 1
            keys = ("return_status", "unified_return_status")
            return self._fallback("/".join(str(solver_stats.get(k)) for k in keys), t0)
        if self._warm_duals:
            w, lam_w, lam_g = (np.asarray(o).ravel() for o in out)
        else:
            w, lam_w, lam_g = np.asarray(out).ravel(), None, None
        plan = self._plan(w)
        if not np.all(np.isfinite(plan)):
            return self._fallback("non-finite solution", t0)
        self._warm = _WarmStart(w, lam_w, lam_g, self._n)
        return MPCResult(plan[0].copy(), plan, True, "", _ms(t0))

    def input_error(self, q: np.ndarray, a_prev: np.ndarray, q_ref: np.ndarray) -> str:
        """Why a solve from these inputs (and the spheres set) is refused, "" if it is not:
        a non-finite value, a position, reference point or sphere centre outside the arena
        box (``cfg.arena`` plus ``cfg.arena_margin``), a sphere larger than the box, or a
        previous action component beyond ``A_PREV_SLACK * max(v_max)``. Such inputs are not a
        state the drone can be in, and they can keep the solver from ever returning."""
        spheres = self._spheres[: self._n_set]
        if not all(np.isfinite(v).all() for v in (q, a_prev, q_ref, spheres)):
            return "non-finite input"
        points = np.vstack([q[None, :], q_ref, spheres[:, :3]])
        if ((points < self._lo) | (points > self._hi)).any():
            return (f"position, reference or sphere outside the box {self._lo.tolist()}.."
                    f"{self._hi.tolist()}")
        if (spheres[:, 3] > self._max_radius).any():
            return "a sphere larger than the arena box"
        if np.abs(a_prev).max() > A_PREV_SLACK * max(self.cfg.v_max):
            return f"previous action {a_prev.tolist()} m/s beyond the velocity limits"
        return ""

    # ------------------------------------------------------------------ internals
    def _bounded_call(self, args: list[np.ndarray]) -> tuple[object, dict]:
        """The solver's outputs and stats, from a worker thread waited for at most
        ``cfg.max_solve_s`` and while :attr:`abandon` is false (casadi releases the GIL, so
        signal handlers run meanwhile); TimeoutError otherwise, and the worker is left to
        finish on its own. A result that arrives after the bound is discarded too, so the bound
        holds whatever the thread scheduling."""
        if self.abandon is not None and self.abandon():  # a stop already requested: no solve
            raise TimeoutError("solve abandoned on request")
        box: dict[str, object] = {}

        def work() -> None:
            try:
                box["out"] = self._solver(*args)
                box["stats"] = self._solver.stats()
            except Exception as exc:  # handed to the caller's thread
                box["exc"] = exc

        worker = threading.Thread(target=work, name="orbit_mpc_solve", daemon=True)
        worker.start()
        deadline = time.monotonic() + self.cfg.max_solve_s
        while worker.is_alive():
            left = deadline - time.monotonic()
            if left <= 0.0:
                self._abandoned = worker
                raise TimeoutError(f"no solution within max_solve_s = {self.cfg.max_solve_s} s")
            if self.abandon is not None and self.abandon():
                self._abandoned = worker
                raise TimeoutError("solve abandoned on request")
            worker.join(min(left, SOLVE_POLL_S))
        if time.monotonic() > deadline:  # finished, but past its bound: discarded all the same
            raise TimeoutError(f"solved after max_solve_s = {self.cfg.max_solve_s} s")
        if "exc" in box:
            raise box["exc"]
        return box["out"], box["stats"]

    def _plan(self, w: np.ndarray) -> np.ndarray:
        return w[: STAGE * self._n].reshape(self._n, STAGE)[:, NX:].copy()

    def _shift_stages(self, v: np.ndarray) -> np.ndarray:
        """Move stage blocks (x_k, a_k) one stage earlier, repeating the last one."""
        out = v.copy()
        out[: STAGE * (self._n - 1)] = v[STAGE : STAGE * self._n]
        return out

    def _initial_guess(self, q: np.ndarray, a_prev: np.ndarray) -> np.ndarray:
        """Primal guess: the shifted previous plan, else hover. States are re-rolled through
        eq. 3 from the measured q so the guess is dynamically consistent."""
        n = self._n
        if self._warm is None:
            actions = np.zeros((n, NQ))
        else:
            actions = self._plan(self._shift_stages(self._warm.w))
        positions = q + self.cfg.dt * np.cumsum(actions, axis=0)  # eq. 3, q_1..q_N
        w = np.empty(STAGE * n + NX)
        stages = w[: STAGE * n].reshape(n, STAGE)
        stages[0, :NQ], stages[0, NQ:NX] = q, a_prev
        stages[1:, :NQ], stages[1:, NQ:NX] = positions[:-1], actions[:-1]
        stages[:, NX:] = actions
        w[STAGE * n :] = np.concatenate([positions[-1], actions[-1]])
        return w

    def _initial_duals(self) -> list[np.ndarray]:
        """Shifted previous multipliers (lam_w0, lam_g0), else zeros."""
        warm = self._warm
        if warm is None or warm.lam_w is None or warm.lam_g is None:
            return [np.zeros(self._n_w), np.zeros(self._n_g)]
        return [self._shift_stages(warm.lam_w), warm.lam_g[self._shift_g]]

    def _fallback(self, status: str, t0: float) -> MPCResult:
        """Shifted previous plan if one is left, else hover (zero velocity)."""
        self.stats["fallbacks"] += 1
        warm = self._warm
        if warm is not None and warm.valid > 1:
            warm.w = self._shift_stages(warm.w)
            if warm.lam_w is not None and warm.lam_g is not None:
                warm.lam_w, warm.lam_g = self._initial_duals()
            warm.valid -= 1
            plan = self._plan(warm.w)
            kind, action = "shifted", plan[0].copy()
        else:
            self._warm = None
            plan = np.zeros((self._n, NQ))
            kind, action = "hover", np.zeros(NQ)
        logger.warning("MPC solve failed (%s); fallback=%s", status, kind)
        return MPCResult(action, plan, False, kind, _ms(t0))


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3

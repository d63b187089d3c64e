"""Nominal constrained linear MPC (``nominal-mpc``): a quadratic program solved by OSQP at every step.

The tracker a practitioner would pick instead of a robust design: the kind of lateral MPC production
stacks run (a linear error model over a horizon of a few seconds, a QP with input, rate and state
constraints, solved with OSQP and warm-started), on the same model, weights and bounds as the robust
trackers of :mod:`controllers.rmpc.trackers`, but with no robustness: it predicts with the nominal
stiffnesses only.

Model
    The augmented error model of :meth:`~controllers.rmpc.trackers.TrackerDesign.nominal` at the
    design's speed and control period (``rmpc_env.model.augmented_model``, the nominal stiffnesses
    ``Cf``, ``Cr``: the centre of the robust trackers' polytope): state
    ``x = [e_y, de_y, e_psi, de_psi, delta, psi_dot_ref]`` (m, m/s, rad, rad/s, rad, rad/s), input the
    steering increment ``Delta u`` (rad per period), ``x(k+1) = A x(k) + B Delta u(k)``, with the
    ``psi_dot_ref(k+1) = lambda psi_dot_ref(k)`` leak of the robust designs (the reference yaw rate is
    predicted to decay with the time constant ``Ts / (1 - lambda)``, 5 s at the defaults).

Cost
    ``sum_{k=0}^{N-1} (x_k' Qw x_k + Rw Delta u_k^2) + x_N' P x_N + rho sum (slacks)`` with ``Qw``, ``Rw`` of
    :meth:`~controllers.rmpc.trackers.TrackerDesign.weights` (the augmented trackers' weights, so the
    comparison is of the controllers, not of the tuning) and ``P`` the discrete Riccati solution of the
    same weights (the ``lqr`` tracker's cost-to-go): unconstrained, the MPC is the LQR.

Horizon
    :data:`HORIZON_S` = 2.5 s, ``N = round(2.5 s / Ts)`` steps (50 at the default 0.05 s period), one
    decision per step (no move blocking). 2.5 s covers a lane change's yaw transient (the planner's
    horizon is 2 s), and with the Riccati terminal cost the predicted tail carries the infinite-horizon
    cost. An env whose period gives ``N`` outside :data:`HORIZON_STEPS_RANGE` is refused with a
    ``ValueError`` (at the tracker's build, so at the policy's ``reset``).

Constraints (``k = 1..N`` on the predicted states, ``k = 0..N-1`` on the moves)
    - ``|Delta u_k| <= rate_max Ts`` **hard**: the actuator's rate limit, always satisfiable;
    - ``|delta_k| <= angle_max`` **hard**: the actuator's angle limit; satisfiable whenever the measured
      ``|delta_0| <= angle_max + rate_max Ts`` (one move brings it back; the actuator keeps
      ``|delta_0| <= angle_max``);
    - ``|e_y_k| <= e_y_max`` (1 m) and ``|e_psi_k| <= e_psi_max`` (0.2 rad), the robust designs' state
      bounds, **softened** with one slack per bound and step, ``s >= 0``, ``|e_y_k| <= e_y_max + s``,
      penalised linearly (an exact penalty, weight :data:`SLACK_PENALTY`). Hard state bounds make the QP
      infeasible as soon as a disturbance (a replan, a stiffness the model does not know, a large initial
      error) puts a state where the rate-limited steering cannot keep it inside the bounds, and with the
      rate bound this happens at once: where the hard-bounded QP is feasible its state bounds are almost
      never active (they bind only at the edge of its feasible set). The exact (l1) penalty gives the
      hard-bounded solution wherever the multipliers of the hard bounds are below it (all but the edge of the
      hard-bounded QP's feasible set; ``tests/test_nominal_mpc.py`` checks it against the hard-bounded QP,
      also next to that edge) and the least weighted violation elsewhere.

Solver
    The QP is built once in sparse form (the states, moves and slacks all decision variables; the
    dynamics as equality constraints; 450 variables and 700 rows at ``N = 50``) with ``scipy.sparse``
    and set up once in ``osqp`` (ADMM, the KKT matrix factored once). At every step only the bounds of
    the initial-state rows change (``OSQP.update(l=..., u=...)``). Warm start: the previous solution
    shifted one step (``x_k <- x_{k+1}``, ``Delta u_k <- Delta u_{k+1}``, the last move the LQR's) and
    the previous dual variables; the first step of an episode starts from the LQR's rollout (its moves
    clipped to the rate and angle bounds), the QP's solution when no bound binds. Tolerances
    ``eps_abs = eps_rel = 1e-4`` with OSQP's polishing (a solve on the detected active set: a polished
    step is exact to rounding, an unpolished one to the ADMM tolerance; diagnostic ``polished``), at most
    1000 ADMM iterations a step (:data:`DEFAULT_OSQP_SETTINGS`): ADMM converges slowly where the rate
    bound is active over long stretches of a large-error plan, and the cap bounds the step's time.
    Condensed forms (with and without pre-stabilisation by the LQR gain) and move blocking were tried:
    each needed more ADMM iterations than this sparse form.

Fallback
    Only an OSQP status ``solved`` is used. Any other (``solved inaccurate``, ``maximum iterations
    reached``, ``primal infeasible`` ...) is reported in the diagnostics (``status``, ``fallback`` true,
    ``fallbacks`` counted since :meth:`NominalMPCTracker.reset`) and the move comes instead from the last
    solved plan, shifted: its next move for each consecutive failed step, while the plan lasts
    (``fallback_source="plan"``); else (no solved plan in the episode, or the plan exhausted) from the LQR
    gain of the same weights (``fallback_source="lqr"``). A fallback move is clipped to the rate bound
    and, when the measured angle is inside its bound, to keep ``|delta| <= angle_max``. After a capped or
    inaccurate solve the next step's ADMM resumes from that solve's last iterate (shifted), so a hard
    transient costs a few capped steps rather than restarting from scratch; after an infeasible one it
    restarts from the LQR's rollout.

Diagnostics
    :class:`NominalMPCDiagnostics`: the keys of :class:`~controllers.base.TrackerDiagnostics`
    (``saturated``: the QP's move exceeded the rate bound by more than 1e-6 relative before the clip;
    ``outside``: the plan needed slack, a softened bound is violated along the prediction, or the QP
    failed; ``fallback``) and ``status``, ``iterations`` / ``qp_iterations``, ``qp_solve_time_s``,
    ``polished``, ``fallback_source``, ``fallbacks``, the largest slacks and ``input_request`` (the QP's
    first move before any clip).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from controllers.base import TrackerDiagnostics

if TYPE_CHECKING:
    from controllers.rmpc.trackers import TrackerDesign

__all__ = [
    "HORIZON_S",
    "HORIZON_STEPS_RANGE",
    "SLACK_PENALTY",
    "NominalMPCDiagnostics",
    "NominalMPCTracker",
]

HORIZON_S: float = 2.5
"""Prediction horizon (s) of ``nominal-mpc``: ``N = round(HORIZON_S / Ts)`` steps."""

HORIZON_STEPS_RANGE: tuple[int, int] = (10, 125)
"""The horizons ``N`` (steps, inclusive) ``nominal-mpc`` serves: control periods of 0.02-0.25 s at :data:`HORIZON_S`.
Below, the horizon is too coarse to resolve the yaw dynamics; above, the QP outgrows the step budget."""

SLACK_PENALTY: float = 1.0e4
"""``rho``: the weight of the l1 penalty on the softened state bounds' slacks (per m of ``e_y`` and per rad
of ``e_psi`` beyond the bound, per step). Exact wherever it exceeds the hard bounds' Lagrange multipliers, which
grow without bound only at the edge of the hard-bounded QP's feasible set (there the soft QP takes a little slack)."""

DEFAULT_OSQP_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-4,
    "eps_rel": 1e-4,
    "max_iter": 1000,
    "check_termination": 5,
    "polishing": True,
    "polish_refine_iter": 5,
    "warm_starting": True,
    "verbose": False,
}
"""The OSQP settings of ``nominal-mpc`` (``NominalMPCTracker(osqp_settings=...)`` overrides keys)."""

_SOFT_STATES: tuple[int, int] = (0, 2)
"""The state indices with softened bounds: ``e_y``, ``e_psi``."""
_DELTA = 4


class NominalMPCDiagnostics(TrackerDiagnostics):
    """The nominal MPC tracker (``nominal-mpc``).

    :ivar status: OSQP's status text of this step's solve (``"solved"``, ``"solved inaccurate"``,
        ``"maximum iterations reached"``, ``"primal infeasible"`` ...); only ``"solved"`` is used
    :ivar iterations: OSQP's ADMM iterations of this step (``qp_iterations``: the same number)
    :ivar qp_iterations: the same as ``iterations``
    :ivar qp_solve_time_s: OSQP's own solve time (s), within ``time_s``
    :ivar polished: OSQP's polishing step succeeded
    :ivar fallback_source: ``"none"`` (the QP's move), ``"plan"`` (the last solved plan, shifted) or
        ``"lqr"`` (the LQR gain of the same weights, clipped)
    :ivar fallbacks: steps with a fallback since :meth:`NominalMPCTracker.reset`
    :ivar slack_e_y_m: largest slack of the softened ``|e_y| <= e_y_max`` along the plan (m; 0 = held)
    :ivar slack_e_psi_rad: largest slack of ``|e_psi| <= e_psi_max`` along the plan (rad)
    :ivar input_request: the first move the QP returned (rad per period) before any clip; the fallback's
        move on a fallback step
    """

    status: str
    iterations: int
    qp_iterations: int
    qp_solve_time_s: float
    polished: bool
    fallback_source: str
    fallbacks: int
    slack_e_y_m: float
    slack_e_psi_rad: float
    input_request: float


def horizon_steps(Ts: float, horizon_s: float = HORIZON_S) -> int:
    """``N = round(horizon_s / Ts)``, checked against :data:`HORIZON_STEPS_RANGE`.

    :raises ValueError: the control period gives a horizon outside the range (names the period and the range)
    """
    n = round(float(horizon_s) / float(Ts))
    lo, hi = HORIZON_STEPS_RANGE
    if not lo <= n <= hi:
        raise ValueError(
            f"control period {Ts:g} s (policy_frequency={1 / Ts:g} Hz) gives a {horizon_s:g} s horizon of {n} steps; "
            f"'nominal-mpc' serves {lo}-{hi} steps: control periods {horizon_s / hi:g}-{horizon_s / lo:g} s "
            "(controllers.rmpc.nominal_mpc.HORIZON_STEPS_RANGE)"
        )
    return n


class NominalMPCTracker:
    """Nominal constrained linear MPC on the augmented model, a QP per step solved by OSQP (module docstring).

    A :class:`controllers.base.Tracker`: ``control(xi) -> Delta u`` (rad per period).

    :param design: a :class:`~controllers.rmpc.trackers.TrackerDesign` (its speed, period, limits,
        weights, state bounds and ``yaw_ref_decay``; the polytope and table options are not used)
    :param horizon_s: prediction horizon (s)
    :param slack_penalty: ``rho`` of the exact penalty (> 0)
    :param osqp_settings: OSQP settings overriding :data:`DEFAULT_OSQP_SETTINGS`
    :raises ValueError: a horizon outside :data:`HORIZON_STEPS_RANGE` or a bad option
    """

    name = "nominal-mpc"
    model = "augmented"
    input_kind = "steering_increment"

    def __init__(
        self,
        design: TrackerDesign,
        horizon_s: float = HORIZON_S,
        slack_penalty: float = SLACK_PENALTY,
        osqp_settings: dict[str, Any] | None = None,
    ) -> None:
        if not (math.isfinite(horizon_s) and horizon_s > 0):
            raise ValueError(f"horizon_s must be finite and > 0 s, got {horizon_s!r}")
        if not (math.isfinite(slack_penalty) and slack_penalty > 0):
            raise ValueError(f"slack_penalty must be finite and > 0, got {slack_penalty!r}")
        unknown = sorted(set(osqp_settings or {}) - set(DEFAULT_OSQP_SETTINGS) - _OTHER_OSQP_KEYS)
        if unknown:
            valid = sorted(set(DEFAULT_OSQP_SETTINGS) | _OTHER_OSQP_KEYS)
            raise ValueError(f"unknown osqp_settings {unknown}; valid: {valid}")
        self.design = design
        self.n = 6
        self.N = horizon_steps(design.Ts, horizon_s)
        self.horizon_s = float(horizon_s)
        self.slack_penalty = float(slack_penalty)
        self.osqp_settings = {**DEFAULT_OSQP_SETTINGS, **(osqp_settings or {})}
        self.A, self.B = design.nominal(True)
        self.Qw, self.Rw = design.weights(True)
        self.u_max, x_max = design.bounds(True)
        self.x_max = np.asarray(x_max, dtype=float)
        self.P = scipy.linalg.solve_discrete_are(self.A, self.B, self.Qw, self.Rw)
        self.K = -np.linalg.solve(self.Rw + self.B.T @ self.P @ self.B, self.B.T @ self.P @ self.A)
        self.qp_P, self.qp_q, self.qp_A, self.qp_l, self.qp_u = self._build_qp()
        self.fallbacks = 0
        self.diagnostics: Mapping[str, Any] = {}
        self._plan: np.ndarray | None = None  # the moves of the last solved plan (N,)
        self._plan_age = 0  # steps since that plan was solved
        self._z: np.ndarray | None = None  # last primal solution (warm start)
        self._y: np.ndarray | None = None  # last dual solution
        self._setup()

    # ------------------------------------------------------------------ QP

    @property
    def n_variables(self) -> int:
        """Decision variables: ``N`` states (6 each), ``N`` moves, ``2 N`` slacks."""
        return 9 * self.N

    def _build_qp(self) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, np.ndarray]:
        """The QP ``min 0.5 z'Pz + q'z s.t. l <= A z <= u`` at ``x_0 = 0`` (the rows of :meth:`_bounds_for`).

        ``z = [x_1 .. x_N (6N), Delta u_0 .. Delta u_{N-1} (N), s_y (N), s_psi (N)]``. Rows: dynamics
        (6N equalities, the first 6 carrying ``A x_0``), the moves (N), the steering angle (N), the
        softened bounds ``x_i - s <= x_max``, ``x_i + s >= -x_max`` (4N) and ``s >= 0`` (2N).
        """
        n, N = self.n, self.N
        nx, nu = n * N, N
        Qbar = sp.block_diag([sp.kron(sp.eye(N - 1), self.Qw), self.P])
        Rbar = sp.kron(sp.eye(N), self.Rw)
        P = sp.block_diag([2.0 * Qbar, 2.0 * Rbar, sp.csc_matrix((2 * N, 2 * N))], format="csc")
        q = np.r_[np.zeros(nx + nu), np.full(2 * N, self.slack_penalty)]
        dyn = sp.hstack(
            [
                sp.eye(nx) - sp.kron(sp.eye(N, k=-1), self.A),
                -sp.kron(sp.eye(N), self.B),
                sp.csc_matrix((nx, 2 * N)),
            ]
        )
        zeros_s = sp.csc_matrix((N, 2 * N))
        moves = sp.hstack([sp.csc_matrix((N, nx)), sp.eye(N), zeros_s])
        angle = sp.hstack([sp.kron(sp.eye(N), _unit_row(n, _DELTA)), sp.csc_matrix((N, nu)), zeros_s])
        soft_rows = []
        for j, i in enumerate(_SOFT_STATES):
            select = sp.kron(sp.eye(N), _unit_row(n, i))
            slack = sp.hstack([sp.csc_matrix((N, j * N)), sp.eye(N), sp.csc_matrix((N, (1 - j) * N))])
            soft_rows.append(sp.hstack([select, sp.csc_matrix((N, nu)), -slack]))  # x_i - s <= x_max
            soft_rows.append(sp.hstack([select, sp.csc_matrix((N, nu)), slack]))  # x_i + s >= -x_max
        positive = sp.hstack([sp.csc_matrix((2 * N, nx + nu)), sp.eye(2 * N)])
        A = sp.vstack([dyn, moves, angle, *soft_rows, positive], format="csc")
        inf = np.inf
        l_soft, u_soft = [], []
        for i in _SOFT_STATES:
            l_soft += [np.full(N, -inf), np.full(N, -self.x_max[i])]
            u_soft += [np.full(N, self.x_max[i]), np.full(N, inf)]
        d_max = self.x_max[_DELTA]
        lower = np.concatenate([np.zeros(nx), np.full(N, -self.u_max), np.full(N, -d_max), *l_soft, np.zeros(2 * N)])
        upper = np.concatenate([np.zeros(nx), np.full(N, self.u_max), np.full(N, d_max), *u_soft, np.full(2 * N, inf)])
        return sp.triu(P, format="csc"), q, A, lower, upper

    def bounds_for(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The constraint bounds ``(l, u)`` of the QP for the measured state ``x0`` (6,)."""
        l, u = self.qp_l.copy(), self.qp_u.copy()
        ax0 = self.A @ x0
        l[: self.n] = ax0
        u[: self.n] = ax0
        return l, u

    def _setup(self) -> None:
        """Set up the OSQP workspace (factor the KKT matrix once)."""
        self._solver = osqp.OSQP()
        self._solver.setup(self.qp_P, self.qp_q, self.qp_A, self.qp_l, self.qp_u, **self.osqp_settings)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.pop("_solver", None)  # an OSQP workspace does not copy or pickle: rebuilt from the matrices
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._setup()

    def _shifted(self, z: np.ndarray) -> np.ndarray:
        """The previous solution moved one step on: the warm start (the last move the LQR's, last state propagated)."""
        n, N = self.n, self.N
        nx = n * N
        x = z[:nx].reshape(N, n)
        u = z[nx : nx + N]
        s = z[nx + N :].reshape(2, N)
        u_last = float(np.clip(self.K[0] @ x[-1], -self.u_max, self.u_max))
        x_new = np.vstack([x[1:], self.A @ x[-1] + self.B[:, 0] * u_last])
        u_new = np.r_[u[1:], u_last]
        s_new = np.hstack([s[:, 1:], s[:, -1:]])
        return np.concatenate([x_new.ravel(), u_new, s_new.ravel()])

    def _lqr_rollout(self, x0: np.ndarray) -> np.ndarray:
        """The cold start: the primal point of the LQR's moves (clipped to the rate and angle bounds) from
        ``x0``, the smallest slacks; where no bound binds, the QP's solution."""
        n, N = self.n, self.N
        xs = np.empty((N, n))
        u = np.empty(N)
        x = x0
        for k in range(N):
            u[k] = self._clip(float(self.K[0] @ x), x)
            x = self.A @ x + self.B[:, 0] * u[k]
            xs[k] = x
        slacks = [np.maximum(np.abs(xs[:, i]) - self.x_max[i], 0.0) for i in _SOFT_STATES]
        return np.concatenate([xs.ravel(), u, *slacks])

    def _clip(self, du: float, x: np.ndarray) -> float:
        """``du`` clipped to the rate bound and to keep ``|delta + du| <= angle_max`` (``x[4] = delta``)."""
        d_max = self.x_max[_DELTA]
        du = min(max(du, -self.u_max), self.u_max)
        return min(max(du, -d_max - x[_DELTA]), d_max - x[_DELTA]) if abs(x[_DELTA]) <= d_max else du

    # ------------------------------------------------------------------ control

    def reset(self) -> None:
        """Forget the episode: diagnostics, the fallback count, the last plan and the warm start."""
        self.diagnostics = {}
        self.fallbacks = 0
        self._plan = None
        self._plan_age = 0
        self._z = None
        self._y = None

    def solve(self, x0: Any) -> Any:
        """Solve the QP for the state ``x0`` (6,), warm-started; the OSQP result (no fallback, no clip)."""
        x = _state(x0, self.n)
        l, u = self.bounds_for(x)
        self._solver.update(l=l, u=u)
        if self._z is not None and self._y is not None:
            self._solver.warm_start(x=self._shifted(self._z), y=self._y)
        else:
            self._solver.warm_start(x=self._lqr_rollout(x), y=np.zeros(self.qp_A.shape[0]))
        return self._solver.solve(raise_error=False)

    def control(self, xi: Any) -> float:
        """One step: the QP's first move ``Delta u`` (rad per period) for the error state ``xi`` (6,),
        or the fallback's (module docstring) when OSQP does not report ``solved``."""
        t0 = time.perf_counter()
        x = _state(xi, self.n)
        res = self.solve(x)
        status = str(res.info.status)
        solved = bool(
            res.info.status_val == osqp.SolverStatus.OSQP_SOLVED and res.x is not None and np.all(np.isfinite(res.x))
        )
        nx = self.n * self.N
        slack_y = slack_psi = float("nan")
        if solved:
            z = np.asarray(res.x, dtype=float)
            self._z, self._y = z.copy(), np.asarray(res.y, dtype=float).copy()
            self._plan, self._plan_age = z[nx : nx + self.N].copy(), 0
            request = float(z[nx])
            source = "none"
            slacks = z[nx + self.N :].reshape(2, self.N)
            slack_y, slack_psi = (float(max(v, 0.0)) for v in slacks.max(axis=1))
        else:
            self.fallbacks += 1
            resumable = res.info.status_val in (
                osqp.SolverStatus.OSQP_MAX_ITER_REACHED,
                osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
            )
            if resumable and np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.y)):
                # ADMM continues from its last iterate at the next step (a cold start would begin again)
                self._z, self._y = np.asarray(res.x, dtype=float).copy(), np.asarray(res.y, dtype=float).copy()
            else:
                self._z = self._y = None
            self._plan_age += 1
            if self._plan is not None and self._plan_age < self.N:
                request, source = float(self._plan[self._plan_age]), "plan"
            else:
                request, source = float(self.K[0] @ x), "lqr"
        saturated = abs(request) > self.u_max * (1.0 + 1e-6)
        u = float(np.clip(request, -self.u_max, self.u_max)) if solved else self._clip(request, x)
        softened = bool(solved and max(slack_y, slack_psi) > 1e-6)
        self.diagnostics = NominalMPCDiagnostics(
            time_s=time.perf_counter() - t0,
            saturated=saturated,
            outside=bool(not solved or softened),
            fallback=not solved,
            status=status,
            iterations=int(res.info.iter),
            qp_iterations=int(res.info.iter),
            qp_solve_time_s=float(res.info.solve_time),
            polished=int(getattr(res.info, "status_polish", 0)) == 1,
            fallback_source=source,
            fallbacks=self.fallbacks,
            slack_e_y_m=slack_y,
            slack_e_psi_rad=slack_psi,
            input_request=request,
            input_limit=float(self.u_max),
        )
        return u

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, N={self.N}, Ts={self.design.Ts:g})"


_OTHER_OSQP_KEYS = frozenset(
    {"rho", "sigma", "alpha", "scaling", "adaptive_rho", "time_limit", "eps_prim_inf", "eps_dual_inf"}
)


def _unit_row(n: int, i: int) -> sp.csc_matrix:
    row = sp.lil_matrix((1, n))
    row[0, i] = 1.0
    return row.tocsc()


def _state(xi: Any, n: int) -> np.ndarray:
    x = np.asarray(xi, dtype=float).reshape(-1)
    if x.shape != (n,):
        raise ValueError(f"xi must have shape ({n},), got {np.shape(xi)}")
    if not np.isfinite(x).all():
        raise ValueError(f"xi must be finite, got {x!r}")
    return x

"""Lower-layer trackers: offline / offset-offline / offline-no-am / online RMPC, LQR and nominal MPC.

``make_tracker(name, **options)`` builds one; every tracker is a
:class:`controllers.base.Tracker`: ``reset()``, ``control(xi) -> float`` (one step), ``model``,
``input_kind`` and ``diagnostics`` (the last step, :class:`~controllers.base.OfflineDiagnostics`,
:class:`~controllers.base.OnlineDiagnostics` or :class:`~controllers.base.LQRDiagnostics`).

Models and inputs (``rmpc_env.model``):

============== ============================================ ============================
tracker        state ``xi``                                 returns
============== ============================================ ============================
offline        ``[e_y, de_y, e_psi, de_psi, delta, psi_dot_ref]`` ``Delta u`` (rad / period)
offset-offline same                                         ``Delta u``
online         same                                         ``Delta u``
lqr            same                                         ``Delta u``
nominal-mpc    same                                         ``Delta u``
offline-no-am  ``[e_y, de_y, e_psi, de_psi]``               ``delta_f`` (rad)
============== ============================================ ============================

Design (all options of :class:`TrackerDesign`, defaults documented there):

- polytope: the 4 vertices ``Cf, Cr in {C/kappa, kappa C}`` (``kappa = 1.2``), augmented
  with the ``psi_dot_ref(k+1) = lambda psi_dot_ref(k)`` leak ``lambda = 0.99`` (the paper's
  ``lambda = 1`` makes the LMIs infeasible: an uncontrollable unit mode; any ``lambda < 1``
  is feasible, 0.99 is a choice: ``python -m benchmarks.studies.lambda_study`` measures gamma, the
  certificate margin and the tracking error over ``lambda``);
- input constraint ``|Delta u| <= rate_max * Ts`` (0.03 rad per 0.05 s period) for the
  augmented model, ``|delta_f| <= angle_max`` (0.30 rad) for the 4-state model;
- state constraints on the predicted states ``|e_y| <= 1.0 m`` (the car stays in its lane),
  ``|e_psi| <= 0.2 rad`` and, augmented only, ``|delta| <= angle_max``;
- weights ``Qw = diag(1, 0.1, 1, w_r, 0, 0)`` (augmented; PSD: no weight on the steering angle
  and the exogenous ``psi_dot_ref``) with the yaw-rate-error weight ``w_r = vx^2 / 150`` (``vx`` in
  m/s; :data:`LATERAL_ACCEL_ERROR_WEIGHT`: the lateral acceleration ``vx de_psi`` is weighted the same
  at every speed; ``vx`` the top of a table's speed cell, else ``speed_mps``: ``online``, ``lqr`` and
  single-speed tables), ``diag(1, 0.1, 1, 0.1)`` for the 4-state model;
  ``Rw = 100`` on ``Delta u`` / ``Rw = 10`` on ``delta_f``;
- offline tables: 30 states ``x_k = s_k (e_y + f (d - e_y))`` with ``s_k`` geometric from 0.6 m
  to 0.01 m, ``d`` the direction of the closed loop's large-error states measured for the speed
  cell (``table_design="visited"``, :mod:`controllers.rmpc.visited_directions`; measured with
  ``offline``, and used by ``offset-offline``'s table too, although that table is looked up at
  ``xi - xi_o``) and ``f`` = 0.5, or below 5.625 m/s, where that table does not certify, 0 (the paper's
  ``e_y`` axis; ``visited_scale``). ``table_design="curve"``: ``x_k = s_k (e_y + c xi_o)``, a lateral error ``s_k``
  at the steady state ``xi_o`` of a curve of ``psi_dot_ref = c s_k`` (``c`` = ``table_cornering``,
  2 rad/s per m at 15 m/s); the paper's ``x_k = s_k e_y`` is ``c = 0``, and the 4-state table's;
- speed: the model at ``speed_mps`` (15 m/s), or, for a table with ``speed_cell_mps``, robust
  over a speed cell and certified on a 0.25 m/s grid in it (:mod:`controllers.rmpc.speed_schedule`).

``offset-offline`` adds the paper's steady-state offset: for the measured
``psi_dot_ref = r`` the nominal model's steady state ``xi_o(r)`` (constant cornering with
``e_y = 0`` and ``Delta u_o = 0``) solves ``xi_o = A xi_o + B Delta u_o + E r``, a 4x4
linear system for ``(de_y, e_psi, de_psi, delta)`` solved once for ``r = 1`` (linear in
``r``; :func:`steady_state_gain`). The control is
``Delta u = K (xi - xi_o) = K xi + Delta u_o`` with ``Delta u_o = -K xi_o``, the table
region being looked up for ``xi - xi_o``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, TypedDict

import numpy as np
import scipy.linalg

from controllers.base import TRACKER_NAMES, LQRDiagnostics, OfflineDiagnostics, OnlineDiagnostics, Tracker
from controllers.rmpc.certificate import condition_vertex
from controllers.rmpc.lmi import FAST_SOLVER, SOLVERS, KothareProblem, LMIError
from controllers.rmpc.offline import OfflineTable, geometric_states
from controllers.rmpc.speed_schedule import CHECK_STEP_MPS, check_speeds, speed_cell
from controllers.rmpc.visited_directions import VISITED_SCALE_LADDER, visited_direction
from rmpc_env.limits import SteeringLimits
from rmpc_env.model import (
    DEFAULT_SPEED_MPS,
    DEFAULT_TS_S,
    YAW_REF_DECAY,
    VehicleParams,
    check_yaw_ref_decay,
    discrete_error_model,
    polytope,
    speed_polytope,
)

__all__ = [
    "LATERAL_ACCEL_ERROR_WEIGHT",
    "TABLE_CORNERING",
    "TABLE_CORNERING_LADDER",
    "TABLE_DESIGNS",
    "TRACKER_NAMES",
    "LQRTracker",
    "OfflineTracker",
    "OnlineTracker",
    "TrackerDesign",
    "make_tracker",
    "steady_state_gain",
]

TABLE_CORNERING: float = 2.0
"""The largest :attr:`TrackerDesign.table_cornering` (rad/s of ``psi_dot_ref`` per m of ``e_y``): the
design states sit in a curve; docs, "Deviations from the paper", compares the designs."""

LATERAL_ACCEL_ERROR_WEIGHT: float = 1.0 / 150.0
"""Default weight of the lateral acceleration ``vx * de_psi`` (m/s^2) that the yaw-rate error asks of the
tyres, in the augmented trackers' cost: ``de_psi`` is weighted ``LATERAL_ACCEL_ERROR_WEIGHT * vx^2`` with
``vx`` in m/s (:meth:`TrackerDesign.weight_speed_mps`; 1.5 at 15 m/s, 6 at 30 m/s), so the yaw-rate
error costs in proportion to the grip it needs (``python -m benchmarks.studies.tyre_slip`` measures it)."""

TABLE_DESIGNS: tuple[str, ...] = ("curve", "visited")
"""The values of :attr:`TrackerDesign.table_design`."""

_LADDER_STEPS_ON = frozenset({"infeasible", "verification_failed"})
"""The :class:`LMIError` statuses on which :meth:`TrackerDesign.feasible_table` takes the ladder's next ``c``."""

TABLE_CORNERING_LADDER: tuple[float, ...] = (TABLE_CORNERING, 1.0, 0.5, 0.0)
"""With ``table_design="curve"``, ``table_cornering=None`` takes the first of these whose table builds and certifies
at the design's speed(s): the outermost cornering state of ``c = 2`` admits no certificate below
12.5 m/s (its steady-state steering exceeds the angle bound) nor from 20 m/s on; 0 is the paper's table."""


@dataclass(frozen=True)
class TrackerDesign:
    """Every design option of the trackers (``make_tracker(name, **options)`` keys).

    :param params: vehicle parameters (nominal stiffnesses)
    :param speed_mps: design speed ``vx`` (m/s): of the model of ``online``, ``lqr`` and the
        steady-state offset, and of the tables unless ``speed_cell_mps`` is given
    :param speed_cell_mps: ``(lo, hi)`` (m/s) holding ``speed_mps``: the polytope is the stiffness
        box at both end speeds (8 vertices, :func:`rmpc_env.model.speed_polytope`) and an offline
        table is also certified every 0.25 m/s of the cell
        (:mod:`controllers.rmpc.speed_schedule`); ``None`` = at ``speed_mps`` only
    :param Ts: control period (s)
    :param kappa: stiffness uncertainty ``[C/kappa, kappa C]``, >= 1
    :param yaw_ref_decay: ``lambda`` of the augmented ``psi_dot_ref`` state, in (0, 1)
    :param limits: steering angle / rate limits
    :param state_weights: diagonal of ``Qw`` (6 augmented or 4 tracking entries), >= 0;
        ``None`` = the defaults of the module docstring
    :param input_weight: ``Rw`` (> 0); ``None`` = 100 (augmented) / 10 (tracking)
    :param e_y_max: bound on the predicted lateral error (m)
    :param e_psi_max: bound on the predicted heading error (rad)
    :param table_size: number of ellipsoids of an offline table, >= 2
    :param table_start_m: lateral error of the outermost design state (m)
    :param table_stop_m: lateral error of the innermost design state (m)
    :param table_cornering: ``c`` (rad/s per m, >= 0): the augmented table's design states are
        ``x_k = s_k (e_y + c xi_o)``, a lateral error ``s_k`` in a curve of ``psi_dot_ref = c s_k``
        at its nominal steady state (``xi_o`` of :func:`steady_state_gain`: ``e_psi``, ``delta``
        and ``psi_dot_ref`` per unit ``psi_dot_ref``); 0: along ``e_y`` only (the paper's);
        ``None``: the first ``c`` of :data:`TABLE_CORNERING_LADDER` whose table certifies
        (:meth:`TrackerDesign.feasible_table`). Only with ``table_design="curve"``. The 4-state
        table (no ``psi_dot_ref`` state) is always along ``e_y``
    :param table_design: ``"visited"`` (default): ``x_k = s_k (e_y + f (d - e_y))`` with ``d`` the
        direction of the closed loop's large-error states measured for the design's speed cell and
        ``f`` = :attr:`visited_scale` (:mod:`controllers.rmpc.visited_directions`); ``"curve"``: the design states of
        :attr:`table_cornering` (which only this design takes). The 4-state table is along ``e_y``
        either way
    :param visited_scale: ``f`` of the ``"visited"`` design, in [0, 1]; ``None``: the first ``f`` of
        :data:`~controllers.rmpc.visited_directions.VISITED_SCALE_LADDER` whose table certifies (0.5 from
        5.625 m/s up; :meth:`TrackerDesign.feasible_table`). Only with ``table_design="visited"``
    :param interpolate: interpolate the gain between ellipsoids (Wan & Kothare)
    :param use_cache: cache offline tables on disk
    :param cache_dir: cache directory (default ``$RMPC_CACHE_DIR`` or ``~/.cache/rmpc-env``)
    :param solver: cvxpy SDP solver of the fallbacks of the offline tables and of ``online``
        (``"CLARABEL"`` or ``"SCS"``)
    :param solver_options: options for that solver
    :param table_solver: solver of the offline tables: ``"IPM"`` (default; its solutions are
        strictly feasible, so the tables certify; ``solver`` is its fallback) or a cvxpy solver
        name (solved with a back-off, see :mod:`controllers.rmpc.lmi`)
    :param online_solver: solver of ``online``: ``"IPM"`` (default, the dense interior-point
        method of :mod:`controllers.rmpc.ipm`, falling back to ``solver`` when it fails or its
        result does not verify) or a cvxpy solver name
    :param min_state_norm: online only: states with a smaller 2-norm are solved at this norm
        (the min-gamma problem is degenerate at 0; a larger ellipsoid through ``xi`` is still valid)
    """

    params: VehicleParams = field(default_factory=VehicleParams)
    speed_mps: float = DEFAULT_SPEED_MPS
    speed_cell_mps: tuple[float, float] | None = None
    Ts: float = DEFAULT_TS_S
    kappa: float = 1.2
    yaw_ref_decay: float = YAW_REF_DECAY
    limits: SteeringLimits = field(default_factory=SteeringLimits)
    state_weights: tuple[float, ...] | None = None
    input_weight: float | None = None
    e_y_max: float = 1.0
    e_psi_max: float = 0.2
    table_size: int = 30
    table_start_m: float = 0.6
    table_stop_m: float = 0.01
    table_cornering: float | None = None
    table_design: str = "visited"
    visited_scale: float | None = None
    interpolate: bool = True
    use_cache: bool = True
    cache_dir: str | None = None
    solver: str = "CLARABEL"
    solver_options: dict[str, Any] | None = None
    table_solver: str = FAST_SOLVER
    online_solver: str = FAST_SOLVER
    min_state_norm: float = 1e-3

    def __post_init__(self) -> None:
        if not isinstance(self.params, VehicleParams):
            raise ValueError(f"params must be a VehicleParams, got {type(self.params).__name__}")
        if not isinstance(self.limits, SteeringLimits):
            raise ValueError(f"limits must be a SteeringLimits, got {type(self.limits).__name__}")
        for name in ("speed_mps", "Ts", "e_y_max", "e_psi_max", "table_start_m", "table_stop_m", "min_state_norm"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if self.speed_cell_mps is not None:
            _check_speed_cell(self.speed_cell_mps, self.speed_mps)
        if not (isinstance(self.kappa, (int, float)) and math.isfinite(self.kappa) and self.kappa >= 1.0):
            raise ValueError(f"kappa must be a finite number >= 1 (stiffness box [C/kappa, kappa*C]), got {self.kappa!r}")
        check_yaw_ref_decay(self.yaw_ref_decay)
        for name in ("online_solver", "table_solver"):
            if str(getattr(self, name)).upper() not in SOLVERS:
                raise ValueError(f"{name} must be one of {SOLVERS}, got {getattr(self, name)!r}")
        self._check_table_options()
        if self.input_weight is not None and not (math.isfinite(self.input_weight) and self.input_weight > 0):
            raise ValueError(f"input_weight must be finite and > 0, got {self.input_weight!r}")
        if self.state_weights is not None:
            w = np.asarray(self.state_weights, dtype=float)
            if w.ndim != 1 or w.size not in (4, 6) or not np.all(np.isfinite(w)) or np.any(w < 0):
                raise ValueError(f"state_weights must be 4 or 6 finite numbers >= 0, got {self.state_weights!r}")

    def _check_table_options(self) -> None:
        """Raise ``ValueError`` naming a bad ``table_*`` option."""
        if int(self.table_size) != self.table_size or self.table_size < 2:
            raise ValueError(f"table_size must be an integer >= 2, got {self.table_size!r}")
        if self.table_stop_m >= self.table_start_m:
            raise ValueError(f"table_stop_m ({self.table_stop_m}) must be < table_start_m ({self.table_start_m})")
        c = self.table_cornering
        if c is not None and not (isinstance(c, (int, float)) and math.isfinite(c) and c >= 0):
            raise ValueError(f"table_cornering must be None or a finite number >= 0 (rad/s per m), got {c!r}")
        if self.table_design not in TABLE_DESIGNS:
            raise ValueError(f"table_design must be one of {TABLE_DESIGNS}, got {self.table_design!r}")
        f = self.visited_scale
        if f is not None and not (isinstance(f, (int, float)) and math.isfinite(f) and 0.0 <= f <= 1.0):
            raise ValueError(f"visited_scale must be None or a number in [0, 1], got {f!r}")
        if f is not None and self.table_design != "visited":
            raise ValueError(f"visited_scale={f!r} applies to table_design='visited' only")
        if self.table_design == "visited" and c is not None:
            raise ValueError(
                f"table_cornering={c!r} applies to table_design='curve' only; pass table_design='curve' with it "
                "(the default design, 'visited', takes its direction from controllers.rmpc.visited_directions)"
            )

    # ------------------------------------------------------------- matrices
    def vertices(self, augmented: bool, speeds: Sequence[float] | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
        """The polytope vertices of the augmented (6) or tracking (4) model.

        :param speeds: the speeds (m/s) of the vertices; ``None``: both ends of
            ``speed_cell_mps`` (8 vertices) if set, else ``speed_mps`` (4 vertices)
        """
        if speeds is None:
            speeds = self.speed_cell_mps if self.speed_cell_mps is not None else (self.speed_mps,)
        return speed_polytope(self.params, speeds, self.Ts, self.kappa, augmented=augmented, yaw_ref_decay=self.yaw_ref_decay)

    def nominal(self, augmented: bool) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` at the nominal stiffnesses."""
        return polytope(self.params, self.speed_mps, self.Ts, 1.0, augmented=augmented, yaw_ref_decay=self.yaw_ref_decay)[0]

    def weight_speed_mps(self) -> float:
        """The speed (m/s) of the default yaw-rate-error weight: the top of ``speed_cell_mps`` (the cell's
        largest lateral acceleration per unit yaw-rate error), else ``speed_mps``."""
        return float(self.speed_cell_mps[1]) if self.speed_cell_mps is not None else float(self.speed_mps)

    def weights(self, augmented: bool) -> tuple[np.ndarray, np.ndarray]:
        """``(Qw, Rw)`` for the model (defaults: the module docstring)."""
        n = 6 if augmented else 4
        if augmented:
            default: tuple[float, ...] = (1.0, 0.1, 1.0, LATERAL_ACCEL_ERROR_WEIGHT * self.weight_speed_mps() ** 2, 0.0, 0.0)
        else:
            default = (1.0, 0.1, 1.0, 0.1)
        w = np.asarray(self.state_weights if self.state_weights is not None else default, dtype=float)
        if w.size != n:
            raise ValueError(f"state_weights must have {n} entries for this model, got {w.size}")
        r = self.input_weight if self.input_weight is not None else (100.0 if augmented else 10.0)
        return np.diag(w), np.array([[float(r)]])

    def bounds(self, augmented: bool) -> tuple[float, np.ndarray]:
        """``(u_max, x_max)``: the input bound and the state bounds (``inf`` = none)."""
        inf = np.inf
        if augmented:
            u_max = self.limits.increment_max(self.Ts)
            x_max = np.array([self.e_y_max, inf, self.e_psi_max, inf, self.limits.angle_max_rad, inf])
        else:
            u_max = self.limits.angle_max_rad
            x_max = np.array([self.e_y_max, inf, self.e_psi_max, inf])
        return u_max, x_max

    def table_states(self, augmented: bool) -> np.ndarray:
        """The offline design states (N, n): ``s_k d``, ``s_k`` geometric; augmented, ``d = e_y + c xi_o``
        (``table_design="curve"``: ``c`` = :attr:`table_cornering`, ``xi_o`` at ``speed_mps`` or the low end
        of ``speed_cell_mps``) or ``d = e_y + f (d_v - e_y)`` (``"visited"``: ``d_v`` the measured direction
        of the design's speed cell, the cell of ``speed_mps`` for a single-speed design); ``d = e_y`` for
        4 states."""
        d = np.zeros(6 if augmented else 4)
        d[0] = 1.0
        if augmented and self.table_design == "visited":
            cell = self.speed_cell_mps
            if cell is None:
                try:
                    cell = speed_cell(self.speed_mps)
                except ValueError as exc:
                    raise ValueError(
                        f"table_design='visited' has measured directions for the speed cells of SPEED_GRID_MPS only; "
                        f"speed_mps={self.speed_mps!r} has none: pass table_design='curve' ({exc})"
                    ) from exc
            if self.visited_scale is None:
                raise ValueError("visited_scale=None has no design states of its own: see feasible_table()")
            d = d + float(self.visited_scale) * (visited_direction(cell) - d)
            return geometric_states(d, self.table_start_m, self.table_stop_m, int(self.table_size))
        if augmented and self.table_cornering is None:
            raise ValueError("table_cornering=None has no design states of its own: see feasible_table()")
        if augmented and self.table_cornering:
            # a cell's table is one table for every speed of the cell: its curve is that of the cell's low end
            at = self if self.speed_cell_mps is None else replace(self, speed_mps=float(self.speed_cell_mps[0]))
            d = d + float(self.table_cornering) * steady_state_gain(at)
        return geometric_states(d, self.table_start_m, self.table_stop_m, int(self.table_size))

    def table_label(self, augmented: bool) -> str:
        """What the offline table of this design is for, as its progress lines name it: the model, the speed
        (or speed cell), the design states and the leak ``lambda``, e.g. ``"of the 6-state augmented model at
        15 m/s ('visited' design states, lambda = 0.95)"``."""
        model = "6-state augmented model" if augmented else "4-state tracking model"
        cell = self.speed_cell_mps
        speed = f"for the speed cell {cell[0]:g}-{cell[1]:g} m/s" if cell is not None else f"at {self.speed_mps:g} m/s"
        states = self.table_design if augmented else "e_y"
        if augmented and self.table_design == "curve":
            states += f", c = {self.table_cornering:g}" if self.table_cornering is not None else ""
        if augmented and self.table_design == "visited" and self.visited_scale not in (None, VISITED_SCALE_LADDER[0]):
            states += f", f = {self.visited_scale:g}"
        decay = f", lambda = {self.yaw_ref_decay:g}" if augmented else ""
        return f"of the {model} {speed} ('{states}' design states{decay})"

    def table(self, augmented: bool) -> OfflineTable:
        """The (cached) offline table of this design, certified at its vertices and, with
        ``speed_cell_mps``, at every speed of :func:`~controllers.rmpc.speed_schedule.check_speeds`.

        :raises LMIError: a build fails, or the table fails its certificate at a speed of the cell
            (the message names the speed and the condition)
        """
        if self._takes_ladder(augmented):
            return self.feasible_table(augmented)[1]
        u_max, x_max = self.bounds(augmented)
        Qw, Rw = self.weights(augmented)
        ipm = str(self.table_solver).upper() == FAST_SOLVER
        table = OfflineTable.load_or_build(
            self.vertices(augmented),
            Qw,
            Rw,
            u_max,
            x_max,
            self.table_states(augmented),
            solver=self.table_solver,
            solver_options=None if ipm else self.solver_options,
            fallback_solver=self.solver,
            fallback_options=self.solver_options if ipm else None,
            interpolate=self.interpolate,
            cache_dir=self.cache_dir,
            use_cache=self.use_cache,
            label=self.table_label(augmented),
        )
        if self.speed_cell_mps is not None:
            speeds = check_speeds(self.speed_cell_mps)
            try:
                table.verify(self.vertices(augmented, speeds.tolist()), Qw, Rw, u_max, x_max)
            except LMIError as exc:
                # "level[3].decrease[9]": vertex 9 of the check polytope, 4 stiffness corners per speed
                vertex = condition_vertex((exc.constraint or "").rsplit(".", 1)[-1])
                where = f" at {speeds[vertex // 4]:g} m/s" if vertex is not None else ""
                raise exc.with_context(
                    f"the offline table of the speed cell {self.speed_cell_mps} m/s fails its certificate{where} "
                    f"(checked every {CHECK_STEP_MPS:g} m/s)"
                ) from exc
        return table

    def _takes_ladder(self, augmented: bool) -> bool:
        """The table's ``c`` (``f``) is the first of :data:`TABLE_CORNERING_LADDER`
        (:data:`~controllers.rmpc.visited_directions.VISITED_SCALE_LADDER`) that certifies: an augmented curve
        (visited) design without a given ``table_cornering`` (``visited_scale``)."""
        if not augmented:
            return False
        if self.table_design == "curve":
            return self.table_cornering is None
        return self.visited_scale is None

    def feasible_table(self, augmented: bool) -> tuple[TrackerDesign, OfflineTable]:
        """This design and its table. The augmented design has a concrete :attr:`table_cornering`
        (``table_design="curve"``) or :attr:`visited_scale` (``"visited"``): the given one, or for ``None`` the first
        of :data:`TABLE_CORNERING_LADDER` (:data:`~controllers.rmpc.visited_directions.VISITED_SCALE_LADDER`) whose
        table builds and certifies; otherwise it is returned as is.

        :raises LMIError: no step of the ladder gives a table (the message lists each failure)
        """
        if not self._takes_ladder(augmented):
            return self, self.table(augmented)
        failures = []
        curve = self.table_design == "curve"
        key = "table_cornering" if curve else "visited_scale"
        for value in TABLE_CORNERING_LADDER if curve else VISITED_SCALE_LADDER:
            design = replace(self, table_cornering=value) if curve else replace(self, visited_scale=value)
            try:
                return design, design.table(augmented)
            except LMIError as exc:
                if exc.status not in _LADDER_STEPS_ON:  # a solver or numerical failure is not "no table at this step"
                    raise
                failures.append(f"{key}={value:g}: {exc}")
        raise LMIError("no offline table certifies at this design: " + "; ".join(failures), status="infeasible")

    def outermost_axis_state(self) -> np.ndarray:
        """The paper's outermost design state (6,): ``table_start_m`` of ``e_y``, the rest 0 (the online
        tracker's first solve)."""
        return replace(self, table_cornering=0.0, table_design="curve").table_states(True)[0]


def _check_speed_cell(cell: Any, speed_mps: float) -> None:
    """Raise ``ValueError`` unless ``cell`` is a tuple ``(lo, hi)``, ``0 < lo < hi`` (m/s), holding ``speed_mps``."""
    if (
        not isinstance(cell, tuple)
        or len(cell) != 2
        or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in cell)
        or not 0 < cell[0] < cell[1]
    ):
        raise ValueError(f"speed_cell_mps must be a tuple (lo, hi) with 0 < lo < hi (m/s), got {cell!r}")
    if not cell[0] <= speed_mps <= cell[1]:
        raise ValueError(f"speed_mps={speed_mps!r} is outside speed_cell_mps={cell!r}")


def _check_xi(xi: Any, n: int) -> np.ndarray:
    x = np.asarray(xi, dtype=float)
    if x.shape != (n,):
        x = x.reshape(-1) if x.size == n else x
        if x.shape != (n,):
            raise ValueError(f"xi must have shape ({n},), got {np.shape(xi)}")
    if not np.isfinite(x).all():
        raise ValueError(f"xi must be finite, got {x!r}")
    return x


class _Tracker:
    """Base of the trackers: a :class:`controllers.base.Tracker` on the design's model."""

    name: str = ""

    def __init__(self, design: TrackerDesign, augmented: bool) -> None:
        self.design = design
        self.augmented = augmented
        self.model: str = "augmented" if augmented else "tracking"
        self.input_kind: str = "steering_increment" if augmented else "steering_angle"
        self.n: int = 6 if augmented else 4
        self.u_max, self.x_max = design.bounds(augmented)
        self.diagnostics: Mapping[str, Any] = {}

    def reset(self) -> None:
        """Forget the episode's state (diagnostics, last gain of ``online``)."""
        self.diagnostics = {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, model={self.model!r})"


class OfflineTracker(_Tracker):
    """Table look-up tracker (``offline``, ``offset-offline``, ``offline-no-am``).

    :param table: the offline table (built on the tracker's model)
    :param offset: add the steady-state offset (``offset-offline``, augmented only)
    """

    def __init__(
        self, name: str, design: TrackerDesign, augmented: bool, offset: bool = False, table: OfflineTable | None = None
    ) -> None:
        if table is None:
            design, table = design.feasible_table(augmented)
        super().__init__(design, augmented)
        self.name = name
        self.table = table
        self.offset = bool(offset)
        self._xi_o = steady_state_gain(design) if offset else None

    def control(self, xi: Any) -> float:
        """One step: ``Delta u`` (rad) or ``delta_f`` (rad) for the error state ``xi``."""
        t0 = time.perf_counter()
        x = _check_xi(xi, self.n)
        if self._xi_o is not None:
            x = x - self._xi_o * x[5]
        res = self.table.lookup(x)
        u = float(res.u[0])
        self.diagnostics = OfflineDiagnostics(
            time_s=time.perf_counter() - t0,
            input_request=float(res.request[0]),
            input_limit=float(self.u_max),
            region=res.region,
            alpha=res.alpha,
            saturated=res.saturated,
            outside=res.outside,
            fallback=False,
        )
        return u


class _OnlineSolverOptions(TypedDict, total=False):
    """The solver keyword arguments of :class:`~controllers.rmpc.lmi.KothareProblem` set by :class:`OnlineTracker`."""

    solver: str
    solver_options: dict[str, Any] | None
    fallback_solver: str | None
    fallback_options: dict[str, Any] | None
    screen: bool


class OnlineTracker(_Tracker):
    """Kothare et al. (1996) LMI solved at every step on the augmented model (``online``).

    A failed solve falls back to the last verified gain (flag ``fallback``); before the
    first successful solve the fallback is the gain solved at construction for the
    outermost table design state. With ``online_solver="IPM"`` each solve leaves out the LMI
    blocks that were slack at the previous step (``KothareProblem(screen=True)``; every
    condition is still certified, and the first step after :meth:`reset` solves them all),
    and a failed or unverified IPM solve is first re-solved with ``design.solver`` (Clarabel):
    diagnostics ``solver`` (which solver produced the gain), ``iterations`` and
    ``solver_fallback`` (the IPM failure, or ``None``).
    """

    name = "online"

    def __init__(self, design: TrackerDesign) -> None:
        super().__init__(design, augmented=True)
        Qw, Rw = design.weights(True)
        online = str(design.online_solver).upper()
        options: _OnlineSolverOptions
        if online == FAST_SOLVER:
            options = {
                "solver": FAST_SOLVER,
                "fallback_solver": design.solver,
                "fallback_options": design.solver_options,
                "screen": True,  # leave the slack LMI blocks out, certify all (KothareProblem)
            }
        else:
            options = {"solver": online, "solver_options": design.solver_options}
        self.problem = KothareProblem(design.vertices(True), Qw, Rw, self.u_max, self.x_max, **options)
        self._initial = self.problem.solve(design.outermost_axis_state())
        self.K = self._initial.K.copy()
        self.last_solution = self._initial

    def reset(self) -> None:
        """Forget the episode: diagnostics, last gain and the IPM's warm start."""
        super().reset()
        self.K = self._initial.K.copy()
        self.last_solution = self._initial
        self.problem.forget_warm_start()

    def control(self, xi: Any) -> float:
        """One step: solve the LMIs at ``xi`` and return ``Delta u = K xi`` (rad)."""
        t0 = time.perf_counter()
        x = _check_xi(xi, self.n)
        norm = float(np.linalg.norm(x))
        fallback, status, gamma = False, "optimal", float("nan")
        solver, iterations, solver_fallback = None, None, None
        if norm == 0.0:
            status = "zero_state"
        else:
            x_solve = x if norm >= self.design.min_state_norm else x * (self.design.min_state_norm / norm)
            try:
                sol = self.problem.solve(x_solve)
                self.K = sol.K
                self.last_solution = sol
                gamma = sol.gamma
                solver, iterations, solver_fallback = sol.solver, sol.iterations, sol.fallback
            except LMIError as exc:
                fallback, status = True, f"{exc.status or 'error'}: {exc}"
        request = float((self.K @ x)[0])
        saturated = abs(request) > self.u_max * (1.0 + 1e-9)
        u = float(np.clip(request, -self.u_max, self.u_max)) if saturated else request
        self.diagnostics = OnlineDiagnostics(
            time_s=time.perf_counter() - t0,
            input_request=request,
            input_limit=float(self.u_max),
            status=status,
            gamma=gamma,
            solver=solver,
            iterations=iterations,
            solver_fallback=solver_fallback,
            saturated=saturated,
            outside=fallback,
            fallback=fallback,
        )
        return u


class LQRTracker(_Tracker):
    """Nominal discrete LQR on the augmented model (``lqr``): ``Delta u = K xi``, saturated."""

    name = "lqr"

    def __init__(self, design: TrackerDesign) -> None:
        super().__init__(design, augmented=True)
        A, B = design.nominal(True)
        Qw, Rw = design.weights(True)
        P = scipy.linalg.solve_discrete_are(A, B, Qw, Rw)
        self.K = -np.linalg.solve(Rw + B.T @ P @ B, B.T @ P @ A)
        self.P = P

    def control(self, xi: Any) -> float:
        """One step: ``Delta u = K xi`` clipped to ``|Delta u| <= u_max`` (rad)."""
        t0 = time.perf_counter()
        x = _check_xi(xi, self.n)
        request = float(self.K[0] @ x)
        saturated = abs(request) > self.u_max
        u = math.copysign(self.u_max, request) if saturated else request
        self.diagnostics = LQRDiagnostics(
            time_s=time.perf_counter() - t0,
            input_request=request,
            input_limit=float(self.u_max),
            status="lqr",
            saturated=saturated,
            outside=False,
            fallback=False,
        )
        return u


def steady_state_gain(design: TrackerDesign) -> np.ndarray:
    """``xi_o`` per unit ``psi_dot_ref`` (6,): the nominal steady state of constant cornering.

    Solves ``xi_o = A xi_o + B Delta u_o + E r`` of the extended nominal model with
    ``Delta u_o = 0``, ``e_y = 0`` and ``r = 1``: the 4 equations of the error model for
    the unknowns ``(de_y, e_psi, de_psi, delta)``; the augmented entry is ``r = 1``.
    """
    Ad, Bd, Ed = discrete_error_model(design.params, design.speed_mps, design.Ts)
    I = np.eye(4)
    M = np.column_stack([(I - Ad)[:, 1:4], -Bd[:, 0]])
    cond = np.linalg.cond(M)
    if not np.isfinite(cond) or cond > 1e12:
        raise ValueError(f"the steady-state condition is singular (condition number {cond:.3g})")
    z = np.linalg.solve(M, Ed[:, 0])
    return np.array([0.0, z[0], z[1], z[2], z[3], 1.0])


_DESIGN_KEYS = tuple(f.name for f in fields(TrackerDesign))


def make_tracker(name: str, **options: Any) -> Tracker:
    """Build the tracker ``name`` (one of :data:`TRACKER_NAMES`).

    :param options: fields of :class:`TrackerDesign` (e.g. ``kappa=1.3``, ``use_cache=False``)
    :raises ValueError: unknown name, unknown option or an out-of-range value
    """
    if name not in TRACKER_NAMES:
        raise ValueError(f"unknown tracker {name!r}; valid: {', '.join(TRACKER_NAMES)}")
    unknown = sorted(set(options) - set(_DESIGN_KEYS))
    if unknown:
        raise ValueError(f"unknown tracker option(s) {unknown}; valid: {', '.join(_DESIGN_KEYS)}")
    for key in ("state_weights", "speed_cell_mps"):
        if isinstance(options.get(key), (list, np.ndarray)):
            options[key] = tuple(float(v) for v in options[key])
    design = TrackerDesign(**options)
    if name == "offline":
        return OfflineTracker(name, design, augmented=True)
    if name == "offset-offline":
        return OfflineTracker(name, design, augmented=True, offset=True)
    if name == "offline-no-am":
        return OfflineTracker(name, design, augmented=False)
    if name == "online":
        return OnlineTracker(design)
    if name == "nominal-mpc":
        from controllers.rmpc.nominal_mpc import NominalMPCTracker

        return NominalMPCTracker(design)
    return LQRTracker(design)

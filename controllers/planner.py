"""APF trajectory planner: the upper layer of the paper ("Motion Planning Approach").

The planner turns the env's observation into a reference :class:`~controllers.common.Trajectory`
for the tracker:

1. a quintic lane-change reference ``y_ref(t)`` (``controllers.common.quintic_profile``),
   started by the V2X warning (``obs["v2x"]``) towards ``target_lane_y``; before the
   warning the reference is the centre of the ego's lane;
2. the artificial potentials of the paper, summed into ``J_syn = J_obs + J_lane + J_road``
   (:func:`obstacle_potential`, :func:`lane_potential`, :func:`road_potential`), with the
   road users predicted forward at constant velocity;
3. the trajectory optimization

   ``J_traj = sum_{k=1..N} Q (y_k - y_ref,k)^2 + sum_{k=0..N-1} (R u_k^2 + R_d (u_k - u_{k-1})^2)
   + S sum_{k=1..N} J_syn(x_k, y_k, t_k)``

   on a lateral model at the current speed ``v`` with input ``u`` = yaw rate of the path
   (rad/s): ``chi' = u``, ``y' = v chi``, ``x' = v`` (``chi`` the course angle), integrated
   exactly for piecewise-constant ``u``. The lateral acceleration ``v |u|`` is bounded by
   ``lat_accel_fraction * road_mu * g`` (box bounds on ``u``). ``y`` is linear in ``u``
   (``y = y_free + G u``), so the gradient of ``J_traj`` is analytic
   (``G^T dJ/dy + ...``, both products by cumulative sums); it is solved with scipy's
   L-BFGS-B, warm-started from the previous plan. The potentials are not convex: on events
   and whenever the warm-started solution still meets an object, it is also started from
   the reference's own input and from a pass on either side of the conflict, and the best
   local solution is kept. ``R_d`` is our addition (smoothness of the yaw rate the tracker
   has to follow); ``R_d = 0`` is the paper's cost.

Replanning: every ``replan_period_s`` (0.1 s, 10 Hz), at once on the V2X warning, a change
of target lane or a newly visible pedestrian; from the previous plan's state at the
present time (a consistent reference for the tracker) unless the ego has drifted more than
``reinit_threshold_m`` from it. Prediction: constant velocity; a pedestrian's footprint is
swept from its present to its predicted position (``sweep_pedestrians``: it may stop at
any time, so neither side of its path is assumed free).

If the optimizer fails (exception, non-finite result, line-search failure, or a cost
above that of its initial guess) the planner returns the quintic reference itself
(``source="quintic"``).

Guards on the paper's formulas (see the functions' docstrings):

- ``sigma_x``: the paper's ``min{(xdot - xdot_obs)^2, (x - x_obs)^2}`` behind the object is
  zero at ``x = x_obs`` or for equal speeds, which makes the potential ``0/0`` or zero
  everywhere. We floor it by the "otherwise" value, ``sigma_x = max(min{...}, (L+eps)^2)``,
  so ``sigma_x`` is never below ``(L+eps)^2 > 0`` and is continuous at ``x = x_obs``.
- ``J_road`` is singular at the road edges and *decreases* again outside the road. Within
  ``road_guard_m`` of an edge and beyond it we continue it by a quadratic that matches its
  value and slope at ``edge -/+ road_guard_m`` and has the curvature
  ``max(J_road'', road_wall_curvature)``: finite, C1, increasing outwards, and a wall
  (the paper's reciprocal barrier alone is too flat to compete with ``J_obs`` near the edge
  without biasing the lane centres).
- the obstacle shape exponent: ``B^c`` with ``B = 0`` (exact overlap) and ``c < 1`` has an
  infinite derivative; the derivative uses ``max(B, 1e-12)``.

Object sizes: by default (``inflate_with_ego=True``) the paper's ``L_obs`` and ``w_obs`` are
the extents of the object in the ego's configuration space (object length + ego length,
object width + ego width), and the road edges of ``J_road`` are moved in by half the ego
width, since the potentials are evaluated at the ego's centre of gravity; with ``False``
the raw sizes and edges are used.

Defaults (tuned on the env's scenarios): ``A_obs = 1``, ``c = 3``, ``eps = 1 m``,
``A_lane = 0.005``, ``d = 1 m``, ``eta = 1e-4``, ``Q = 1``, ``R = 1``, ``R_d = 20``,
``S = 300``, ``N_traj = 40`` at ``Ts = 0.05 s`` (2 s); lateral acceleration bound
``0.6 mu g`` (at most 4 m/s^2); quintic duration from ``5.77 dy / T^2 <= 0.5 mu g``,
within [3.5, 6] s (3.96 s at ``mu = 0.3``).
"""

from __future__ import annotations

import ctypes
import glob
import os
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import minimize

from controllers.common import Trajectory, quintic_lane_change, quintic_profile

__all__ = [
    "GRAVITY_MPS2",
    "APFPlanner",
    "PlannerConfig",
    "PotentialParams",
    "lane_marks",
    "lane_potential",
    "obstacle_potential",
    "potential_field",
    "predict_objects",
    "road_potential",
    "sigma_x",
    "sigma_y",
    "validate_observation",
]

GRAVITY_MPS2: float = 9.81

KIND_VEHICLE, KIND_PEDESTRIAN, KIND_OBSTACLE = 1, 2, 3


@dataclass(frozen=True)
class PotentialParams:
    """Parameters of the artificial potentials (paper, "Traffic-behavioral Obstacle Formulation").

    :param A_obs: maximum obstacle potential ``A_obs`` (-)
    :param c: obstacle shape exponent ``c`` (> 0; ``c > 1`` flattens the top, steepens the sides)
    :param eps_m: safety factor ``epsilon`` added to the object length in ``sigma_x`` (m)
    :param A_lane: maximum lane-mark potential ``A_lane`` (-)
    :param d_lane_m: lane-mark potential width ``d`` (m)
    :param eta: road-boundary gain ``eta`` (m^2)
    :param road_guard_m: distance from a road edge where ``J_road`` is continued by a quadratic (m)
    :param road_wall_curvature: least curvature of that continuation (1/m^2)
    :param inflate_with_ego: use configuration-space sizes (object + ego) as ``L_obs``, ``w_obs``
    :param ego_length_m: ego length (m), used when ``inflate_with_ego``
    :param ego_width_m: ego width (m), used when ``inflate_with_ego``
    :param sweep_pedestrians: predict a pedestrian's footprint as swept from its present
        position to its constant-velocity prediction (it may stop at any time), instead of
        the predicted position alone
    """

    A_obs: float = 1.0
    c: float = 3.0
    eps_m: float = 1.0
    A_lane: float = 0.005
    d_lane_m: float = 1.0
    eta: float = 1e-4
    road_guard_m: float = 0.25
    road_wall_curvature: float = 10.0
    inflate_with_ego: bool = True
    ego_length_m: float = 4.7
    ego_width_m: float = 1.9
    sweep_pedestrians: bool = True

    def __post_init__(self) -> None:
        for name in ("A_obs", "A_lane", "eta", "eps_m", "road_wall_curvature"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"PotentialParams.{name} must be finite and >= 0, got {value!r}")
        for name in ("c", "d_lane_m", "road_guard_m", "ego_length_m", "ego_width_m"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"PotentialParams.{name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class PlannerConfig:
    """Configuration of :class:`APFPlanner`.

    :param n_traj: horizon ``N_traj`` (optimization steps)
    :param Ts: control period, the sampling of the output trajectory (s)
    :param plan_dt_s: optimization step (s), an integer multiple of ``Ts``; ``None`` = ``Ts``
    :param replan_period_s: time between replans (s), <= 0.1 (>= 10 Hz)
    :param q_traj: ``Q_traj``, weight of ``(y - y_ref)^2`` (1/m^2)
    :param r_traj: ``R_traj``, weight of the input (yaw rate) ``u^2`` (s^2/rad^2)
    :param r_rate: ``R_d``, weight of ``(u_k - u_{k-1})^2`` (s^2/rad^2); 0 = the paper's cost
    :param s_traj: ``S_traj``, weight of ``J_syn``
    :param road_mu: road adhesion assumed until :meth:`APFPlanner.reset` gets ``info["road_mu"]``
    :param lat_accel_fraction: lateral acceleration bound of the optimizer, fraction of ``mu g``
    :param lat_accel_max_mps2: absolute cap of that bound (m/s^2)
    :param lane_change_duration_s: duration of the quintic; ``None`` = automatic from ``mu``
        (peak lateral acceleration ``5.77 dy / T^2 <= ref_accel_fraction * mu g``, clipped to
        ``[min_duration_s, max_duration_s]``)
    :param ref_accel_fraction: fraction of ``mu g`` for the automatic quintic duration
    :param min_duration_s: shortest automatic lane-change duration (s)
    :param max_duration_s: longest automatic lane-change duration (s)
    :param max_iterations: L-BFGS-B iteration limit per solve
    :param reinit_threshold_m: replan from the measured state instead of the previous plan
        when the ego is farther than this from it (m)
    :param multi_start: on events (warning, new pedestrian) and whenever the warm-started
        solution still meets an object's potential above ``conflict_level``, also start the
        optimizer from the reference's own input and from a pass on either side of the
        closest conflict, and keep the best solution (the potentials are not convex)
    :param conflict_level: ``J_obs`` level (fraction of ``A_obs``) that counts as a conflict
    :param potentials: the potentials' parameters
    """

    n_traj: int = 40
    Ts: float = 0.05
    plan_dt_s: float | None = None
    replan_period_s: float = 0.1
    q_traj: float = 1.0
    r_traj: float = 1.0
    r_rate: float = 20.0
    s_traj: float = 300.0
    road_mu: float = 1.0
    lat_accel_fraction: float = 0.6
    lat_accel_max_mps2: float = 4.0
    lane_change_duration_s: float | None = None
    ref_accel_fraction: float = 0.5
    min_duration_s: float = 3.5
    max_duration_s: float = 6.0
    max_iterations: int = 100
    reinit_threshold_m: float = 0.5
    multi_start: bool = True
    conflict_level: float = 0.05
    potentials: PotentialParams = field(default_factory=PotentialParams)

    def __post_init__(self) -> None:
        if int(self.n_traj) != self.n_traj or self.n_traj < 2:
            raise ValueError(f"PlannerConfig.n_traj must be an integer >= 2, got {self.n_traj!r}")
        for name in (
            "Ts",
            "replan_period_s",
            "road_mu",
            "lat_accel_fraction",
            "lat_accel_max_mps2",
            "ref_accel_fraction",
            "min_duration_s",
            "max_duration_s",
            "reinit_threshold_m",
        ):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"PlannerConfig.{name} must be finite and > 0, got {value!r}")
        for name in ("q_traj", "r_traj", "r_rate", "s_traj"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"PlannerConfig.{name} must be finite and >= 0, got {value!r}")
        if self.replan_period_s > 0.1 + 1e-9:
            raise ValueError(
                f"PlannerConfig.replan_period_s must be <= 0.1 s (replan at >= 10 Hz), got {self.replan_period_s!r}"
            )
        if self.plan_dt_s is not None:
            ratio = self.plan_dt_s / self.Ts
            if not np.isfinite(ratio) or ratio < 1 or abs(ratio - round(ratio)) > 1e-6:
                raise ValueError(
                    f"PlannerConfig.plan_dt_s must be an integer multiple of Ts={self.Ts}, got {self.plan_dt_s!r}"
                )
        if self.lane_change_duration_s is not None and not (
            np.isfinite(self.lane_change_duration_s) and self.lane_change_duration_s > 0
        ):
            raise ValueError(
                f"PlannerConfig.lane_change_duration_s must be None or finite and > 0, got {self.lane_change_duration_s!r}"
            )
        if self.min_duration_s > self.max_duration_s:
            raise ValueError(f"PlannerConfig.min_duration_s ({self.min_duration_s}) > max_duration_s ({self.max_duration_s})")
        if int(self.max_iterations) != self.max_iterations or self.max_iterations < 0:
            raise ValueError(f"PlannerConfig.max_iterations must be an integer >= 0, got {self.max_iterations!r}")

    @property
    def substeps(self) -> int:
        """Output samples per optimization step (``plan_dt_s / Ts``)."""
        return 1 if self.plan_dt_s is None else int(round(self.plan_dt_s / self.Ts))

    @property
    def step_s(self) -> float:
        """The optimization step (s)."""
        return self.Ts * self.substeps


# --------------------------------------------------------------------------- potentials


def sigma_x(dx: np.ndarray, dvx: np.ndarray, length_m: np.ndarray, eps_m: float) -> np.ndarray:
    """Longitudinal convergence coefficient ``sigma_x`` of the paper, with its guard (m^2).

    Paper: ``min{(xdot - xdot_obs)^2, (x - x_obs)^2}`` if ``x <= x_obs`` (the ego behind the
    object), else ``(L_obs + eps)^2``. Guard: behind the object the value is floored at
    ``(L_obs + eps)^2``, so it is > 0 for equal speeds or ``x = x_obs`` and continuous there.

    :param dx: ``x_glo - x_obs`` (m), any shape
    :param dvx: ``xdot - xdot_obs`` (m/s), broadcastable with ``dx``
    :param length_m: ``L_obs`` (m), broadcastable
    :param eps_m: safety factor ``epsilon`` (m)
    """
    dx, dvx, length_m = np.broadcast_arrays(np.asarray(dx, float), np.asarray(dvx, float), np.asarray(length_m, float))
    floor = (length_m + eps_m) ** 2
    behind = np.maximum(np.minimum(dvx**2, dx**2), floor)
    return np.where(dx <= 0.0, behind, floor)


def sigma_y(width_m: np.ndarray) -> np.ndarray:
    """Lateral convergence coefficient ``sigma_y = (w_obs / 2)^2`` (m^2)."""
    return (np.asarray(width_m, float) / 2.0) ** 2


def obstacle_potential(
    x: np.ndarray,
    y: np.ndarray,
    x_obs: np.ndarray,
    y_obs: np.ndarray,
    sig_x: np.ndarray,
    sig_y: np.ndarray,
    A_obs: float,
    c: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``A_obs exp(-B^c)``, ``B = (x - x_obs)^2 / (2 sigma_x) + (y - y_obs)^2 / (2 sigma_y)``, per object.

    All arrays broadcast together (for example ``x``, ``y`` of shape ``(N, 1)`` and the
    object arrays of shape ``(N, M)``); sum over the object axis for ``J_obs``.

    :return: the potential and its derivative with respect to ``y`` (1/m), same shape
    """
    dy = y - y_obs
    B = (x - x_obs) ** 2 / (2.0 * sig_x) + dy**2 / (2.0 * sig_y)
    Bc = B**c
    J = A_obs * np.exp(-Bc)
    dJ_dy = -J * c * np.maximum(B, 1e-12) ** (c - 1.0) * dy / sig_y
    return J, dJ_dy


def lane_potential(y: np.ndarray, marks_y: np.ndarray, A_lane: float, d_m: float) -> tuple[np.ndarray, np.ndarray]:
    """``J_lane = sum_k A_lane exp(-(y - y_mark,k)^2 / d^2)`` and its ``y`` derivative.

    :param y: lateral positions (m), any shape
    :param marks_y: lane-mark positions (m), shape (K,)
    """
    y = np.asarray(y, float)
    marks = np.asarray(marks_y, float).reshape((1,) * y.ndim + (-1,))
    diff = y[..., None] - marks
    e = A_lane * np.exp(-(diff**2) / d_m**2)
    return e.sum(-1), (-2.0 * diff / d_m**2 * e).sum(-1)


def _road_formula(y: np.ndarray, y_min: float, y_max: float, eta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a, b = y - y_max, y - y_min
    f = 1.0 / a - 1.0 / b
    df = -1.0 / a**2 + 1.0 / b**2
    ddf = 2.0 / a**3 - 2.0 / b**3
    return 0.5 * eta * f**2, eta * f * df, eta * (df**2 + f * ddf)


def road_potential(
    y: np.ndarray, y_min: float, y_max: float, eta: float, guard_m: float, wall_curvature: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """``J_road = eta/2 (1/(y - y_max) - 1/(y - y_min))^2`` with a guard at the edges, and its derivative.

    Inside ``[y_min + guard_m, y_max - guard_m]`` this is the paper's formula. Beyond
    (including outside the road, where the formula would decrease again and is singular
    at the edges) it is continued by the quadratic with the formula's value and slope at the
    guard point and the curvature ``max(J'', wall_curvature)`` (``wall_curvature = 0``: the
    second-order Taylor expansion): finite, C1, increasing outwards.

    :param y: lateral positions (m), any shape
    :param y_min: lower road edge (m)
    :param y_max: upper road edge (m), ``> y_min + 2 guard_m``
    """
    if not y_max - y_min > 2.0 * guard_m:
        raise ValueError(f"road edges y_min={y_min}, y_max={y_max} must be more than 2*road_guard_m={2 * guard_m} apart")
    y = np.asarray(y, float)
    lo, hi = y_min + guard_m, y_max - guard_m
    yc = np.clip(y, lo, hi)
    J, dJ, ddJ = _road_formula(yc, y_min, y_max, eta)
    ddJ = np.maximum(ddJ, wall_curvature)
    h = y - yc
    return J + dJ * h + 0.5 * ddJ * h**2, dJ + ddJ * h


def lane_marks(road: np.ndarray) -> np.ndarray:
    """Lane-mark positions (m) between consecutive lane centres of ``obs["road"]``."""
    centres = np.sort(np.asarray(road[:-2], float))
    return 0.5 * (centres[1:] + centres[:-1])


def _road_edges(road: np.ndarray, params: PotentialParams) -> tuple[float, float]:
    """``y_road^min, y_road^max`` for the ego's centre: the road edges, moved inwards by half
    the ego width when ``inflate_with_ego`` (configuration space, as for the objects)."""
    inset = 0.5 * params.ego_width_m if params.inflate_with_ego else 0.0
    return float(road[-2]) + inset, float(road[-1]) - inset


def predict_objects(obs: Mapping[str, np.ndarray], t: np.ndarray, params: PotentialParams) -> dict[str, np.ndarray]:
    """The present road users of ``obs`` predicted at times ``t`` (s) at constant velocity.

    Sizes are configuration-space sizes (object + ego) when ``params.inflate_with_ego``.
    With ``params.sweep_pedestrians`` a pedestrian's footprint at time ``t`` spans its
    present and its predicted position (centre halfway, length and width grown by
    ``|v| t``).

    :return: arrays of shape ``(len(t), M)``: ``x``, ``y`` (m), ``vx`` (m/s), ``length``,
        ``width`` (m), and ``kind`` of shape ``(M,)``
    """
    ego = np.asarray(obs["ego"], float)
    objects = np.asarray(obs["objects"], float)
    rows = objects[objects[:, 0] > 0.5]
    t = np.asarray(t, float)[:, None]
    length, width = rows[:, 5][None, :], rows[:, 6][None, :]
    if params.inflate_with_ego:
        length, width = length + params.ego_length_m, width + params.ego_width_m
    vx, vy = rows[:, 3][None, :], rows[:, 4][None, :]
    shift_x, shift_y = vx * t, vy * t
    length, width = np.broadcast_to(length, shift_x.shape), np.broadcast_to(width, shift_y.shape)
    if params.sweep_pedestrians:
        ped = np.round(rows[:, 7]) == KIND_PEDESTRIAN
        shift_x = np.where(ped, 0.5 * shift_x, shift_x)
        shift_y = np.where(ped, 0.5 * shift_y, shift_y)
        length = np.where(ped, length + np.abs(vx) * t, length)
        width = np.where(ped, width + np.abs(vy) * t, width)
    return {
        "x": ego[0] + rows[:, 1][None, :] + shift_x,
        "y": ego[1] + rows[:, 2][None, :] + shift_y,
        "vx": np.broadcast_to(vx, shift_x.shape),
        "length": length,
        "width": width,
        "kind": rows[:, 7],
    }


def potential_field(
    obs: Mapping[str, np.ndarray],
    grid: tuple[np.ndarray, np.ndarray],
    params: PotentialParams | None = None,
    time_s: float = 0.0,
    ego_speed_mps: float | None = None,
) -> np.ndarray:
    """``J_syn = J_obs + J_lane + J_road`` on a grid of world positions (the paper's "3D map").

    The objects are placed at their observed positions predicted ``time_s`` ahead at constant
    velocity; ``sigma_x`` uses the ego's speed from ``obs["ego"]`` (or ``ego_speed_mps``) as
    the speed of the grid point.

    :param obs: an env observation (``ego``, ``objects``, ``road``)
    :param grid: ``(X, Y)`` world coordinates (m), arrays of the same shape (e.g. ``np.meshgrid``)
    :param params: potential parameters (default :class:`PotentialParams`)
    :param time_s: prediction time of the objects (s)
    :param ego_speed_mps: speed used for ``xdot`` in ``sigma_x`` (m/s)
    :return: ``J_syn`` with the shape of ``X``
    """
    validate_observation(obs)
    params = params or PotentialParams()
    X, Y = (np.asarray(g, float) for g in grid)
    if X.shape != Y.shape:
        raise ValueError(f"grid X and Y must have the same shape, got {X.shape} and {Y.shape}")
    ego = np.asarray(obs["ego"], float)
    speed = float(ego[6]) if ego_speed_mps is None else float(ego_speed_mps)
    objs = {k: v[0] if k != "kind" else v for k, v in predict_objects(obs, np.array([time_s]), params).items()}
    Xe, Ye = X[..., None], Y[..., None]
    sx = sigma_x(Xe - objs["x"], speed - objs["vx"], objs["length"], params.eps_m)
    J_obs, _ = obstacle_potential(Xe, Ye, objs["x"], objs["y"], sx, sigma_y(objs["width"]), params.A_obs, params.c)
    road = np.asarray(obs["road"], float)
    J_lane, _ = lane_potential(Y, lane_marks(road), params.A_lane, params.d_lane_m)
    J_road, _ = road_potential(Y, *_road_edges(road, params), params.eta, params.road_guard_m, params.road_wall_curvature)
    return J_obs.sum(-1) + J_lane + J_road


def validate_observation(obs: Mapping[str, Any]) -> None:
    """Raise ``ValueError`` naming the key when ``obs`` is not a single env observation."""
    if not isinstance(obs, Mapping):
        raise ValueError(f"observation must be a dict with keys ego, objects, road, v2x; got {type(obs).__name__}")
    shapes = {"ego": (7,), "road": None, "v2x": (3,), "objects": None}
    for key, shape in shapes.items():
        if key not in obs:
            raise ValueError(f"observation has no key {key!r}; expected keys: ego, objects, road, v2x")
        value = np.asarray(obs[key])
        if shape is not None and value.shape != shape:
            raise ValueError(f"observation[{key!r}] must have shape {shape}, got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"observation[{key!r}] contains non-finite values")
    objects = np.asarray(obs["objects"])
    if objects.ndim != 2 or objects.shape[1] != 8:
        raise ValueError(f"observation['objects'] must have shape (N, 8), got {objects.shape}")
    road = np.asarray(obs["road"])
    if road.ndim != 1 or road.shape[0] < 3:
        raise ValueError(f"observation['road'] must have shape (lanes_count + 2,), got {road.shape}")
    if float(obs["ego"][6]) <= 0.0:
        raise ValueError(f"observation['ego'] speed vx must be > 0 m/s, got {float(obs['ego'][6])}")


# --------------------------------------------------------------------------- planner


def _load_scipy_blas_thread_control() -> Callable[[int], int] | None:
    """``openblas_set_num_threads_local`` of the OpenBLAS that scipy bundles, if there is one.

    L-BFGS-B calls BLAS on vectors of ``N_traj`` entries; a multithreaded OpenBLAS makes each
    call wake its threads, which costs ~10x the solve itself on a busy 2-core machine. The
    planner limits the *calling thread* to one BLAS thread during its solves (OpenBLAS >= 0.3.27
    keeps that setting per thread); without the library the limit is a no-op.
    """
    try:
        import scipy

        libs = sorted(
            glob.glob(os.path.join(os.path.dirname(os.path.dirname(scipy.__file__)), "scipy.libs", "libscipy_openblas*"))
        )
        for path in libs:
            fn = getattr(ctypes.CDLL(path), "openblas_set_num_threads_local", None)
            if fn is not None:
                fn.argtypes, fn.restype = [ctypes.c_int], ctypes.c_int
                return fn
    except OSError:  # pragma: no cover - platform without the bundled library
        pass
    return None


_SET_BLAS_THREADS_LOCAL = _load_scipy_blas_thread_control()


@contextmanager
def _one_blas_thread() -> Iterator[None]:
    """Run the block with one OpenBLAS thread in this thread (see :func:`_load_scipy_blas_thread_control`)."""
    if _SET_BLAS_THREADS_LOCAL is None:
        yield
        return
    previous = _SET_BLAS_THREADS_LOCAL(1)
    try:
        yield
    finally:
        _SET_BLAS_THREADS_LOCAL(max(int(previous), 1))


def _apply_G(u: np.ndarray, v: float, h: float) -> np.ndarray:
    """``G u``: the lateral displacement ``y_k - y_free,k`` (k = 1..N) caused by the yaw rates ``u``.

    ``chi_k = h sum_{j<k} u_j``, ``y_k = y_{k-1} + v h chi_{k-1} + v h^2 u_{k-1} / 2``, i.e.
    ``G_kj = v h^2 (k - j - 1/2)`` for ``j < k``; computed by cumulative sums (O(N), no BLAS:
    tiny multithreaded BLAS calls are slow on a loaded machine).
    """
    chi = h * np.concatenate(([0.0], np.cumsum(u[:-1])))
    return np.cumsum(v * h * chi + 0.5 * v * h**2 * u)


def _apply_GT(g: np.ndarray, v: float, h: float) -> np.ndarray:
    """``G^T g``: ``(G^T g)_j = v h^2 sum_{k>j} (k - j - 1/2) g_k`` by reverse cumulative sums."""
    k = np.arange(1, len(g) + 1)
    s1 = np.cumsum(g[::-1])[::-1]  # sum_{k >= j+1} g_k, index j
    s2 = np.cumsum((k * g)[::-1])[::-1]
    j = np.arange(len(g))
    return v * h**2 * (s2 - (j + 0.5) * s1)


@dataclass
class _Problem:
    """Everything one solve needs, precomputed (all arrays over the N optimization steps)."""

    y_free: np.ndarray  # (N,) y_k with u = 0
    G: np.ndarray  # (N, N) dy_k / du_j (dense, for the least-squares starts; the cost uses _apply_G)
    v: float  # speed (m/s)
    h: float  # optimization step (s)
    y_ref: np.ndarray  # (N,)
    x_term: np.ndarray  # (N, M) (x_k - x_obs,k)^2 / (2 sigma_x)
    y_obs: np.ndarray  # (N, M)
    sig_y: np.ndarray  # (N, M)
    marks: np.ndarray
    y_min: float
    y_max: float
    u_prev: float


class APFPlanner:
    """The APF trajectory planner (see the module docstring).

    Use :meth:`reset` at the start of an episode, then :meth:`step` once per control period:
    it replans every ``replan_period_s``, immediately on a new V2X warning, a change of
    target lane or a newly visible pedestrian, and otherwise returns the current plan.
    :meth:`plan` replans unconditionally.

    :param config: planner configuration (default :class:`PlannerConfig`)
    :param options: overrides of ``config`` fields (for example ``n_traj=30, s_traj=100``)
    """

    def __init__(self, config: PlannerConfig | None = None, **options: Any) -> None:
        config = config or PlannerConfig()
        if options:
            valid = set(PlannerConfig.__dataclass_fields__)
            unknown = sorted(set(options) - valid)
            if unknown:
                raise ValueError(f"unknown planner option(s) {unknown}; valid: {', '.join(sorted(valid))}")
            config = replace(config, **options)
        self.config = config
        self._road_mu = config.road_mu
        self.reset()

    # ----------------------------------------------------------------- episode state

    def reset(self, obs: Mapping[str, np.ndarray] | None = None, info: Mapping[str, Any] | None = None) -> None:
        """Start an episode: forget the plan; take ``road_mu`` from ``info`` when given."""
        self._road_mu = float(info["road_mu"]) if info is not None and "road_mu" in info else self.config.road_mu
        if not (np.isfinite(self._road_mu) and self._road_mu > 0):
            raise ValueError(f"info['road_mu'] must be finite and > 0, got {self._road_mu!r}")
        self.trajectory: Trajectory | None = None
        self._u_plan: np.ndarray | None = None
        self._time_s = 0.0
        self._plan_time_s = -np.inf
        self._lane_y: float | None = None
        self._target_y: float | None = None
        self._lc_start_y: float | None = None
        self._lc_start_offset_s = 0.0
        self._warning = False
        self._pedestrians_seen = 0
        self.diagnostics: dict[str, Any] = {}
        if obs is not None:
            validate_observation(obs)
            self._lane_y = self._nearest_lane(obs)

    @property
    def road_mu(self) -> float:
        """The road adhesion the planner assumes."""
        return self._road_mu

    @property
    def lat_accel_max_mps2(self) -> float:
        """Lateral acceleration bound of the optimized trajectory (m/s^2)."""
        return min(self.config.lat_accel_fraction * self._road_mu * GRAVITY_MPS2, self.config.lat_accel_max_mps2)

    @property
    def lane_change_duration_s(self) -> float:
        """Duration of the quintic lane change (s) for a 1-lane change at the current ``road_mu``."""
        cfg = self.config
        if cfg.lane_change_duration_s is not None:
            return cfg.lane_change_duration_s
        return self._duration_for(4.0)

    def _duration_for(self, dy: float) -> float:
        cfg = self.config
        if cfg.lane_change_duration_s is not None:
            return cfg.lane_change_duration_s
        a_ref = cfg.ref_accel_fraction * self._road_mu * GRAVITY_MPS2
        T = np.sqrt(5.7735 * abs(dy) / a_ref)
        return float(np.clip(T, cfg.min_duration_s, cfg.max_duration_s))

    @staticmethod
    def _nearest_lane(obs: Mapping[str, np.ndarray]) -> float:
        centres = np.asarray(obs["road"][:-2], float)
        return float(centres[np.argmin(np.abs(centres - float(obs["ego"][1])))])

    # ----------------------------------------------------------------- reference

    def reference(self, obs: Mapping[str, np.ndarray], t: np.ndarray) -> np.ndarray:
        """Quintic lateral reference ``y_ref`` (m) at times ``t`` (s) after the observation."""
        if not self._warning:
            return np.full(np.shape(t), self._lane_y)
        T = self._duration_for(self._target_y - self._lc_start_y)
        elapsed = float(obs["v2x"][2]) - self._lc_start_offset_s
        p, _, _ = quintic_profile((elapsed + np.asarray(t)) / T)
        return self._lc_start_y + (self._target_y - self._lc_start_y) * p

    def _update_events(self, obs: Mapping[str, np.ndarray]) -> str | None:
        """Track the V2X warning, target lane and pedestrians; return the reason to replan now."""
        reason = None
        if self._lane_y is None:
            self._lane_y = self._nearest_lane(obs)
        v2x = np.asarray(obs["v2x"], float)
        if v2x[0] > 0.5:
            target = float(v2x[1])
            if not self._warning:
                self._warning = True
                self._lc_start_y, self._target_y = self._lane_y, target
                self._lc_start_offset_s = 0.0
                reason = "warning"
            elif abs(target - self._target_y) > 1e-6:
                # a new target lane: a new quintic from the current reference point
                self._lc_start_y = float(self.reference(obs, np.zeros(1))[0])
                self._lc_start_offset_s = float(v2x[2])
                self._target_y = target
                reason = "target"
        objects = np.asarray(obs["objects"], float)
        pedestrians = int(np.sum((objects[:, 0] > 0.5) & (np.round(objects[:, 7]) == KIND_PEDESTRIAN)))
        if pedestrians > self._pedestrians_seen:
            reason = reason or "pedestrian"
        self._pedestrians_seen = pedestrians
        return reason

    # ----------------------------------------------------------------- public stepping

    def step(self, obs: Mapping[str, np.ndarray]) -> Trajectory:
        """One control period: replan when due or on an event, and return the current plan."""
        validate_observation(obs)
        reason = self._update_events(obs)
        if self.trajectory is None:
            reason = reason or "initial"
        elif reason is None and self._time_s - self._plan_time_s >= self.config.replan_period_s - 1e-9:
            reason = "period"
        if reason is not None:
            self._plan(obs, reason)
        else:
            self.diagnostics = {**self.diagnostics, "replanned": False, "reason": None, "time_s": 0.0}
        self._time_s += self.config.Ts
        return self.trajectory

    def plan(self, obs: Mapping[str, np.ndarray]) -> Trajectory:
        """Replan now from ``obs`` and return the new trajectory (does not advance time)."""
        validate_observation(obs)
        self._update_events(obs)
        return self._plan(obs, "request")

    # ----------------------------------------------------------------- the solve

    def objective(self, obs: Mapping[str, np.ndarray], u: np.ndarray) -> tuple[float, np.ndarray]:
        """``J_traj`` and its analytic gradient for the yaw-rate sequence ``u`` (rad/s, shape (N_traj,)),
        planned from the measured state of ``obs`` (uses the current reference; for checks and plots)."""
        validate_observation(obs)
        if self._lane_y is None:
            self._lane_y = self._nearest_lane(obs)
        u = np.asarray(u, float)
        if u.shape != (self.config.n_traj,):
            raise ValueError(f"u must have shape ({self.config.n_traj},), got {u.shape}")
        x, y, psi, vy, r, _delta, vx = (float(v) for v in obs["ego"])
        pb = self._build(obs, y, psi + np.arctan2(vy, vx), r)
        return self._cost(u, pb)

    def _initial_state(self, obs: Mapping[str, np.ndarray]) -> tuple[float, float, float, int]:
        """``y0, chi0, u_prev`` to plan from, and the output samples elapsed since the last plan.

        Replanning starts from the previous plan at the present time (a consistent reference
        for the tracker) unless the ego is more than ``reinit_threshold_m`` or 0.1 rad of
        course away from it; then from the measured state (elapsed = -1).
        """
        x, y, psi, vy, r, _delta, vx = (float(v) for v in obs["ego"])
        chi_measured = psi + np.arctan2(vy, vx)
        if self.trajectory is not None:
            i = int(round((self._time_s - self._plan_time_s) / self.config.Ts))
            if i < len(self.trajectory) - 1:
                tr = self.trajectory
                y_p, chi_p, u_p = float(tr.y[i]), float(tr.psi[i]), float(tr.psi_dot[i])
                if abs(y - y_p) <= self.config.reinit_threshold_m and abs(chi_measured - chi_p) <= 0.1:
                    return y_p, chi_p, u_p, i
        return y, chi_measured, r, -1

    def _build(self, obs: Mapping[str, np.ndarray], y0: float, chi0: float, u_prev: float) -> _Problem:
        """The lateral model ``y = y_free + G u`` and the predicted objects over the horizon."""
        cfg = self.config
        N, h = cfg.n_traj, cfg.step_s
        ego = np.asarray(obs["ego"], float)
        v = float(ego[6])
        k = np.arange(1, N + 1)
        t = k * h
        x = ego[0] + v * t
        y_free = y0 + v * h * k * chi0
        j = np.arange(N)
        lag = k[:, None] - j[None, :] - 0.5
        G = np.where(lag > 0, v * h**2 * lag, 0.0)
        objs = predict_objects(obs, t, cfg.potentials)
        x_obs, y_obs = objs["x"], objs["y"]
        ego_vx_world = v * np.cos(ego[2]) - ego[3] * np.sin(ego[2])
        dx = x[:, None] - x_obs
        sx = sigma_x(dx, ego_vx_world - objs["vx"], objs["length"], cfg.potentials.eps_m)
        road = np.asarray(obs["road"], float)
        y_min, y_max = _road_edges(road, cfg.potentials)
        return _Problem(
            y_free=y_free,
            G=G,
            v=v,
            h=h,
            y_ref=self.reference(obs, t),
            x_term=dx**2 / (2.0 * sx),
            y_obs=y_obs,
            sig_y=sigma_y(objs["width"]),
            marks=lane_marks(road),
            y_min=y_min,
            y_max=y_max,
            u_prev=u_prev,
        )

    def _cost(self, u: np.ndarray, pb: _Problem) -> tuple[float, np.ndarray]:
        """``J_traj(u)`` and its analytic gradient."""
        cfg = self.config
        y = pb.y_free + _apply_G(u, pb.v, pb.h)
        err = y - pb.y_ref
        J_syn, dsyn = self._syn(y, pb)
        du = np.diff(u, prepend=pb.u_prev)
        J = cfg.q_traj * err @ err + cfg.r_traj * u @ u + cfg.r_rate * du @ du + cfg.s_traj * J_syn.sum()
        g_y = 2.0 * cfg.q_traj * err + cfg.s_traj * dsyn
        g_du = 2.0 * cfg.r_rate * du
        grad = _apply_GT(g_y, pb.v, pb.h) + 2.0 * cfg.r_traj * u + g_du - np.append(g_du[1:], 0.0)
        return float(J), grad

    def _syn(self, y: np.ndarray, pb: _Problem) -> tuple[np.ndarray, np.ndarray]:
        pp = self.config.potentials
        if pb.y_obs.shape[1]:
            dy = y[:, None] - pb.y_obs
            B = pb.x_term + dy**2 / (2.0 * pb.sig_y)
            Jo = pp.A_obs * np.exp(-(B**pp.c))
            dJo = -Jo * pp.c * np.maximum(B, 1e-12) ** (pp.c - 1.0) * dy / pb.sig_y
            J_obs, dJ_obs = Jo.sum(1), dJo.sum(1)
        else:
            J_obs = dJ_obs = np.zeros_like(y)
        J_lane, dJ_lane = lane_potential(y, pb.marks, pp.A_lane, pp.d_lane_m)
        J_road, dJ_road = road_potential(y, pb.y_min, pb.y_max, pp.eta, pp.road_guard_m, pp.road_wall_curvature)
        return J_obs + J_lane + J_road, dJ_obs + dJ_lane + dJ_road

    def _plan(self, obs: Mapping[str, np.ndarray], reason: str) -> Trajectory:
        start = time.perf_counter()
        cfg = self.config
        N = cfg.n_traj
        y0, chi0, u_prev, shift_samples = self._initial_state(obs)
        pb = self._build(obs, y0, chi0, u_prev)
        u_max = self.lat_accel_max_mps2 / float(obs["ego"][6])
        warm = None
        if self._u_plan is not None and shift_samples >= 0:
            shift = int(round(shift_samples / cfg.substeps))
            warm = np.append(self._u_plan[shift:], np.full(min(shift, N), self._u_plan[-1]))[:N]
        best, best_J, iterations, failure, starts = None, np.inf, 0, None, 0
        guesses = [warm] if warm is not None else [self._reference_input(pb, pb.y_ref)]
        event = reason in ("warning", "pedestrian", "target", "initial")
        while guesses:
            u, J, nit, why = self._solve(guesses.pop(0), pb, u_max)
            iterations, starts = iterations + nit, starts + 1
            if u is None:
                failure = why
            elif best_J > J:
                best, best_J = u, J
            if starts == 1 and cfg.multi_start and (event or best is None or self._in_conflict(best, pb)):
                guesses += self._alternative_guesses(pb, warm is not None)
        if best is None:
            trajectory = self._fallback(obs)
            self._u_plan = None
            source_failure = failure or "no solution"
        else:
            trajectory = self._sample(obs, best, y0, chi0)
            self._u_plan = best
            source_failure = None
        self.trajectory = trajectory
        self._plan_time_s = self._time_s
        elapsed = time.perf_counter() - start
        self.diagnostics = {
            "replanned": True,
            "reason": reason,
            "time_s": elapsed,
            "source": trajectory.source,
            "cost": best_J,
            "iterations": iterations,
            "starts": starts,
            "failure": source_failure,
            "lat_accel_max_mps2": self.lat_accel_max_mps2,
            "warning": self._warning,
        }
        return trajectory

    def _solve(self, u0: np.ndarray, pb: _Problem, u_max: float) -> tuple[np.ndarray | None, float, int, str | None]:
        """One L-BFGS-B run from ``u0``: ``(u, J, iterations, None)`` or ``(None, inf, iterations, why)``."""
        cfg = self.config
        u0 = np.clip(u0, -u_max, u_max)
        J0, _ = self._cost(u0, pb)
        try:
            with _one_blas_thread():
                res = minimize(
                    self._cost,
                    u0,
                    args=(pb,),
                    jac=True,
                    method="L-BFGS-B",
                    bounds=[(-u_max, u_max)] * cfg.n_traj,
                    options={"maxiter": cfg.max_iterations, "ftol": 1e-9, "gtol": 1e-6},
                )
        except (ValueError, FloatingPointError, ArithmeticError) as exc:  # pragma: no cover - defensive
            return None, np.inf, 0, f"exception: {exc}"
        ok = bool(np.all(np.isfinite(res.x))) and np.isfinite(res.fun) and res.status in (0, 1) and res.fun <= J0 + 1e-9
        if not ok:
            return None, np.inf, int(res.nit), f"L-BFGS-B status {res.status}: {res.message}"
        return np.asarray(res.x, float), float(res.fun), int(res.nit), None

    def _obstacle_terms(self, y: np.ndarray, pb: _Problem) -> np.ndarray:
        """``J_obs`` per step and object, shape (N, M), at lateral positions ``y``."""
        pp = self.config.potentials
        B = pb.x_term + (y[:, None] - pb.y_obs) ** 2 / (2.0 * pb.sig_y)
        return pp.A_obs * np.exp(-(B**pp.c))

    def _in_conflict(self, u: np.ndarray, pb: _Problem) -> bool:
        """Whether the solution still runs into an object's potential (worth other starts)."""
        if not pb.y_obs.shape[1]:
            return False
        return bool(self._obstacle_terms(pb.y_free + _apply_G(u, pb.v, pb.h), pb).max() > self.config.conflict_level)

    def _reference_input(self, pb: _Problem, y_target: np.ndarray) -> np.ndarray:
        """Smoothed least-squares yaw-rate sequence that makes the model follow ``y_target``."""
        D = np.eye(len(y_target)) - np.eye(len(y_target), k=-1)
        lhs = pb.G.T @ pb.G + 1e-2 * self.config.n_traj * D.T @ D
        return np.linalg.solve(lhs, pb.G.T @ (y_target - pb.y_free))

    def _alternative_guesses(self, pb: _Problem, have_warm: bool) -> list[np.ndarray]:
        """Other starts: the reference's own input and a pass on either side of the closest conflict."""
        guesses = [self._reference_input(pb, pb.y_ref)] if have_warm else []
        if not pb.y_obs.shape[1]:
            return guesses
        J = self._obstacle_terms(pb.y_ref, pb)
        k, j = np.unravel_index(np.argmax(J), J.shape)
        if J[k, j] <= self.config.conflict_level:
            return guesses
        near = pb.x_term[:, j] < 1.0  # steps where the object is alongside
        clearance = np.sqrt(pb.sig_y[:, j]) + 0.75  # config-space half-width + margin
        for side in (1.0, -1.0):
            y_target = np.where(near, pb.y_obs[:, j] + side * clearance, pb.y_ref)
            guesses.append(self._reference_input(pb, y_target))
        return guesses

    def _sample(self, obs: Mapping[str, np.ndarray], u: np.ndarray, y0: float, chi0: float) -> Trajectory:
        """The optimized trajectory sampled at ``Ts`` (exact integration of the piecewise-constant input)."""
        cfg = self.config
        m, Ts = cfg.substeps, cfg.Ts
        u_s = np.repeat(u, m)  # input at each output interval
        v = float(obs["ego"][6])
        n = len(u_s)
        chi = np.concatenate([[chi0], chi0 + Ts * np.cumsum(u_s)])
        y = np.concatenate([[y0], y0 + np.cumsum(v * Ts * chi[:-1] + 0.5 * v * Ts**2 * u_s)])
        t = np.arange(n + 1) * Ts
        x = float(obs["ego"][0]) + v * t
        psi_dot = np.append(u_s, u_s[-1])
        return Trajectory(t=t, x=x, y=y, psi=chi, psi_dot=psi_dot, source="apf")

    def _fallback(self, obs: Mapping[str, np.ndarray]) -> Trajectory:
        """The quintic reference itself, sampled at ``Ts`` over the horizon."""
        cfg = self.config
        v = float(obs["ego"][6])
        horizon = cfg.n_traj * cfg.step_s
        if not self._warning:
            return quintic_lane_change(float(obs["ego"][0]), self._lane_y, self._lane_y, v, 1.0, cfg.Ts, horizon_s=horizon)
        T = self._duration_for(self._target_y - self._lc_start_y)
        elapsed = float(obs["v2x"][2]) - self._lc_start_offset_s
        return quintic_lane_change(
            float(obs["ego"][0]), self._lc_start_y, self._target_y, v, T, cfg.Ts, horizon_s=horizon, t_start_s=-elapsed
        )

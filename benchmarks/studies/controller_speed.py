"""Time per ``control()`` call of every tracker, side by side, and the offline table build.

``python -m benchmarks.studies.controller_speed [--steps N] [--online-steps M]`` prints a markdown
table: median, 99th percentile and max microseconds per call on the states of a closed-loop quintic lane
change (nonlinear plant, mu = 1.0), ``nominal-mpc`` (the OSQP QP, warm-started along the sequence) with its
ADMM iterations, fallbacks and targets (median <= 2 ms, p99 <= 10 ms), ``online`` (the dense interior-point solver of
:mod:`controllers.rmpc`, the default) also with cvxpy + Clarabel (DPP, built once) and against re-building its cvxpy
problem at every step, the IPM's iterations and Clarabel-fallback rate, and the table
build time without cache, and the online targets (median <= 5 ms and
>= 18x faster than the DPP peer, both measured in this run). ``offline (speed cell ...)`` is
the table robust over the speed cell of the env's speed (:mod:`controllers.rmpc.speed_schedule`);
its build time includes the certificate on the cell's check speeds. ``--cells`` also builds the
tables of every cell of the schedule and prints each build time. Figures are wall-clock on this
machine; run it on an idle machine and read the medians.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import tempfile
import time

import numpy as np

from benchmarks.metrics import ERROR_STATE_NAMES
from benchmarks.studies.output import add_out_argument, start_output
from controllers.planning import quintic_lane_change, tracking_error
from controllers.rmpc import TRACKER_NAMES, KothareProblem, TrackerDesign, make_tracker
from controllers.rmpc.speed_schedule import SPEED_GRID_MPS, speed_cell
from controllers.rmpc.trackers import OnlineTracker
from rmpc_env.config import default_config
from rmpc_env.model import VehicleParams
from rmpc_env.plant import SingleTrackPlant
from rmpc_env.spec import Ego

_CONFIG = default_config()
TS: float = 1.0 / _CONFIG["policy_frequency"]
"""Control period (s): the env's default policy period."""
SPEED: float = _CONFIG["speed"]
"""Ego speed (m/s): the env's default."""
LANE_WIDTH: float = _CONFIG["lane_width"]
"""Lateral offset of the lane change (m)."""
_N_ERRORS = len(ERROR_STATE_NAMES)
ONLINE_TARGET_MS: float = 5.0
"""Target median of the online tracker's step (ms)."""
ONLINE_TARGET_RATIO: float = 18.0
"""Target ratio of the cvxpy + Clarabel (DPP) peer's median to the online tracker's, same run."""
NOMINAL_MPC_TARGET_MS: tuple[float, float] = (2.0, 10.0)
"""Targets of the nominal MPC's step (ms): median and 99th percentile."""


def recorded_states(steps: int) -> np.ndarray:
    """Augmented error states of an ``offline``-tracked lane change on the nonlinear plant.

    :return: shape (steps, 6): ``e_y, de_y, e_psi, de_psi`` (m, m/s, rad, rad/s), the
        steering angle ``delta`` (rad) and the reference yaw rate ``psi_dot_ref`` (rad/s)
    """
    tracker = make_tracker("offline")
    traj = quintic_lane_change(0.0, 0.0, LANE_WIDTH, SPEED, 4.0, TS, horizon_s=8.0, t_start_s=0.5)
    plant = SingleTrackPlant(VehicleParams(), speed_mps=SPEED, road_mu=1.0)
    plant.reset()
    states = []
    for _ in range(steps):
        s = plant.state  # the first Ego.VX entries of obs["ego"]: x, y, psi, vy, r, delta
        err = tracking_error(np.r_[s, SPEED], traj)  # error states, then psi_dot_ref
        xi = np.r_[err[:_N_ERRORS], s[Ego.DELTA], err[_N_ERRORS]]
        states.append(xi)
        plant.step(tracker.control(xi) / TS, TS, mode="steering_rate")
    return np.array(states)


def time_calls(fn, inputs) -> list[float]:
    out = []
    for x in inputs:
        t0 = time.perf_counter()
        fn(x)
        out.append(time.perf_counter() - t0)
    return out


def recording(tracker, sink: list[dict] | None):
    """``tracker.control``, also appending each step's diagnostics to ``sink`` (when given)."""
    if sink is None:
        return tracker.control

    def control_and_keep(x):
        tracker.control(x)
        sink.append(dict(tracker.diagnostics))

    return control_and_keep


def print_nominal_mpc(median_ms: float, p99_ms: float, diagnostics: list[dict]) -> None:
    """Print the nominal MPC's step against :data:`NOMINAL_MPC_TARGET_MS`, its OSQP iterations and fallbacks."""
    target_median, target_p99 = NOMINAL_MPC_TARGET_MS
    iterations = [d["iterations"] for d in diagnostics]
    print(
        f"nominal-mpc target: median {median_ms:.2f} ms (target <= {target_median:g} ms: "
        f"{'met' if median_ms <= target_median else 'NOT met'}), p99 {p99_ms:.2f} ms (target <= {target_p99:g} ms: "
        f"{'met' if p99_ms <= target_p99 else 'NOT met'}); OSQP iterations per step: median "
        f"{statistics.median(iterations):.0f}, p99 {np.percentile(iterations, 99):.0f}, max {max(iterations)}; "
        f"fallback {sum(d['fallback'] for d in diagnostics)}/{len(diagnostics)} steps"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=140, help="closed-loop states per tracker (default 140)")
    parser.add_argument("--online-steps", type=int, default=40, help="states timed for online (default 40)")
    parser.add_argument("--cells", action="store_true", help="also time the table build of every speed cell")
    add_out_argument(parser)
    args = parser.parse_args(argv)
    output = start_output(args.out, "controller_speed", argv, markdown=True)
    cell = speed_cell(SPEED)
    states = recorded_states(args.steps)
    # online: states during the manoeuvre (at exactly 0 the LMI problem is degenerate)
    moving = states[np.linalg.norm(states, axis=1) > 1e-3][: args.online_steps]
    rows = []
    online_diagnostics = []
    online_screened: list[tuple[str, ...]] = []  # the conditions each online solve left out
    online_retries = [0]
    mpc_diagnostics: list[dict] = []
    for name in TRACKER_NAMES:
        tracker = make_tracker(name)
        xs = moving if name == "online" else states
        if name == "offline-no-am":
            xs = xs[:, :4]
        for x in xs[:5]:  # warm-up
            tracker.control(x)
        tracker.reset()
        if name == "online":
            assert isinstance(tracker, OnlineTracker)

            def control_and_record(x, tracker=tracker):
                tracker.control(x)
                online_diagnostics.append(dict(tracker.diagnostics))
                online_screened.append(tracker.last_solution.screened_out)

            retries = tracker.problem.screen_retries
            rows.append((name, time_calls(control_and_record, xs)))
            online_retries[0] = tracker.problem.screen_retries - retries
        else:
            rows.append((name, time_calls(recording(tracker, mpc_diagnostics if name == "nominal-mpc" else None), xs)))
    scheduled = make_tracker("offline", speed_cell_mps=cell)
    for x in states[:5]:
        scheduled.control(x)
    rows.append((f"offline (speed cell {cell[0]:g}-{cell[1]:g} m/s)", time_calls(scheduled.control, states)))
    clarabel = make_tracker("online", online_solver="CLARABEL")
    for x in moving[:3]:
        clarabel.control(x)
    rows.append(("online (cvxpy + Clarabel, DPP)", time_calls(clarabel.control, moving)))

    # online, re-building the cvxpy problem at every step (what DPP avoids)
    design = TrackerDesign()
    Qw, Rw = design.weights(True)
    u_max, x_max = design.bounds(True)
    vertices = design.vertices(True)

    def rebuild_and_solve(x):
        KothareProblem(vertices, Qw, Rw, u_max, x_max).solve(x)

    rows.append(("online (rebuild each step)", time_calls(rebuild_and_solve, moving)))

    build_times = {}
    for augmented in (True, False):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            TrackerDesign(cache_dir=tmp).table(augmented)
            build_times["augmented (6 states)" if augmented else "tracking (4 states)"] = time.perf_counter() - t0
    cells = list(itertools.pairwise(SPEED_GRID_MPS)) if args.cells else [cell]
    for lo, hi in cells:
        for augmented in (True, False):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                TrackerDesign(speed_mps=lo, speed_cell_mps=(lo, hi), cache_dir=tmp).table(augmented)
                label = "augmented (6 states)" if augmented else "tracking (4 states)"
                build_times[f"{label}, speed cell {lo:g}-{hi:g} m/s"] = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        TrackerDesign(cache_dir=tmp).table(True)
        t0 = time.perf_counter()
        TrackerDesign(cache_dir=tmp).table(True)
        cached = time.perf_counter() - t0

    print("| tracker | calls | median (us) | p99 (us) | max (us) |")
    print("| --- | ---: | ---: | ---: | ---: |")
    medians, p99s = {}, {}
    for name, ts in rows:
        medians[name] = statistics.median(ts)
        p99s[name] = float(np.percentile(ts, 99))
        print(f"| {name} | {len(ts)} | {1e6 * medians[name]:.1f} | {1e6 * p99s[name]:.1f} | {1e6 * max(ts):.1f} |")
    ratio = medians["online (rebuild each step)"] / medians["online"]
    print()
    print(f"online vs rebuild: {ratio:.2f}x faster (median)")
    dpp_ratio = medians["online (cvxpy + Clarabel, DPP)"] / medians["online"]
    print(f"online vs cvxpy + Clarabel (DPP): {dpp_ratio:.2f}x faster")
    online_ms = 1e3 * medians["online"]
    print(
        f"online target: median {online_ms:.2f} ms (target <= {ONLINE_TARGET_MS:g} ms: "
        f"{'met' if online_ms <= ONLINE_TARGET_MS else 'NOT met'}), {dpp_ratio:.2f}x the DPP peer "
        f"(target >= {ONLINE_TARGET_RATIO:g}x: {'met' if dpp_ratio >= ONLINE_TARGET_RATIO else 'NOT met'})"
    )
    print_nominal_mpc(1e3 * medians["nominal-mpc"], 1e3 * p99s["nominal-mpc"], mpc_diagnostics)
    iterations = [d["iterations"] for d in online_diagnostics if d["solver"] == "IPM"]
    fallbacks = sum(d["solver_fallback"] is not None for d in online_diagnostics)
    failed = sum(d["fallback"] for d in online_diagnostics)
    print(
        f"online IPM iterations per step: median {statistics.median(iterations):.0f}, max {max(iterations)}; "
        f"Clarabel fallback {fallbacks}/{len(online_diagnostics)} steps; last-gain fallback {failed}"
    )
    screened = sum(bool(out) for out in online_screened)
    print(
        f"online screening: {screened}/{len(online_screened)} steps solved without the slack LMI blocks "
        f"(each certified in full), {online_retries[0]} re-solved with every block"
    )
    for label, t in build_times.items():
        print(f"offline table build, {label}, {design.table_size} ellipsoids: {t:.2f} s")
    if len(build_times) > 2:
        cell_times = [t for label, t in build_times.items() if "speed cell" in label]
        print(f"speed-cell table builds: median {statistics.median(cell_times):.2f} s, max {max(cell_times):.2f} s")
    print(f"offline table load from cache (with re-verification): {1e3 * cached:.1f} ms")
    output.finish()


if __name__ == "__main__":
    main()

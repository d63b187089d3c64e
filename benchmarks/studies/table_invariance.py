"""How far outside its model the offline table still holds: a constant, non-decaying ``psi_dot_ref``.

The table is designed on the augmented model where ``psi_dot_ref`` decays (``lambda`` =
``TrackerDesign.yaw_ref_decay`` < 1); in the closed loop a curve holds it constant.
``python -m benchmarks.studies.table_invariance [--trajectories N] [--steps S] [--cornering C]``
runs :func:`controllers.rmpc.invariance.lpv_monte_carlo` on the LPV model with
``lambda = 1`` (``psi_dot_ref`` held), a random vertex mixture at every step, from random
starts in the outermost ellipsoid with ``psi_dot_ref = r``, for ``r`` on a grid, and prints
per ``r`` the trajectories that escaped the outermost ellipsoid or violated a bound, then the
largest ``|r|`` of the grid up to which every trajectory held (both signs). First it runs the
same Monte Carlo on the design's own model (``lambda`` < 1, starts anywhere in the table).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.studies.output import add_out_argument, start_output
from controllers.rmpc import TrackerDesign
from controllers.rmpc.invariance import lpv_monte_carlo, starts_inside, starts_with_yaw_rate
from controllers.rmpc.trackers import TABLE_CORNERING
from rmpc_env.model import polytope


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=1000, help="trajectories per level (default 1000)")
    parser.add_argument("--steps", type=int, default=300, help="steps per trajectory (default 300 = 15 s)")
    parser.add_argument("--step", type=float, default=0.025, help="grid step of |psi_dot_ref| in rad/s (default 0.025)")
    parser.add_argument(
        "--cornering",
        type=float,
        default=None,
        help=f"a curve table (table_design='curve') with this table_cornering in rad/s per m ({TABLE_CORNERING}: "
        "the curve ladder's first; 0: the paper's); default: the default table (table_design='visited')",
    )
    parser.add_argument("--seed", type=int, default=0)
    add_out_argument(parser)
    args = parser.parse_args(argv)
    output = start_output(args.out, "table_invariance", argv, markdown=True)
    design = TrackerDesign() if args.cornering is None else TrackerDesign(table_design="curve", table_cornering=args.cornering)
    table = design.table(True)
    _u_max, x_max = design.bounds(True)
    rng = np.random.default_rng(args.seed)
    shape = (
        f"table_cornering {design.table_cornering} rad/s per m"
        if design.table_design == "curve"
        else "visited-state direction"
    )
    print(f"{shape}, {table.size} ellipsoids, lambda = {design.yaw_ref_decay}")

    t0 = time.perf_counter()
    X0 = starts_inside(rng, table.P[0], args.trajectories)
    own = lpv_monte_carlo(table, design.vertices(True), x_max, X0, args.steps, rng)
    print(
        f"design model (lambda {design.yaw_ref_decay}): {own.trajectories} trajectories x {own.steps} steps: "
        f"{own.escapes} escapes, {own.input_violations} input / {own.state_violations} state violations "
        f"({time.perf_counter() - t0:.1f} s)"
    )

    held = polytope(design.params, design.speed_mps, design.Ts, design.kappa, augmented=True, yaw_ref_decay=1.0)
    print()
    print("| psi_dot_ref [rad/s] | escapes | input violations | state violations |")
    print("| ---: | ---: | ---: | ---: |")
    limit = {1.0: 0.0, -1.0: 0.0}
    for sign in (1.0, -1.0):
        level = args.step
        while True:
            r = sign * level
            try:
                X0 = starts_with_yaw_rate(rng, table.P[0], args.trajectories, r)
            except ValueError:
                print(f"| {r:+.3f} | (outside the table) | | |")
                break
            res = lpv_monte_carlo(table, held, x_max, X0, args.steps, rng)
            print(f"| {r:+.3f} | {res.escapes} | {res.input_violations} | {res.state_violations} |")
            if not res.holds:
                break
            limit[sign] = level
            level = round(level + args.step, 10)
    print()
    print(
        f"constant psi_dot_ref (lambda = 1): every trajectory held up to |psi_dot_ref| = {min(limit.values()):.3f} rad/s "
        f"(+: {limit[1.0]:.3f}, -: {limit[-1.0]:.3f}; grid step {args.step})"
    )
    output.finish()


if __name__ == "__main__":
    main()

"""How the leak ``lambda`` of ``psi_dot_ref(k+1) = lambda psi_dot_ref(k)`` was chosen: a measured table.

For each ``lambda`` prints, as a markdown table:

- ``gamma`` at the reference state ``x = (0.3, 0, 0, 0, 0, 0.1)`` (online problem, IPM) with the
  design's weights ``Qw = diag(1, 0.1, 1, 0.1, 0, 0)`` and with the positive-definite
  ``diag(1, 0.1, 1, 0.1, 0.01, 0.01)``, and the feed-forward gain ``K_psi = K[0, 5]`` on
  ``psi_dot_ref`` there (default weights);
- the smallest certificate margin of the augmented offline table (and its condition);
- the tracking error of the ``offline`` policy with that ``lambda`` on a small benchmark
  (scenarios ``normal, aggressive, unexpected`` x mu ``1.0, 0.3`` x seeds ``0, 1``,
  ``randomize_scenario`` like the benchmark): mean of the episodes' RMS ``e_y`` and the
  largest ``max |e_y|``, and the number of successful episodes.

Run: ``python -m benchmarks.studies.lambda_study [--lambdas 0.9 0.95 0.99 0.999] [--seeds 0 1]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from benchmarks.studies.output import add_out_argument, start_output

X_REF = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.1])
PD_WEIGHTS = (1.0, 0.1, 1.0, 0.1, 0.01, 0.01)
SCENARIOS = ("normal", "aggressive", "unexpected")
MUS = (1.0, 0.3)


def design_row(lam: float) -> dict[str, Any]:
    """gamma (default and PD weights), K_psi and the table's smallest margin for ``lambda``."""
    from controllers.rmpc.certificate import worst_by_condition
    from controllers.rmpc.lmi import KothareProblem
    from controllers.rmpc.trackers import TrackerDesign

    row: dict[str, Any] = {"lambda": lam}
    for label, weights in (("default", None), ("pd", PD_WEIGHTS)):
        design = TrackerDesign(yaw_ref_decay=lam, state_weights=weights)
        Qw, Rw = design.weights(True)
        u_max, x_max = design.bounds(True)
        sol = KothareProblem(design.vertices(True), Qw, Rw, u_max, x_max, solver="IPM").solve(X_REF)
        row[f"gamma_{label}"] = sol.gamma
        row[f"k_psi_{label}"] = float(sol.K[0, 5])
        row[f"margin_{label}"] = sol.worst_margin[1]
    t0 = time.perf_counter()
    table = TrackerDesign(yaw_ref_decay=lam).table(True)
    row["table_time_s"] = time.perf_counter() - t0
    worst = worst_by_condition(table.margins)
    name = min(worst, key=lambda k: worst[k][1])
    row["table_margin"] = worst[name][1]
    row["table_condition"] = worst[name][0]
    row["table_k_psi_inner"] = float(table.K[-1, 0, 5])
    return row


def tracking_row(lam: float, seeds: Sequence[int]) -> dict[str, float]:
    """RMS / max ``e_y`` of the ``offline`` policy with ``yaw_ref_decay = lam`` on the small benchmark."""
    from benchmarks.harness import EpisodeTask, run_episode

    rms, peak, ok, failed = [], [], 0, 0
    for scenario in SCENARIOS:
        for mu in MUS:
            for seed in seeds:
                task = EpisodeTask(
                    controller="offline",
                    scenario=scenario,
                    mu=mu,
                    seed=int(seed),
                    env_config={"randomize_scenario": True},
                    keep_series=False,
                    controller_options={"yaw_ref_decay": lam},
                )
                record = run_episode(task)
                if record["status"] != "ok" or not record["metrics"]:
                    failed += 1
                    continue
                m = record["metrics"]
                rms.append(float(m["rms_e_y"]))
                peak.append(float(m["max_e_y"]))
                ok += bool(m.get("success", False))
    return {
        "rms_e_y": float(np.mean(rms)) if rms else float("nan"),
        "max_e_y": float(np.max(peak)) if peak else float("nan"),
        "episodes": float(len(rms)),
        "successes": float(ok),
        "failed": float(failed),
    }


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lambdas", type=float, nargs="+", default=[0.9, 0.95, 0.99, 0.999])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--no-episodes", action="store_true", help="skip the tracking benchmark")
    add_out_argument(parser)
    args = parser.parse_args(argv)
    output = start_output(args.out, "lambda_study", argv, markdown=True)
    rows = []
    for lam in args.lambdas:
        row = design_row(lam)
        if not args.no_episodes:
            t0 = time.perf_counter()
            row.update(tracking_row(lam, args.seeds))
            row["episodes_time_s"] = time.perf_counter() - t0
        rows.append(row)
        print(f"lambda {lam}: {row}", flush=True)
    print()
    print(
        "| lambda | gamma (Qw) | gamma (PD Qw) | K_psi at x_ref | table: smallest margin (condition) "
        "| RMS e_y (m) | max e_y (m) | successes |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        track = (
            f"{r['rms_e_y']:.4f} | {r['max_e_y']:.3f} | {int(r['successes'])}/{int(r['episodes'])}"
            if "rms_e_y" in r
            else "- | - | -"
        )
        print(
            f"| {r['lambda']} | {r['gamma_default']:.4f} | {r['gamma_pd']:.4f} | {r['k_psi_default']:.4f} "
            f"| {r['table_margin']:.1e} ({r['table_condition']}) | {track} |"
        )
    print(
        f"\nx_ref = {tuple(float(v) for v in X_REF)}; episodes: {SCENARIOS} x mu {MUS} "
        f"x seeds {tuple(args.seeds)}, randomize_scenario"
    )
    output.finish()


if __name__ == "__main__":
    main()

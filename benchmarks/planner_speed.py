"""Time per replan of the APF planner: ``python -m benchmarks.planner_speed``.

Runs :class:`controllers.planner.APFPlanner` through the three scenarios (stopped obstacle;
plus a fast car in the target lane; plus a crossing pedestrian), with the road users moving
as in the env's default scenarios and the ego following the plan exactly (the planner
alone is timed, not a tracker or the plant), and prints the median, 95th percentile and
maximum wall-clock time per replan, per scenario and road adhesion. Target: median
<= 10 ms at ``N_traj = 40`` on 2 cores.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from controllers.planner import APFPlanner

TS = 0.05
SPEED = 15.0
ROAD = np.array([0.0, 4.0, 8.0, -2.0, 10.0])
TARGET_MS = 10.0


def _actors(scenario: str) -> list[tuple]:
    """(kind, length, width, visible_from_s, motion(t) -> x, y, vx, vy)."""
    actors = [(3, 4.5, 2.0, 0.0, lambda t: (100.0, 4.0, 0.0, 0.0))]
    if scenario == "aggressive":
        actors.append((1, 4.7, 1.9, 0.0, lambda t: (-30.0 + 24.0 * t, 0.0, 24.0, 0.0)))
    if scenario == "unexpected":

        def walk(t: float) -> tuple[float, float, float, float]:
            x, y0 = SPEED * 9.5, -3.5
            if t < 7.5:
                return x, y0 + 1.5 * (t - 5.5), 0.0, 1.5
            if t < 9.5:
                return x, y0 + 3.0, 0.0, 0.0
            if t < 11.5:
                return x, y0 + 3.0 - 1.5 * (t - 9.5), 0.0, -1.5
            return x, y0, 0.0, 0.0

        actors.append((2, 0.6, 0.6, 5.5, walk))
    return actors


def replan_times(
    scenario: str, road_mu: float, n_traj: int, duration_s: float = 12.0, warning_s: float = 0.75
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wall-clock times (s), CPU times of this thread (s) and L-BFGS-B iterations of every replan of one episode."""
    planner = APFPlanner(n_traj=n_traj)
    x, y, chi, r, idx = 0.0, 4.0, 0.0, 0.0, 0
    times, cpu_times, iterations = [], [], []
    for k in range(int(round(duration_s / TS))):
        t = k * TS
        rows = np.zeros((8, 8))
        visible = [a for a in _actors(scenario) if t >= a[3]]
        for i, (kind, length, width, _, motion) in enumerate(visible):
            ax, ay, vx, vy = motion(t)
            rows[i] = [1.0, ax - x, ay - y, vx, vy, length, width, kind]
        obs = {
            "ego": np.array([x, y, chi, 0.0, r, 0.0, SPEED]),
            "objects": rows,
            "road": ROAD,
            "v2x": np.array([float(t >= warning_s), 0.0, max(t - warning_s, 0.0)]),
        }
        if k == 0:
            planner.reset(obs, {"road_mu": road_mu})
        cpu0 = time.thread_time()
        tr = planner.step(obs)
        cpu = time.thread_time() - cpu0
        d = planner.diagnostics
        if d["replanned"]:
            times.append(d["time_s"])
            cpu_times.append(cpu)
            iterations.append(d["iterations"])
            idx = 1
        else:
            idx += 1
        x, y, chi, r = tr.x[idx], tr.y[idx], tr.psi[idx], tr.psi_dot[idx]
    return np.array(times), np.array(cpu_times), np.array(iterations)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-traj", type=int, default=40, help="planner horizon N_traj (default 40)")
    parser.add_argument("--repeats", type=int, default=3, help="episodes per scenario and mu (default 3)")
    args = parser.parse_args(argv)
    replan_times("normal", 1.0, args.n_traj, duration_s=1.0)  # warm-up (imports, first calls)
    print(
        f"APF planner, N_traj = {args.n_traj}, Ts = {TS} s, {args.repeats} episode(s) each; "
        "wall-clock times, and the CPU time of the planning thread (less sensitive to other load)"
    )
    print(
        f"{'scenario':<11} {'mu':>4} {'replans':>8} {'median ms':>10} {'p95 ms':>8} {'max ms':>8} {'cpu med ms':>11} {'iters med':>10}"
    )
    all_times, all_cpu = [], []
    for scenario in ("normal", "aggressive", "unexpected"):
        for mu in (1.0, 0.5, 0.3):
            runs = [replan_times(scenario, mu, args.n_traj) for _ in range(args.repeats)]
            t = np.concatenate([r[0] for r in runs]) * 1e3
            c = np.concatenate([r[1] for r in runs]) * 1e3
            i = np.concatenate([r[2] for r in runs])
            all_times.append(t)
            all_cpu.append(c)
            print(
                f"{scenario:<11} {mu:>4.1f} {len(t):>8d} {np.median(t):>10.2f} {np.percentile(t, 95):>8.2f} "
                f"{t.max():>8.2f} {np.median(c):>11.2f} {np.median(i):>10.0f}"
            )
    t, c = np.concatenate(all_times), np.concatenate(all_cpu)
    median = float(np.median(t))
    print(
        f"{'all':<11} {'':>4} {len(t):>8d} {median:>10.2f} {np.percentile(t, 95):>8.2f} {t.max():>8.2f} {np.median(c):>11.2f}"
    )
    print(
        f"median / target ({TARGET_MS:.0f} ms) = {median / TARGET_MS:.2f}  ->  {'meets' if median <= TARGET_MS else 'MISSES'} the target"
    )


if __name__ == "__main__":
    main()

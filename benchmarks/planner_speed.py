"""Time per replan of the APF planner: ``python -m benchmarks.planner_speed``.

Runs :class:`controllers.planning.APFPlanner` through the three scenarios (stopped obstacle;
plus a fast car in the target lane; plus a crossing pedestrian), with the road users moving
as in the env's default scenarios and the ego following the plan exactly (the planner
alone is timed, not a tracker or the plant), and prints the median, 95th percentile and
maximum wall-clock time per replan, per scenario and road adhesion. Target: median
<= 10 ms at ``N_traj = 40`` on 2 cores.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from controllers.planning import APFPlanner
from rmpc_env.config import default_config
from rmpc_env.spec import OBJECT_FEATURES, ROAD_MUS, SCENARIOS, Ego, Kind

_CONFIG = default_config()
TS: float = 1.0 / _CONFIG["policy_frequency"]
"""Control period (s): the env's default policy period."""
SPEED: float = _CONFIG["speed"]
"""Ego speed (m/s): the env's default."""
LANE_WIDTH: float = _CONFIG["lane_width"]
EGO_Y: float = _CONFIG["ego_lane"] * LANE_WIDTH
TARGET_Y: float = _CONFIG["target_lane"] * LANE_WIDTH
"""Centre y of the ego lane and of the V2X target lane (m)."""
ROAD = np.array(
    [*(i * LANE_WIDTH for i in range(_CONFIG["lanes_count"])), -0.5 * LANE_WIDTH, (_CONFIG["lanes_count"] - 0.5) * LANE_WIDTH]
)
"""``obs["road"]`` of the env's default road: lane-centre y, then the road edges y_min, y_max (m)."""
N_OBJECTS: int = _CONFIG["observation_objects"]
TARGET_MS = 10.0

Motion = Callable[[float], tuple[float, float, float, float]]
"""Time (s) -> ``x, y`` (m), ``vx, vy`` (m/s) of a road user."""


def _actors(scenario: str) -> list[tuple[Kind, float, float, float, Motion]]:
    """``(kind, length, width, visible_from_s, motion)`` of each road user (m, s)."""
    actors: list[tuple[Kind, float, float, float, Motion]] = [
        (Kind.OBSTACLE, 4.5, 2.0, 0.0, lambda t: (100.0, EGO_Y, 0.0, 0.0))
    ]
    if scenario == "aggressive":
        actors.append((Kind.VEHICLE, 4.7, 1.9, 0.0, lambda t: (-30.0 + 24.0 * t, TARGET_Y, 24.0, 0.0)))
    if scenario == "unexpected":

        def walk(t: float) -> tuple[float, float, float, float]:
            x, y0 = SPEED * 9.5, ROAD[-2] - 1.5  # 1.5 m outside the road edge
            if t < 7.5:
                return x, y0 + 1.5 * (t - 5.5), 0.0, 1.5
            if t < 9.5:
                return x, y0 + 3.0, 0.0, 0.0
            if t < 11.5:
                return x, y0 + 3.0 - 1.5 * (t - 9.5), 0.0, -1.5
            return x, y0, 0.0, 0.0

        actors.append((Kind.PEDESTRIAN, 0.6, 0.6, 5.5, walk))
    return actors


def replan_times(
    scenario: str, road_mu: float, n_traj: int, duration_s: float = 12.0, warning_s: float = 0.75
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wall-clock times (s), CPU times of this thread (s) and L-BFGS-B iterations of every
    replan of one episode, each of shape (replans,)."""
    planner = APFPlanner(n_traj=n_traj)
    x, y, chi, r, idx = 0.0, EGO_Y, 0.0, 0.0, 0
    times, cpu_times, iterations = [], [], []
    for k in range(round(duration_s / TS)):
        t = k * TS
        rows = np.zeros((N_OBJECTS, len(OBJECT_FEATURES)))
        visible = [a for a in _actors(scenario) if t >= a[3]]
        for i, (kind, length, width, _, motion) in enumerate(visible):
            ax, ay, vx, vy = motion(t)
            rows[i] = [1.0, ax - x, ay - y, vx, vy, length, width, kind]
        ego = np.zeros(len(Ego))
        ego[[Ego.X, Ego.Y, Ego.PSI, Ego.R, Ego.VX]] = x, y, chi, r, SPEED
        obs = {
            "ego": ego,
            "objects": rows,
            "road": ROAD,
            "v2x": np.array([float(t >= warning_s), TARGET_Y, max(t - warning_s, 0.0), road_mu]),
        }
        if k == 0:
            planner.reset(obs)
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
        f"{'scenario':<11} {'mu':>4} {'replans':>8} {'median ms':>10} {'p95 ms':>8} {'max ms':>8} "
        f"{'cpu med ms':>11} {'iters med':>10}"
    )
    all_times, all_cpu = [], []
    for scenario in SCENARIOS:
        for mu in ROAD_MUS:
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
    verdict = "meets" if median <= TARGET_MS else "MISSES"
    print(f"median / target ({TARGET_MS:.0f} ms) = {median / TARGET_MS:.2f}  ->  {verdict} the target")


if __name__ == "__main__":
    main()

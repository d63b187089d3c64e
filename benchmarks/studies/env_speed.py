"""Environment speed: RmpcLaneChange-v0 per scenario against highway-env's ``highway-fast-v0``.

``python -m benchmarks.studies.env_speed [--steps 3000] [--highway-steps 300] [--repeats 5]``

Random actions, no rendering, one process. Every figure is the median over
``--repeats`` timed runs (after one warm-up run) of ``steps / wall time``, resets
included; the seeded random actions are drawn before the timed loop (gymnasium's
``Box.sample`` is not the env's time). Both envs are measured in the same run, so the
ratio is fair on a shared machine. Targets: >= 1000 steps/s and >= 100x ``highway-fast-v0``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence

import gymnasium as gym

from benchmarks.studies.output import add_out_argument, start_output
from rmpc_env.spec import ENV_ID, SCENARIOS

HIGHWAY_ID = "highway-fast-v0"
"""The highway-env reference env."""
TARGET_STEPS_PER_S = 1000.0
TARGET_RATIO = 100.0


def steps_per_s(env: gym.Env, n_steps: int, seed: int = 0) -> tuple[float, float]:
    """Steps per wall-clock second and per CPU second of this process, seeded random
    actions (drawn before the timed loop), resets included."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(n_steps)]
    start, start_cpu = time.perf_counter(), time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    return n_steps / wall, n_steps / max(cpu, 1e-9)


def median_speed(env: gym.Env, n_steps: int, repeats: int) -> tuple[float, float]:
    """Medians of ``repeats`` timed runs after a warm-up: (wall, CPU) steps/s."""
    steps_per_s(env, max(n_steps // 10, 10), seed=999)
    runs = [steps_per_s(env, n_steps, seed=k) for k in range(repeats)]
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="steps per timed run of RmpcLaneChange-v0")
    parser.add_argument("--highway-steps", type=int, default=300, help="steps per timed run of highway-fast-v0")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per env (the median is reported)")
    add_out_argument(parser)
    args = parser.parse_args(argv)
    output = start_output(args.out, "env_speed", argv)
    for name in ("steps", "highway_steps", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")

    import highway_env  # noqa: F401  (registers highway-fast-v0)

    import rmpc_env  # noqa: F401

    results: dict[str, float] = {}
    cpu_results: dict[str, float] = {}
    for scenario in SCENARIOS:
        env = gym.make(ENV_ID, config={"scenario": scenario})
        results[scenario], cpu_results[scenario] = median_speed(env, args.steps, args.repeats)
        env.close()
    highway = gym.make(HIGHWAY_ID)
    results[HIGHWAY_ID], cpu_results[HIGHWAY_ID] = median_speed(highway, args.highway_steps, args.repeats)
    highway.close()

    reference, cpu_reference = results[HIGHWAY_ID], cpu_results[HIGHWAY_ID]
    print(f"median over {args.repeats} runs (random actions, no rendering, one process)")
    print(f"{'env':<34}{'steps/s':>10}{'x highway-fast':>16}{'steps/CPU-s':>14}{'x (CPU)':>10}")
    for name in (*SCENARIOS, HIGHWAY_ID):
        label = name if name == HIGHWAY_ID else f"{ENV_ID} {name}"
        print(
            f"{label:<34}{results[name]:>10.0f}{results[name] / reference:>15.1f}x"
            f"{cpu_results[name]:>14.0f}{cpu_results[name] / cpu_reference:>9.1f}x"
        )
    worst = min(results[s] for s in SCENARIOS)
    ok_speed = worst >= TARGET_STEPS_PER_S
    ok_ratio = worst / reference >= TARGET_RATIO
    print(
        f"slowest scenario {worst:.0f} steps/s: target >= {TARGET_STEPS_PER_S:.0f} steps/s "
        f"{'met' if ok_speed else 'NOT met'}; ratio {worst / reference:.1f}x, target >= {TARGET_RATIO:.0f}x "
        f"{'met' if ok_ratio else 'NOT met'}"
    )
    output.finish(results)
    return results


if __name__ == "__main__":
    main()

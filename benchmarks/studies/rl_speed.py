"""Training throughput of the PPO baseline: env steps per second for 1 and 2 envs.

``python -m benchmarks.studies.rl_speed [--steps 8192] [--repeats 3] [--n-envs 1 2]``

Each measurement is one ``PPO.learn`` call of ``--steps`` env steps (rollouts and
gradient updates, the same settings as ``rmpc-train-rl``, no evaluation or
checkpoints), after a short warm-up; the script prints the median over ``--repeats``
and its ratio to the 500 steps/s target. It also prints the raw env speed (random
actions, one env, no learning) for reference. The machine may be shared: the figures
are medians, not guarantees.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence

import numpy as np

from benchmarks.studies.output import add_out_argument, start_output
from rmpc_env._optional import require

TARGET_STEPS_PER_S = 500.0


def env_steps_per_s(n_steps: int, seed: int = 0) -> float:
    """Raw speed of one wrapped training env with random actions (steps/s)."""
    from benchmarks.studies.env_speed import steps_per_s
    from controllers.rl import make_env

    env = make_env(seed)()
    try:
        return steps_per_s(env, n_steps, seed=seed)[0]
    finally:
        env.close()


def training_steps_per_s(n_envs: int, n_steps_total: int, repeats: int, seed: int = 0) -> list[float]:
    """PPO training throughput with ``n_envs`` envs, one figure per repeat (steps/s)."""
    require("torch", "rl", "the PPO training throughput (benchmarks.studies.rl_speed)")
    require("stable_baselines3", "rl", "the PPO training throughput (benchmarks.studies.rl_speed)")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    from controllers.rl import make_env

    torch.set_num_threads(1)
    factories = [make_env(seed + 1000 * rank) for rank in range(n_envs)]
    venv = SubprocVecEnv(factories) if n_envs > 1 else DummyVecEnv(factories)
    venv.seed(seed)
    normalized = VecNormalize(venv, gamma=0.99)
    n_steps = 1024 if n_steps_total >= 1024 * n_envs else max(64, n_steps_total // n_envs)
    model = PPO(
        "MlpPolicy",
        normalized,
        n_steps=n_steps,
        batch_size=256,
        n_epochs=10,
        policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}},
        seed=seed,
        device="cpu",
    )
    model.learn(total_timesteps=n_steps * n_envs)  # warm-up: start-up, first rollout, first update
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        before = model.num_timesteps
        model.learn(total_timesteps=n_steps_total, reset_num_timesteps=False)
        rates.append((model.num_timesteps - before) / (time.perf_counter() - start))
    normalized.close()
    return rates


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.studies.rl_speed", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=8192, help="env steps per measurement (default %(default)s)")
    parser.add_argument("--repeats", type=int, default=3, help="measurements per setting (default %(default)s)")
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 2], help="env counts to measure (default 1 2)")
    add_out_argument(parser)
    args = parser.parse_args(argv)
    output = start_output(args.out, "rl_speed", argv)
    if args.steps < 64 or args.repeats < 1 or min(args.n_envs) < 1:
        parser.error("--steps must be >= 64, --repeats >= 1 and every --n-envs >= 1")

    raw = [env_steps_per_s(2000, seed=i) for i in range(args.repeats)]
    print(
        f"raw env (1 env, random actions): median {statistics.median(raw):7.0f} steps/s  "
        f"(runs: {', '.join(f'{r:.0f}' for r in raw)})"
    )
    medians = {}
    for n_envs in args.n_envs:
        rates = training_steps_per_s(n_envs, args.steps, args.repeats)
        medians[n_envs] = statistics.median(rates)
        print(
            f"PPO training, {n_envs} env(s): median {medians[n_envs]:7.0f} steps/s  "
            f"(runs: {', '.join(f'{r:.0f}' for r in rates)})  "
            f"{medians[n_envs] / TARGET_STEPS_PER_S:.2f}x the {TARGET_STEPS_PER_S:.0f} steps/s target"
        )
    if 1 in medians and len(medians) > 1:
        for n_envs, rate in medians.items():
            if n_envs != 1:
                print(f"speed-up {n_envs} envs vs 1: {rate / medians[1]:.2f}x")
    print(f"(machine: {np.__name__} {np.__version__}; {__import__('os').cpu_count()} cores, possibly shared)")
    output.finish()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

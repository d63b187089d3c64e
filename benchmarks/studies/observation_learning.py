"""Does an off-the-shelf PPO learn on the observation as it is? Physical vs normalized, no ``VecNormalize``.

``python -m benchmarks.studies.observation_learning [--steps 40000] [--episodes 20] [--seed 0] [--modes physical normalized]``

For each ``observation_mode`` the script trains ``PPO("MlpPolicy", FlattenObservation(env))``
with stable-baselines3's default hyperparameters for ``--steps`` env steps on the default
env (``normal`` scenario, ``road_mu`` 1), one env, no observation or reward normalization,
then plays ``--episodes`` deterministic episodes on other seeds and prints the success
rate (``info["is_success"]`` at the episode's end), the mean return and the training time.
It measures, it asserts nothing; the machine may be shared, so the time is indicative.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from rmpc_env.spec import ENV_ID, OBSERVATION_MODES

_EVAL_SEED_OFFSET = 10_000  # evaluation seeds start here (the training env is seeded with --seed)


def make_env(observation_mode: str, seed: int):
    """``FlattenObservation`` of the default env with ``observation_mode``, reset with ``seed``."""
    import gymnasium as gym
    from gymnasium.wrappers import FlattenObservation

    import rmpc_env  # noqa: F401  (registers the env)

    env = FlattenObservation(gym.make(ENV_ID, config={"observation_mode": observation_mode}))
    env.reset(seed=seed)
    return env


def evaluate(model: Any, observation_mode: str, episodes: int, seed: int) -> dict[str, float]:
    """Success rate and mean return of ``model`` (deterministic) over ``episodes`` seeds."""
    env = make_env(observation_mode, seed)
    successes, returns = 0, []
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            done = terminated or truncated
        successes += bool(info["is_success"])
        returns.append(total)
    env.close()
    return {"success_rate": successes / episodes, "mean_return": float(np.mean(returns))}


def run(observation_mode: str, steps: int, episodes: int, seed: int) -> dict[str, float]:
    """Train PPO for ``steps`` env steps on ``observation_mode`` and evaluate it."""
    from stable_baselines3 import PPO

    env = make_env(observation_mode, seed)
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0)
    tic = time.perf_counter()
    model.learn(total_timesteps=steps)
    train_s = time.perf_counter() - tic
    env.close()
    return {**evaluate(model, observation_mode, episodes, seed + _EVAL_SEED_OFFSET), "train_s": train_s}


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40_000, help="PPO training steps per mode (default 40000)")
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes per mode (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of PPO and of the training env (default 0)")
    parser.add_argument("--modes", nargs="+", choices=OBSERVATION_MODES, default=list(OBSERVATION_MODES))
    args = parser.parse_args(argv)
    if args.steps < 1 or args.episodes < 1:
        parser.error("--steps and --episodes must be >= 1")
    import torch

    torch.set_num_threads(1)  # a shared machine: one core per run
    print(f"PPO('MlpPolicy', FlattenObservation(env)), SB3 defaults, {args.steps} steps, seed {args.seed}, no VecNormalize")
    print(f"{'observation_mode':<18} {'success':>8} {'mean return':>12} {'train s':>8}")
    for mode in args.modes:
        result = run(mode, args.steps, args.episodes, args.seed)
        print(
            f"{mode:<18} {result['success_rate']:>8.0%} {result['mean_return']:>12.1f} {result['train_s']:>8.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()

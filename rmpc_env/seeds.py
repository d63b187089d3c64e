"""The episode seeds of the project, split once: the seeds that chose anything, and the held-out ones that report.

A seed that chose anything (a design direction, a scale, a weight, ``lambda``, an RL recipe or the
training seed to ship) is listed in :data:`DESIGN_SEED_USES` and is never used to report a result;
the benchmark's reported runs (:data:`DEFAULT_SEEDS`, :data:`STRESS_SEEDS`, :data:`CLAIMS_SEEDS`) use seeds
disjoint from them (``tests/test_designs.py`` fails if they intersect). A seed of ``env.reset(seed=...)``
draws the scenario, the traffic and the plant's stiffness.
"""

from __future__ import annotations

__all__ = [
    "CLAIMS_SEEDS",
    "DEFAULT_SEEDS",
    "DESIGN_SEEDS",
    "DESIGN_SEED_USES",
    "RL_SEEDS",
    "SENSORS_SEEDS",
    "STRESS_SEEDS",
    "held_out",
]

DESIGN_SEED_USES: dict[str, tuple[int, ...]] = {
    "the offline tables' visited-state directions (benchmarks.studies.visited_directions)": tuple(range(10, 16)),
    "the visited-state scale f, the yaw-rate-error weight and the table designs compared on the earlier default "
    "run and stress sweep": tuple(range(0, 10)),
    "lambda = 0.99 (benchmarks.studies.lambda_study)": (0, 1),
    "the RL recipe: training sub-envs (seed + index, seeds 0-2, up to 8 sub-envs)": tuple(range(0, 11)),
    "the RL recipe and the shipped training seed (the median one): evaluations during training (seed + 10 000 000) "
    "and after it (seed + 20 000 000 + episode, 50 episodes per cell)": (
        *range(10_000_000, 10_000_003),
        *range(20_000_000, 20_000_052),
    ),
    "the training seed of an earlier shipped RL model, chosen on an earlier RL benchmark run": tuple(range(100, 150)),
    "the RL recipe's road-edge and friction-use terms, chosen on the failures of the 1e6-step recipe without them on an RL "
    "benchmark run": tuple(range(5000, 5050)),
    "the RL recipe's 1.5 m clearance margin, chosen on the clearance misses of the recipe with a 1 m margin on an RL "
    "benchmark run, and the safety filter's ellipsoid level (benchmarks.studies.filter_level)": tuple(range(6000, 6050)),
}
"""What each group of design seeds chose, and its seeds."""

DESIGN_SEEDS: frozenset[int] = frozenset(seed for seeds in DESIGN_SEED_USES.values() for seed in seeds)
"""Every seed that chose anything: never used to report a result."""

CLAIMS_SEEDS: tuple[int, ...] = tuple(range(1000, 1020))
"""The claims run (``rmpc-bench run --preset claims``): 20 held-out seeds per (scenario, mu) cell."""

STRESS_SEEDS: tuple[int, ...] = tuple(range(2000, 2010))
"""The stress sweep (``rmpc-bench run --preset stress``)."""

DEFAULT_SEEDS: tuple[int, ...] = tuple(range(3000, 3005))
"""The default ``rmpc-bench run``."""


def held_out(seeds: tuple[int, ...] | list[int]) -> bool:
    """Whether none of ``seeds`` is a design seed."""
    return DESIGN_SEEDS.isdisjoint(seeds)


SENSORS_SEEDS: tuple[int, ...] = tuple(range(4000, 4003))
"""Seeds of ``rmpc-bench run --preset sensors`` (held out): the sensor-noise and latency sweep."""


RL_SEEDS: tuple[int, ...] = tuple(range(7000, 7050))
"""The RL run (``results/rl``, held out): 50 seeds per (scenario, mu) cell for every training seed's policy,
the shipped one, its safety-filtered form and the RMPCs it is compared with."""

"""rl-baselines3-zoo hyperparameters for RmpcLaneChange-v0, shipped as package data.

``python -m controllers.rl.zoo ppo`` prints the path of ``ppo.yml`` (also ``sac``), the file
``python -m rl_zoo3.train --conf-file`` reads (a YAML mapping keyed by the env id)::

    python -m rl_zoo3.train --algo ppo --env RmpcLaneChange-v0 --gym-packages rmpc_env \\
        --conf-file "$(python -m controllers.rl.zoo ppo)" -n 200000 -f runs/zoo --seed 0

The zoo writes ``runs/zoo/ppo/RmpcLaneChange-v0_1/RmpcLaneChange-v0.zip`` and the
``VecNormalize`` statistics ``.../RmpcLaneChange-v0_1/RmpcLaneChange-v0/vecnormalize.pkl``;
``rmpc-bench run --controllers zoo-ppo=<zip> --vecnormalize zoo-ppo=<pkl>`` benchmarks them.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ZOO_ALGORITHMS", "hyperparams_path"]

ZOO_ALGORITHMS: tuple[str, ...] = ("ppo", "sac")
"""The algorithms with shipped hyperparameters (``--algo`` of ``rl_zoo3.train``)."""


def hyperparams_path(algo: str) -> Path:
    """The shipped hyperparameter file of ``algo`` (one of :data:`ZOO_ALGORITHMS`).

    :raises ValueError: another algorithm
    """
    if algo not in ZOO_ALGORITHMS:
        raise ValueError(f"no shipped zoo hyperparameters for {algo!r}; available: {', '.join(ZOO_ALGORITHMS)}")
    return Path(__file__).resolve().parent / f"{algo}.yml"

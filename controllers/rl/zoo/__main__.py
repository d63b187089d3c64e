"""``python -m controllers.rl.zoo ALGO``: print the path of the shipped zoo hyperparameters of ALGO."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from controllers.rl.zoo import ZOO_ALGORITHMS, hyperparams_path


def main(argv: Sequence[str] | None = None) -> int:
    """Print the ``--conf-file`` path for ``rl_zoo3.train``; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m controllers.rl.zoo",
        description="Print the path of the rl-baselines3-zoo hyperparameters shipped for RmpcLaneChange-v0 "
        "(the --conf-file of python -m rl_zoo3.train).",
    )
    parser.add_argument("algo", choices=ZOO_ALGORITHMS, help=f"the zoo's --algo ({', '.join(ZOO_ALGORITHMS)})")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    print(hyperparams_path(args.algo))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

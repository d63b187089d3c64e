"""Whether two training runs hold the same state at the same steps: SHA-256 of their checkpoints' members.

Usage: python results/rl/recipe-trials/same_run.py --steps 800000 2000000 -- LABEL=CHECKPOINT_DIR LABEL=CHECKPOINT_DIR

Prints a markdown table: per step count and member (the policy, the optimizer state and the normalization
statistics of ``rl_ppo_<steps>_steps.zip``), the first 16 hex digits of each run's SHA-256 and whether they are equal.
"""

from __future__ import annotations

import argparse
import hashlib
import zipfile
from pathlib import Path

MEMBERS = ("policy.pth", "policy.optimizer.pth", "rmpc_rl.json")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, nargs="+", required=True, help="checkpoint step counts")
    parser.add_argument("runs", nargs="+", help="LABEL=DIR of each run's checkpoints/ folder")
    args = parser.parse_args()
    runs = dict(run.split("=", 1) for run in args.runs)
    print("| steps | member | " + " | ".join(runs) + " | equal |")
    print("| --- | --- | " + " | ".join("---" for _ in runs) + " | --- |")
    for steps in args.steps:
        for member in MEMBERS:
            digests = []
            for folder in runs.values():
                with zipfile.ZipFile(Path(folder) / f"rl_ppo_{steps}_steps.zip") as archive:
                    digests.append(hashlib.sha256(archive.read(member)).hexdigest()[:16])
            cells = " | ".join(f"`{digest}`" for digest in digests)
            print(f"| {steps} | `{member}` | {cells} | {'yes' if len(set(digests)) == 1 else 'no'} |")


if __name__ == "__main__":
    main()

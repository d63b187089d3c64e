"""Which leak ``lambda`` of the ``psi_dot_ref`` state the paper design can take: ``python -m benchmarks.studies.paper_leak``.

The paper's ``lambda = 1`` makes the RMPC LMIs infeasible (an uncontrollable unit mode). For each
``lambda = 1 - 10^-k`` of :data:`~controllers.rmpc.designs.PAPER_LEAK_EXPONENTS` this builds, without the
cache, the paper design's ``offline`` table (every level certified after its solve) and ``online`` (its first
solve certified), runs ``online`` along :data:`DECAY_STATES` (a lateral error decaying from 0.3 m, with heading,
steering and ``psi_dot_ref`` errors in proportion) counting the steps whose interior-point solve failed or did
not certify (a fallback to Clarabel or to the last gain), and prints a markdown table of the outcomes; the
paper design takes the largest ``lambda`` whose table certifies with no online fallback
(:data:`~controllers.rmpc.designs.PAPER_YAW_REF_DECAY`).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from controllers.rmpc.designs import PAPER_LEAK_EXPONENTS, design_options
from controllers.rmpc.lmi import LMIError

__all__ = ["DECAY_STATES", "leak_markdown", "leak_outcomes", "main"]

DECAY_STATES: tuple[tuple[float, ...], ...] = tuple(
    (0.3 * s, 0.1 * s, 0.05 * s, 0.05 * s, 0.02 * s, 0.1 * s) for s in np.linspace(1.0, 0.05, 15)
)
"""The states ``[e_y, de_y, e_psi, de_psi, delta, psi_dot_ref]`` of the online check (m, m/s, rad, rad/s, rad, rad/s)."""


def leak_outcomes(exponents: Sequence[int] = PAPER_LEAK_EXPONENTS) -> list[dict[str, object]]:
    """For each ``k``: ``{"k", "lambda", "offline", "online"}``, each tracker's outcome ``"certified"`` or the
    status of the failed build."""
    from controllers.rmpc.trackers import make_tracker

    rows = []
    for k in exponents:
        lam = 1.0 - 10.0 ** (-k)
        row: dict[str, object] = {"k": k, "lambda": lam}
        for name in ("offline", "online"):
            options = design_options(name, "paper") | {"yaw_ref_decay": lam, "use_cache": False}
            try:
                tracker = make_tracker(name, **options)
                row[name] = "certified"
            except LMIError as error:
                row[name] = f"fails: {error.status or 'error'}"
                continue
            if name == "online":
                fallbacks = 0
                for x in DECAY_STATES:
                    tracker.control(np.asarray(x))
                    d = tracker.diagnostics
                    fallbacks += bool(d["fallback"] or d["solver_fallback"] is not None)
                row["online_fallbacks"] = f"{fallbacks} of {len(DECAY_STATES)}"
        rows.append(row)
    return rows


def leak_markdown(rows: Sequence[dict[str, object]]) -> str:
    """The outcomes as a markdown table."""
    lines = [
        "| k | lambda = 1 - 10^-k | offline table | online first solve | online steps with a fallback |",
        "| --- | --- | --- | --- | --- |",
    ]
    lines += [
        f"| {r['k']} | {r['lambda']!r} | {r['offline']} | {r['online']} | {r.get('online_fallbacks', 'n/a')} |" for r in rows
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.studies.paper_leak", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this markdown file")
    args = parser.parse_args(argv)
    text = leak_markdown(leak_outcomes())
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The shipped designs certify: both offline tables and 1000 online solves along env trajectories.

Run with ``-s`` to see the smallest margins (also ``python -m benchmarks.studies.certificate_margins``).
"""

from __future__ import annotations

import pytest

from benchmarks.studies.certificate_margins import online_margins
from controllers.rmpc.certificate import CERTIFICATE_TOL, worst_by_condition
from controllers.rmpc.trackers import TRACKER_NAMES, TrackerDesign, make_tracker


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("rmpc-cache-cert"))


@pytest.mark.parametrize("name", TRACKER_NAMES)
def test_every_shipped_design_certifies(cache_dir, name):
    """The design of each of the five trackers: its table (built with the IPM) or its first online solve."""
    tracker = make_tracker(name, cache_dir=cache_dir)
    if name in ("lqr", "nominal-mpc"):  # no LMI certificate: nominal designs (tested in their own files)
        return
    if name == "online":
        margins = tracker.last_solution.margins
        kinds = {"decrease", "state", "input", "ellipsoid"}
    else:
        table = tracker.table
        margins = table.margins
        assert margins, "a table is certified when built or loaded"
        kinds = {"decrease", "state", "input", "ellipsoid", "nesting", "interpolation"}
        if tracker.augmented and tracker.design.table_design == "visited":  # 27 of 29 pairs at 15 m/s (README)
            assert table.interpolable.sum() >= 27
        elif tracker.augmented and tracker.design.table_cornering:  # design states in a curve: 24 of 29 pairs
            assert table.interpolable.sum() >= 21
        else:  # along e_y: Wan & Kothare hold almost everywhere
            assert table.interpolable.sum() >= table.size - 2
        assert min(v for k, v in margins.items() if k.startswith("pair[")) > CERTIFICATE_TOL
    worst = worst_by_condition(margins)
    print(f"\n{name}: " + ", ".join(f"{kind} {m:.2e}" for kind, (_n, m) in worst.items()))
    assert set(worst) == kinds
    assert min(m for _n, m in worst.values()) >= 0.0  # no tolerance needed: the IPM is strictly feasible


def test_a_table_loaded_from_the_cache_is_certified_again(cache_dir):
    design = TrackerDesign(cache_dir=cache_dir)
    first = design.table(False)
    again = design.table(False)
    assert again.loaded_from_cache and again.margins == first.margins


def test_1000_online_solves_along_env_trajectories_certify():
    """The online policy on the env (normal / aggressive / unexpected, mu 1.0): every solve certifies,
    the IPM's solutions with margins >= 0, and no step falls back to the last gain."""
    res = online_margins(1000)
    print(
        f"\nonline: {res.solves} solves, {res.episodes} episodes, {res.solver_fallbacks} IPM->Clarabel, "
        f"{res.gain_fallbacks} on the last gain; " + ", ".join(f"{kind} {m:.2e} ({n})" for kind, (n, m) in res.worst.items())
    )
    assert res.solves == 1000 and res.gain_fallbacks == 0, res.failures[:3]
    assert set(res.worst) == {"decrease", "state", "input", "ellipsoid"}
    assert min(m for _n, m in res.worst.values()) >= -CERTIFICATE_TOL
    assert res.solver_fallbacks <= 10

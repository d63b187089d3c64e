"""The Wan & Kothare (2003) offline table: nesting, interpolation, look-up, disk cache."""

from __future__ import annotations

import os
import re
import warnings
import zipfile

import numpy as np
import pytest

from controllers.rmpc.lmi import LMIError
from controllers.rmpc.offline import OfflineTable, design_key, geometric_states

# Kothare et al. (1996) Example 1 (2 states, 2 vertices), see tests/test_lmi.py
VERTICES = [(np.array([[1.0, 0.1], [0.0, 1.0 - 0.1 * a]]), np.array([[0.0], [0.0787]])) for a in (0.1, 10.0)]
QW, RW, U_MAX = np.eye(2), np.array([[2e-5]]), 2.0
STATES = geometric_states([1.0, 0.0], 1.0, 0.01, 8)


@pytest.fixture(scope="module")
def table() -> OfflineTable:
    return OfflineTable.build(VERTICES, QW, RW, U_MAX, None, STATES)


def test_geometric_states():
    s = geometric_states([2.0, 0.0, 1.0], 1.0, 0.1, 3)
    np.testing.assert_allclose(s, [[2.0, 0.0, 1.0], [np.sqrt(0.1) * 2, 0.0, np.sqrt(0.1)], [0.2, 0.0, 0.1]])
    for bad in (dict(direction=[0.0, 0.0]), dict(start=0.1, stop=1.0), dict(count=1)):
        args = dict(direction=[1.0, 0.0], start=1.0, stop=0.1, count=3) | bad
        with pytest.raises(ValueError):
            geometric_states(**args)


def test_ellipsoids_are_nested_and_hold_their_design_states(table):
    assert table.size == len(STATES)
    for k in range(table.size):
        assert STATES[k] @ table.P[k] @ STATES[k] <= 1 + 1e-5
        if k:
            # E_k inside E_{k-1}  <=>  Q_{k-1} - Q_k >= 0
            assert np.linalg.eigvalsh(table.Q[k - 1] - table.Q[k]).min() >= -1e-7 * np.abs(table.Q[k - 1]).max()
    assert np.all(np.diff(table.gamma) < 0)  # smaller states, smaller cost bounds
    table.verify(VERTICES, QW, RW, U_MAX, None)  # every level's LMI blocks re-checked


def test_interpolation_condition_is_checked_per_pair_at_every_vertex(table):
    assert table.interpolable.shape == (table.size - 1,)
    assert table.interpolable.any()
    for k in range(table.size - 1):
        worst = min(
            np.linalg.eigvalsh(table.P[k] - (A + B @ table.K[k + 1]).T @ table.P[k] @ (A + B @ table.K[k + 1])).min()
            for A, B in VERTICES
        )
        assert bool(worst > 0) == bool(table.interpolable[k]) or abs(worst) < 1e-9


def test_lookup_finds_smallest_ellipsoid_and_interpolates_continuously(table):
    rng = np.random.default_rng(1)
    X = rng.normal(size=(200, 2)) * [0.5, 1.0]
    for x in X:
        res = table.lookup(x)
        v = np.array([x @ P @ x for P in table.P])  # brute force
        inside = np.flatnonzero(v <= 1.0)
        assert res.region == (inside.max() if inside.size else -1)
        assert res.outside == (inside.size == 0)
    # continuity across an ellipsoid boundary: inputs just inside / outside E_k agree
    k = 3
    d = np.array([1.0, 0.3])
    s_boundary = 1.0 / np.sqrt(d @ table.P[k] @ d)
    u_in = table.lookup(d * s_boundary * (1 - 1e-7)).u
    u_out = table.lookup(d * s_boundary * (1 + 1e-7)).u
    assert table.interpolable[k - 1] and table.interpolable[k]
    np.testing.assert_allclose(u_in, u_out, rtol=1e-4, atol=1e-9)


def test_batch_lookup_matches_single_lookup(table):
    rng = np.random.default_rng(2)
    X = rng.normal(size=(300, 2)) * [0.3, 0.5]
    U, region, _alpha, saturated = table.lookup_batch(X)
    for i, x in enumerate(X):
        res = table.lookup(x)
        assert region[i] == res.region
        np.testing.assert_allclose(U[i], res.u, rtol=1e-10, atol=1e-14)
        assert saturated[i] == res.saturated


def test_outside_the_table_saturates_and_flags_never_raises(table):
    res = table.lookup(np.array([50.0, -20.0]))
    assert res.outside and res.region == -1
    assert np.all(np.abs(res.u) <= U_MAX)
    assert res.saturated


def test_infeasible_level_names_the_level():
    with pytest.raises(LMIError, match="level 0"):
        OfflineTable.build(VERTICES, QW, RW, 1e-3, [0.01, 1e-3], geometric_states([1.0, 0.0], 1.0, 0.5, 2))


def test_design_state_outside_previous_ellipsoid_is_rejected():
    states = np.array([[0.1, 0.0], [1.0, 0.0]])  # growing: violates Step 2
    with pytest.raises(ValueError, match="outside ellipsoid 0"):
        OfflineTable.build(VERTICES, QW, RW, U_MAX, None, states)


def test_design_key_changes_with_every_parameter():
    base = dict(
        vertices=VERTICES,
        Qw=QW,
        Rw=RW,
        u_max=np.array([U_MAX]),
        x_max=np.full(2, np.inf),
        states=STATES,
        solver="CLARABEL",
        solver_options={"tol_feas": 1e-7},
    )
    key = design_key(**base)
    changes = [
        dict(vertices=[(A * 1.0001, B) for A, B in VERTICES]),
        dict(Qw=2 * QW),
        dict(Rw=2 * RW),
        dict(u_max=np.array([1.0])),
        dict(x_max=np.array([1.0, np.inf])),
        dict(states=STATES[:-1]),
        dict(solver="SCS"),
        dict(solver_options={"tol_feas": 1e-6}),
    ]
    keys = {design_key(**(base | c)) for c in changes}
    assert key not in keys and len(keys) == len(changes)


def test_cache_roundtrip_corrupt_and_stale(tmp_path):
    kwargs = dict(cache_dir=tmp_path)
    first = OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, **kwargs)
    path = OfflineTable.cache_path(first.key, tmp_path)
    assert path.exists() and not first.loaded_from_cache
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]  # atomic write left nothing behind
    with np.load(path, allow_pickle=False) as data:  # readable without pickle
        assert str(data["key"]) == first.key

    again = OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, **kwargs)
    assert again.loaded_from_cache
    np.testing.assert_array_equal(again.K, first.K)

    # corrupt file: rebuilt with a warning, then usable again
    path.write_bytes(b"not an npz file")
    with pytest.warns(UserWarning, match="rebuilding"):
        rebuilt = OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, **kwargs)
    assert not rebuilt.loaded_from_cache
    np.testing.assert_allclose(rebuilt.K, first.K, rtol=1e-6)
    assert OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, **kwargs).loaded_from_cache

    # stale file: another design's table stored under this design's path
    other = OfflineTable.build(VERTICES, 2 * QW, RW, U_MAX, None, STATES)
    other.save(path)
    with pytest.warns(UserWarning, match="stale"):
        fresh = OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, **kwargs)
    np.testing.assert_allclose(fresh.K, first.K, rtol=1e-6)

    # tampered values with the right key: fails verification, rebuilt
    tampered = OfflineTable(
        first.Q * 3.0, first.Y, first.gamma, first.states, first.interpolable, first.u_max, key=first.key, design=first.design
    )
    tampered.save(path)
    with pytest.warns(UserWarning, match="rebuilding"):
        OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, **kwargs)


def _tampered_cache(path, **changes) -> None:
    """Rewrite the cache file ``path`` with some arrays changed, its key and stored design inputs kept."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {name: np.array(data[name]) for name in data.files}
    for name, change in changes.items():
        arrays[name] = change(arrays[name])
    np.savez(path, **arrays)


@pytest.mark.parametrize(
    ("changes", "named"),
    [
        ({"u_max": lambda u: u * 1e-9}, "u_max"),
        ({"u_max": lambda u: u * 1e6}, "u_max"),
        ({name: (lambda a: a[:0]) for name in ("Q", "Y", "gamma", "states")} | {"interpolable": lambda a: a[:0]}, "levels"),
        ({name: (lambda a: a[:1]) for name in ("Q", "Y", "gamma", "states")} | {"interpolable": lambda a: a[:0]}, "levels"),
        ({"states": lambda a: a + np.eye(*a.shape)[::-1] * 1e-12}, "design states"),
        ({"design_u_max": lambda u: u * 1e-9}, "hash to"),
        ({"design_Qw": lambda q: q * 2.0}, "hash to"),
    ],
    ids=["u_max-1e-9", "u_max-1e6", "zero-levels", "one-level", "changed-state", "design-u_max", "design-weights"],
)
def test_a_cache_that_is_not_the_design_s_table_is_rebuilt_naming_what_differs(tmp_path, changes, named):
    """The same key with other contents: the table's own u_max, its levels, its states or its stored design
    inputs differ from the design it is looked up for; each is rebuilt with a warning naming it."""
    first = OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, cache_dir=tmp_path)
    path = OfflineTable.cache_path(first.key, tmp_path)
    _tampered_cache(path, **changes)
    with pytest.warns(UserWarning, match="rebuilding") as caught:
        rebuilt = OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, cache_dir=tmp_path)
    assert named in str(caught[0].message)
    assert not rebuilt.loaded_from_cache and rebuilt.size == len(STATES)
    np.testing.assert_array_equal(rebuilt.u_max, first.u_max)
    np.testing.assert_array_equal(rebuilt.K, first.K)
    assert OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, cache_dir=tmp_path).loaded_from_cache


@pytest.mark.parametrize("damage", ["truncated", "bad_crc"])
def test_truncated_or_bad_crc_cache_is_rebuilt_with_a_warning_naming_it(tmp_path, damage):
    first = OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, cache_dir=tmp_path)
    path = OfflineTable.cache_path(first.key, tmp_path)
    data = bytearray(path.read_bytes())
    if damage == "truncated":
        data = data[: len(data) // 2]
    else:  # flip a byte inside the first member's data: the zip directory is intact, the CRC is not
        with zipfile.ZipFile(path) as archive:
            info = archive.infolist()[0]
        offset = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + info.compress_size // 2
        data[offset] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match=re.escape(str(path)) + ".*rebuilding"):
        rebuilt = OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, cache_dir=tmp_path)
    np.testing.assert_allclose(rebuilt.K, first.K, rtol=1e-6)
    assert OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, cache_dir=tmp_path).loaded_from_cache


def test_cache_dir_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("RMPC_CACHE_DIR", str(tmp_path / "envcache"))
    t = OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES[:3])
    assert OfflineTable.cache_path(t.key).parent == tmp_path / "envcache"
    assert OfflineTable.cache_path(t.key).exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES[:3]).loaded_from_cache


def test_table_is_certified_level_by_level(table):
    """Every level with its design state, the nesting and Wan & Kothare's condition (strict) for
    every interpolated pair; margins >= 0 (the IPM's solutions are strictly feasible)."""
    margins = table.verify(VERTICES, QW, RW, U_MAX, None)
    assert margins == table.margins
    for k in range(table.size):
        assert {f"level[{k}].decrease[0]", f"level[{k}].decrease[1]", f"level[{k}].input[0]", f"level[{k}].ellipsoid"} <= set(
            margins
        )
        assert (f"level[{k}].nesting" in margins) == (k > 0)
    pairs = {int(name[5 : name.index("]")]) for name in margins if name.startswith("pair[")}
    assert pairs == set(np.flatnonzero(table.interpolable))
    assert min(v for k, v in margins.items() if k.startswith("pair[")) > 1e-9
    assert min(margins.values()) >= 0.0


@pytest.mark.parametrize(
    "tamper, condition",
    [
        (lambda Q, Y, g: (Q * (1 - 1e-6), Y * (1 - 1e-6), g), "ellipsoid"),  # same gains, a hair too small
        (lambda Q, Y, g: (Q, Y, g * (1 - 1e-3)), "decrease"),  # cost bounds 0.1% too small
    ],
    ids=["Q-shrunk", "gamma-low"],
)
def test_a_table_that_is_not_a_certificate_is_rejected_and_rebuilt(table, tmp_path, tamper, condition):
    Q, Y, gamma = tamper(table.Q, table.Y, table.gamma)
    bad = OfflineTable(Q, Y, gamma, table.states, table.interpolable, table.u_max, key=table.key, design=table.design)
    with pytest.raises(LMIError, match=r"level\[\d+\]\." + condition) as err:
        bad.verify(VERTICES, QW, RW, U_MAX, None)
    assert err.value.constraint.split(".")[-1].startswith(condition) and err.value.violation < -1e-9
    # the same table in the cache, under its own key: rebuilt with a warning naming the path
    path = OfflineTable.cache_path(table.key, tmp_path)
    bad.save(path)
    with pytest.warns(UserWarning, match=str(path)) as record:
        rebuilt = OfflineTable.load_or_build(VERTICES, QW, RW, U_MAX, None, STATES, cache_dir=tmp_path)
    assert condition in str(record[0].message)
    assert not rebuilt.loaded_from_cache and min(rebuilt.margins.values()) >= 0.0


def test_interpolation_flag_on_a_pair_that_fails_wan_kothare_is_rejected(table):
    vertices = [(A * 1.0, B * 3.0) for A, B in VERTICES]  # another plant: the stored flags no longer hold
    with pytest.raises(LMIError):
        table.verify(vertices, QW, RW, U_MAX, None)
    claimed = np.ones_like(table.interpolable)
    forged = OfflineTable(table.Q, table.Y, table.gamma, table.states, claimed, table.u_max, key=table.key)
    if not table.interpolable.all():
        with pytest.raises(LMIError, match="interpolation"):
            forged.verify(VERTICES, QW, RW, U_MAX, None)


def test_compiled_table_step_gives_the_bits_of_its_python_source(table):
    from controllers.rmpc.offline import _table_step

    if not hasattr(_table_step, "py_func"):
        pytest.skip("numba is off (NUMBA_DISABLE_JIT=1): nothing compiled to compare")
    rng = np.random.default_rng(3)
    for x in rng.normal(size=(100, 2)) * [0.5, 1.0]:
        u_c, u_p = np.empty(table.m), np.empty(table.m)
        args = (table._step_P, table._step_K, table._use_pair, table._step_u_max)
        out_c = _table_step(x, *args, u_c)
        out_p = _table_step.py_func(x, *args, u_p)
        assert out_c == out_p and np.array_equal(u_c, u_p)


def test_table_step_is_compiled_at_import_and_clips_every_input_once_one_saturates():
    from controllers.rmpc.offline import OfflineTable, _table_step

    if hasattr(_table_step, "py_func"):
        assert len(_table_step.signatures) == 1  # compiled at import: no control step compiles it
    # a two-input table of one level: u = K x with K = [[2, 0], [0, 1 + 5e-10]] (Y = K Q, Q = I)
    K = np.array([[[2.0, 0.0], [0.0, 1.0 + 5e-10]]])
    table = OfflineTable(np.eye(2)[None], K, np.ones(1), np.array([[0.5, 0.5]]), np.zeros(0, bool), np.ones(2))
    res = table.lookup(np.array([0.8, 1.0]))  # outside E_1: the outermost gain, saturated
    assert res.saturated and res.outside
    np.testing.assert_array_equal(res.u, [1.0, 1.0])  # the second component clipped too, as lookup_batch does
    U, _region, _alpha, saturated = table.lookup_batch(np.array([[0.8, 1.0]]))
    np.testing.assert_array_equal(U[0], res.u)
    assert saturated[0]
    x_strided = np.array([0.3, 9.0, 0.2, 9.0])[::2]  # any layout of x
    np.testing.assert_allclose(table.lookup(x_strided).u, K[0] @ [0.3, 0.2])

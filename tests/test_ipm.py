"""The dense LMI interior-point solver (controllers/sdp.py) and its use for the Kothare problem."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.rmpc import _ipm_kernels as kernels
from controllers.rmpc.ipm import LMIProgram, SDPError, SDPResult, _SparseCoefficients, solve_lmi_program
from controllers.rmpc.lmi import SCREEN_MARGIN, KothareProblem, LMIError
from controllers.rmpc.trackers import TrackerDesign

# Kothare, Balakrishnan & Morari (1996), Example 1 (as in tests/test_lmi.py)
KOTHARE_VERTICES = [(np.array([[1.0, 0.1], [0.0, 1.0 - 0.1 * alpha]]), np.array([[0.0], [0.0787]])) for alpha in (0.1, 10.0)]


def _sym(rng, n):
    a = rng.normal(size=(n, n))
    return a + a.T


def test_max_eigenvalue_of_a_fixed_matrix_is_found():
    """min t s.t. t I - A >= 0 has the optimum lambda_max(A); the dual X is the top eigenprojector."""
    A = _sym(np.random.default_rng(0), 6)
    res = solve_lmi_program(np.array([1.0]), [-A], [np.eye(6)[None]])
    lam = np.linalg.eigvalsh(A)
    assert res.objective == pytest.approx(lam[-1], rel=1e-7, abs=1e-8)
    assert np.all(res.min_eigs > 0)  # strictly feasible
    v = np.linalg.eigh(A)[1][:, -1]
    np.testing.assert_allclose(res.X[0], np.outer(v, v), atol=1e-5)


def test_two_by_two_lmi_with_analytic_optimum():
    """min a s.t. [[a, 1], [1, b]] >= 0, b <= 2: a b >= 1, so a* = 1/2 at b = 2."""
    F_a = np.array([[1.0, 0.0], [0.0, 0.0]])
    F_b = np.array([[0.0, 0.0], [0.0, 1.0]])
    coef = [np.stack([F_a, F_b]), np.stack([np.zeros((1, 1)), -np.ones((1, 1))])]
    res = solve_lmi_program(np.array([1.0, 0.0]), [np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([[2.0]])], coef)
    np.testing.assert_allclose(res.z, [0.5, 2.0], rtol=1e-6)
    assert res.gap >= 0 and res.gap < 1e-6


def test_max_eigenvalue_minimization_matches_clarabel():
    """min_{|y_k| <= 1} lambda_max(A_0 + sum y_k A_k), a textbook SDP, against cvxpy + Clarabel."""
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(1)
    n, p = 5, 3
    A = [_sym(rng, n) for _ in range(p + 1)]
    c = np.r_[1.0, np.zeros(p)]  # z = (t, y)
    blocks = [np.stack([np.eye(n)] + [-A[k + 1] for k in range(p)])]
    offsets = [-A[0]]
    for k in range(p):  # 1 - y_k >= 0 and 1 + y_k >= 0 as a diagonal 2x2 block
        F = np.zeros((p + 1, 2, 2))
        F[k + 1] = np.diag([-1.0, 1.0])
        blocks.append(F)
        offsets.append(np.eye(2))
    res = LMIProgram(c, blocks).solve(offsets)
    t, y = cp.Variable(), cp.Variable(p)
    ref = cp.Problem(cp.Minimize(t), [t * np.eye(n) - A[0] - sum(y[k] * A[k + 1] for k in range(p)) >> 0, cp.abs(y) <= 1])
    ref.solve(solver="CLARABEL")
    assert res.objective == pytest.approx(ref.value, rel=1e-6)
    assert np.linalg.eigvalsh(A[0] + sum(res.z[k + 1] * A[k + 1] for k in range(p)))[-1] <= res.z[0]
    assert np.all(np.abs(res.z[1:]) < 1)


def _lambda_max_program():
    """min lambda_max(A0 + y A1) s.t. |y| <= 1, as an LMI program in z = (t, y)."""
    rng = np.random.default_rng(2)
    A0, A1 = _sym(rng, 4), _sym(rng, 4)
    prog = LMIProgram(
        np.array([1.0, 0.0]), [np.stack([np.eye(4), -A1]), np.array([[[0.0]], [[-1.0]]]), np.array([[[0.0]], [[1.0]]])]
    )
    return prog, A0, A1


def test_warm_start_from_a_previous_solution_reaches_the_same_optimum_sooner():
    prog, A0, A1 = _lambda_max_program()
    first = prog.solve([-A0, np.array([[1.0]]), np.array([[1.0]])])
    shifted = [-(A0 + 0.01 * A1), np.array([[1.0]]), np.array([[1.0]])]
    cold = prog.solve(shifted)
    warm = prog.solve(shifted, warm=first)
    assert warm.objective == pytest.approx(cold.objective, rel=1e-6)
    assert warm.iterations < cold.iterations
    assert np.all(warm.min_eigs > 0)


def test_warm_start_far_from_the_new_optimum_still_converges():
    """Any start is valid for the infeasible-start method: a previous solution that is not
    even feasible for the new offsets only costs iterations."""
    prog, A0, A1 = _lambda_max_program()
    first = prog.solve([-A0, np.array([[1.0]]), np.array([[1.0]])])
    far = [-(10.0 * A1 - A0), np.array([[1.0]]), np.array([[1.0]])]
    assert prog.solve(far, warm=first).objective == pytest.approx(prog.solve(far).objective, rel=1e-6)


def test_warm_start_from_another_program_raises_value_error():
    prog, A0, _ = _lambda_max_program()
    first = prog.solve([-A0, np.array([[1.0]]), np.array([[1.0]])])
    other = solve_lmi_program(np.array([1.0]), [-A0], [np.eye(4)[None]])
    with pytest.raises(ValueError, match="warm must be a solution of this program"):
        prog.solve([-A0, np.array([[1.0]]), np.array([[1.0]])], warm=other)
    bad = SDPResult(
        z=first.z,
        objective=first.objective,
        gap=first.gap,
        iterations=1,
        X=[first.X[0], np.full((1, 1), np.nan), first.X[2]],
        min_eigs=first.min_eigs,
    )
    with pytest.raises(ValueError, match=r"warm\.X"):
        prog.solve([-A0, np.array([[1.0]]), np.array([[1.0]])], warm=bad)


def test_kothare_warm_start_gives_the_cold_start_gamma():
    d = TrackerDesign(use_cache=False)
    args = (d.vertices(True), *d.weights(True), *d.bounds(True))
    cold = KothareProblem(*args, solver="IPM", fallback_solver=None, warm_start=False)
    warm = KothareProblem(*args, solver="IPM", fallback_solver=None, warm_start=True)
    P0 = cold.solve(d.outermost_axis_state()).P
    for x in _states_inside(P0, 6, seed=5):
        assert warm.solve(x).gamma == pytest.approx(cold.solve(x).gamma, rel=1e-5)


def test_repeated_lmi_blocks_are_solved_once_and_verified_every_time():
    """The vehicle's steering-angle row is the same at every vertex: its four state-constraint
    blocks are one constraint. The IPM solves 15 distinct blocks; the certificate checks all 18
    properties (one per block: ``cost[j]`` is certified as ``decrease[j]``)."""
    d = TrackerDesign(use_cache=False)
    problem = KothareProblem(d.vertices(True), *d.weights(True), *d.bounds(True), solver="IPM", fallback_solver=None)
    sol = problem.solve(d.outermost_axis_state())
    solved = [problem.block_names[b] for b in problem.ipm_blocks]
    assert len(problem.block_names) == 18 and len(solved) == 15
    assert "state[0,4]" in solved and not {"state[1,4]", "state[2,4]", "state[3,4]"} & set(solved)
    assert set(sol.margins) == {name.replace("cost", "decrease") for name in problem.block_names}
    assert min(sol.margins.values()) >= 0.0  # the IPM's solution is strictly feasible
    # a vertex given twice: the same problem, the same optimum
    doubled = KOTHARE_VERTICES + KOTHARE_VERTICES[:1]
    x = np.array([0.05, 0.0])
    a = KothareProblem(doubled, np.eye(2), np.array([[2e-5]]), 2.0, [0.5, 0.5], solver="IPM", fallback_solver=None)
    b = KothareProblem(KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0, [0.5, 0.5], solver="IPM", fallback_solver=None)
    assert a.solve(x).gamma == pytest.approx(b.solve(x).gamma, rel=1e-6)
    assert len(a.ipm_blocks) == len(b.ipm_blocks) < len(a.block_names)


def test_infeasible_lmis_raise_a_clear_error():
    """z >= 1 and z <= -1 cannot both hold."""
    coef = [np.ones((1, 1, 1)), -np.ones((1, 1, 1))]
    with pytest.raises(SDPError, match="infeasible") as err:
        solve_lmi_program(np.array([1.0]), [-np.ones((1, 1)), -np.ones((1, 1))], coef)
    assert err.value.status == "infeasible"


def test_infeasible_matrix_lmi_raises():
    """[[z, 1], [1, -z]] >= 0 would need z >= 0 and -z >= 0 with z * (-z) >= 1."""
    coef = [np.array([[[1.0, 0.0], [0.0, -1.0]]])]
    with pytest.raises(SDPError, match="infeasible"):
        solve_lmi_program(np.array([0.0]), [np.array([[0.0, 1.0], [1.0, 0.0]])], coef)


@pytest.mark.parametrize(
    "c, coef, match",
    [
        (np.array([1.0, 1.0]), [np.stack([np.eye(2), np.eye(2)])], "linearly dependent"),
        (np.array([1.0]), [np.ones((2, 2, 2))], "must have shape"),
        (np.array([np.nan]), [np.ones((1, 1, 1))], "finite"),
        (np.array([1.0]), [], "at least one"),
    ],
)
def test_bad_programs_raise_value_error(c, coef, match):
    with pytest.raises(ValueError, match=match):
        LMIProgram(c, coef)


def test_wrong_offsets_raise_value_error():
    prog = LMIProgram(np.array([1.0]), [np.eye(2)[None]])
    with pytest.raises(ValueError, match="offsets must hold"):
        prog.solve([np.eye(2), np.eye(2)])
    with pytest.raises(ValueError, match="must be"):
        prog.solve([np.eye(3)])


# ------------------------------------------------------------------ Kothare problem
def test_kothare_textbook_example_ipm_matches_clarabel():
    x = np.array([0.05, 0.0])
    fast = KothareProblem(KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0, solver="IPM", fallback_solver=None)
    ref = KothareProblem(KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0)
    a, b = fast.solve(x), ref.solve(x)
    assert a.solver == "IPM" and a.fallback is None and a.iterations > 0
    # Clarabel solves with the 1e-5 back-off: strictly feasible, a little above the IPM's optimum
    assert a.gamma <= b.gamma <= a.gamma * (1 + 1e-3)
    assert a.worst_margin[1] >= 0.0 and b.worst_margin[1] >= 0.0  # both certify, without tolerance
    assert x @ a.P @ x <= 1 + 1e-9


TIGHT_CLARABEL = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "static_regularization_constant": 1e-8}


@pytest.fixture(scope="module")
def vehicle():
    d = TrackerDesign(use_cache=False)
    Qw, Rw = d.weights(True)
    u_max, x_max = d.bounds(True)
    args = (d.vertices(True), Qw, Rw, u_max, x_max)
    fast = KothareProblem(*args, solver="IPM", fallback_solver=None)
    default = KothareProblem(*args)
    # Clarabel at its default 1e-7 tolerances stops slightly outside the feasible set; with the
    # 1e-5 back-off its gammas are a little *above* the optimum: the precise reference is a tight
    # solve without back-off (which sometimes ends optimal_inaccurate; then only the default is compared)
    # the reference of the optimum: no back-off, so a certificate within its 1e-10 tolerances
    tight = KothareProblem(*args, solver_options=TIGHT_CLARABEL, backoff=0.0, verify_tol=1e-7)
    P0 = default.solve(d.outermost_axis_state()).P
    return fast, default, tight, P0


def _states_inside(P, count, seed):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(count, P.shape[0]))
    level = rng.uniform(0.05, 1.0, size=count)
    return d * np.sqrt(level / np.einsum("bi,ij,bj->b", d, P, d))[:, None]


def _compare_gamma(vehicle, count, seed):
    fast, default, tight, P0 = vehicle
    rel_tight, rel_default = [], []
    for x in _states_inside(P0, count, seed):
        a = fast.solve(x)  # no fallback: raises if the IPM fails or does not verify
        rel_default.append((a.gamma - default.solve(x).gamma) / a.gamma)
        try:
            rel_tight.append(abs(a.gamma - tight.solve(x).gamma) / a.gamma)
        except LMIError:
            pass
        for A, B in fast.vertices:  # the IPM gain is robustly contracting on its ellipsoid
            Phi = A + B @ a.K
            assert np.linalg.eigvalsh(Phi.T @ a.P @ Phi - a.P).max() < 0
    assert len(rel_tight) >= count // 2  # tight Clarabel ends optimal_inaccurate on ~1 state in 4
    assert max(rel_tight) < 1e-5, f"worst relative gamma difference to tight Clarabel {max(rel_tight):.2e}"
    # default Clarabel solves with the 1e-5 back-off (its plain solutions are slightly infeasible):
    # feasible, so never below the IPM's optimum, and above it by the back-off's loss: up to 0.8% on the
    # 15 default states, 2.3% on one of the 200 slow ones (the IPM's own accuracy is the tight check above)
    assert max(rel_default) < 1e-6 and -3e-2 < min(rel_default)


def test_vehicle_ipm_gamma_matches_clarabel(vehicle):
    """Default run: 15 random states inside the outermost ellipsoid; 200 under -m slow."""
    _compare_gamma(vehicle, 15, seed=11)


@pytest.mark.slow
def test_vehicle_ipm_gamma_matches_clarabel_200(vehicle):
    _compare_gamma(vehicle, 200, seed=12)


def test_ipm_failure_falls_back_to_clarabel_and_says_so(monkeypatch):
    problem = KothareProblem(KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0, solver="IPM", screen=True)
    x = np.array([0.05, 0.0])
    problem.solve(x)

    def broken(*args, **kwargs):
        raise SDPError("forced", status="max_iterations")

    # every program: the next solve is screened (a smaller program than problem.program), and a
    # failed screened solve is re-solved with every block before the fallback
    monkeypatch.setattr(LMIProgram, "solve", broken)
    sol = problem.solve(x)
    assert sol.solver == "CLARABEL" and "max_iterations" in sol.fallback


def test_stalled_ipm_solve_is_retried_at_another_step_fraction_and_says_so(monkeypatch):
    """A cold solve that stalls is re-solved once at IPM_RETRY_STEP_FRACTION (flag ``ipm_retry``, still
    the IPM, no Clarabel fallback); an infeasible one is not retried."""
    from controllers.rmpc.lmi import IPM_RETRY_STEP_FRACTION

    problem = KothareProblem(KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0, solver="IPM", warm_start=False)
    x = np.array([0.05, 0.0])
    clean = problem.solve(x)
    assert clean.ipm_retry is None
    original, fractions = LMIProgram.solve, []

    def stalls_at_the_default(self, offsets, **options):
        fractions.append(options.get("step_fraction"))
        if options.get("step_fraction") is None:
            raise SDPError("forced stall", status="stalled", iterations=7)
        return original(self, offsets, **options)

    monkeypatch.setattr(LMIProgram, "solve", stalls_at_the_default)
    sol = problem.solve(x)
    assert fractions == [None, IPM_RETRY_STEP_FRACTION]
    assert sol.solver == "IPM" and sol.fallback is None and "stalled" in sol.ipm_retry
    assert sol.gamma == pytest.approx(clean.gamma, rel=1e-6)

    def infeasible(self, offsets, **options):
        fractions.append(options.get("step_fraction"))
        raise SDPError("forced", status="infeasible")

    fractions.clear()
    monkeypatch.setattr(LMIProgram, "solve", infeasible)
    assert problem.solve(x).solver == "CLARABEL" and fractions == [None]


def test_unverified_ipm_result_is_never_accepted(monkeypatch):
    problem = KothareProblem(KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0, solver="IPM")
    x = np.array([0.05, 0.0])
    good = problem.solve(x)
    s2 = float(x @ x)

    def tampered(*args, **kwargs):  # a Y three times too large violates the input and cost LMIs
        return good.gamma / s2, good.Q / s2, 3.0 * good.Y / s2, 7

    monkeypatch.setattr(problem, "_solve_ipm", tampered)
    sol = problem.solve(x)
    assert sol.solver == "CLARABEL" and "verification failed" in sol.fallback
    assert good.gamma <= sol.gamma <= good.gamma * (1 + 1e-3)  # Clarabel with back-off: slightly above
    strict = KothareProblem(KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0, solver="IPM", fallback_solver=None)
    monkeypatch.setattr(strict, "_solve_ipm", tampered)
    with pytest.raises(LMIError, match="verification failed"):
        strict.solve(x)


def test_ipm_on_infeasible_kothare_problem_raises_lmi_error():
    args = (KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 1e-3, [0.01, 1e-3])
    with pytest.raises(LMIError, match="infeasible") as err:
        KothareProblem(*args, solver="IPM").solve(np.array([1.0, 0.0]))  # diagnosed by the fallback
    assert err.value.violation > 0
    with pytest.raises(LMIError, match="IPM failed") as err:
        KothareProblem(*args, solver="IPM", fallback_solver=None).solve(np.array([1.0, 0.0]))
    assert err.value.status == "infeasible"


def test_bad_ipm_options_raise_value_error():
    with pytest.raises(ValueError, match="unknown IPM option"):
        KothareProblem(KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0, solver="IPM", solver_options={"max_iters": 5})
    with pytest.raises(ValueError, match="fallback_solver"):
        KothareProblem(KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0, solver="IPM", fallback_solver="NOPE")


def test_ipm_solves_the_nested_problem_like_clarabel():
    """The nesting LMI Q_outer - Q >= 0 of the offline tables, with the IPM."""
    args = (KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0)
    outer = KothareProblem(*args).solve(np.array([0.05, 0.0]))
    x = np.array([0.02, 0.01])
    fast = KothareProblem(*args, nested=True, solver="IPM", fallback_solver=None).solve(x, outer.Q)
    ref = KothareProblem(*args, nested=True).solve(x, outer.Q)
    assert fast.gamma <= ref.gamma <= fast.gamma * (1 + 1e-3)  # Clarabel with back-off: slightly above
    assert np.linalg.eigvalsh(outer.Q - fast.Q).min() > -1e-9


def _sparse_symmetric_stack(rng, p, s, density):
    """``p`` random symmetric (s, s) matrices with about ``density`` of their entries nonzero."""
    F = rng.normal(size=(p, s, s)) * (rng.random(size=(p, s, s)) < density / 2)
    return F + np.swapaxes(F, -1, -2)


def _random_pd_flat(rng, sizes):
    return np.concatenate([(a @ a.T + 0.1 * np.eye(s)).ravel() for s in sizes for a in [rng.normal(size=(s, s))]])


def test_kernel_schur_complement_equals_the_dense_formula():
    """``M_ij = sum_b tr(F_bi X_b F_bj S_b^-1)`` from the sparse kernel against the dense einsum, on random
    PD ``X, S^-1`` and sparse ``F_bi`` of mixed block sizes (some ``F_bi`` zero)."""
    rng = np.random.default_rng(3)
    p, sizes = 9, [3, 6, 1, 6]
    blocks = [_sparse_symmetric_stack(rng, p, s, 0.3) for s in sizes]
    blocks[1][4] = 0.0  # a variable absent from a block
    F = _SparseCoefficients.from_blocks(blocks)
    sz = np.asarray(sizes, dtype=np.int64)
    offs = np.concatenate([[0], np.cumsum(sz**2)]).astype(np.int64)
    X, S_inv = _random_pd_flat(rng, sizes), _random_pd_flat(rng, sizes)
    M = kernels.schur_complement(*F.kernel_args(), offs, sz, p, X, S_inv)
    expected = sum(
        np.einsum("iab,bc,jcd,da->ij", Fb, X[o : o + s * s].reshape(s, s), Fb, S_inv[o : o + s * s].reshape(s, s))
        for Fb, s, o in zip(blocks, sizes, offs, strict=False)
    )
    np.testing.assert_allclose(M, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    # traces and combine: A(W) and sum z_i F_i
    W, z = rng.normal(size=offs[-1]), rng.normal(size=p)
    tr = kernels.traces(F.ptr, F.pos, F.vals, p, W)
    Ws = [W[o : o + s * s].reshape(s, s) for s, o in zip(sizes, offs, strict=False)]
    np.testing.assert_allclose(tr, sum(np.einsum("iab,ab->i", Fb, w) for Fb, w in zip(blocks, Ws, strict=True)), atol=1e-12)
    out = np.zeros(offs[-1])
    kernels.combine(F.ptr, F.pos, F.vals, p, z, out)
    np.testing.assert_allclose(out, np.concatenate([np.tensordot(z, Fb, 1).ravel() for Fb in blocks]), atol=1e-12)


def test_kernel_cholesky_and_triangular_inverse_match_numpy():
    rng = np.random.default_rng(4)
    for s in (1, 2, 7, 17):
        a = rng.normal(size=(s, s))
        A = a @ a.T + np.eye(s)
        L, inv = np.full((s, s), np.nan), np.empty((s, s))
        assert kernels.cholesky(A, L)
        np.testing.assert_allclose(L, np.linalg.cholesky(A), rtol=1e-12, atol=1e-12)
        kernels.lower_inverse(L, inv)
        np.testing.assert_allclose(inv, np.linalg.inv(L), rtol=1e-10, atol=1e-12)
        assert np.all(np.triu(inv, 1) == 0.0)
        assert not kernels.cholesky(A - 1.01 * np.linalg.eigvalsh(A)[0] * np.eye(s), L)  # indefinite
        assert not kernels.cholesky(np.full((s, s), np.nan), L)


def test_kernel_smallest_eigenvalue_is_a_tight_lower_bound():
    """Exact to a few ulps by default; with ``rtol`` a lower bound within ``rtol`` (what the steps use)."""
    rng = np.random.default_rng(5)
    for trial in range(60):
        s = int(rng.integers(1, 18))
        a = rng.normal(size=(s, s))
        A = a + a.T if trial % 2 else 1e-6 * a @ a.T
        lam = np.linalg.eigvalsh(A)[0]
        scale = np.abs(A).max()
        assert abs(kernels.smallest_eigenvalue(A.copy()) - lam) <= 1e-13 * scale
        loose = kernels.smallest_eigenvalue(A.copy(), 1e-7)
        assert lam - 1e-7 * abs(lam) - 1e-14 * scale <= loose <= lam + 1e-14 * scale


def test_kernel_step_eigenvalues_match_the_dense_formula():
    """The step lengths' ``min(floor, min_b lambda_min(L_b^-1 D_b L_b^-T))`` (Cholesky tests, then the
    eigenvalue of the blocks that fail them) and the warm start's ``min(floor, min_b lambda_min(A_b))``
    against numpy, for floors above and below the smallest eigenvalue."""
    rng = np.random.default_rng(6)
    sizes = [7, 17, 1, 17, 3]
    sz = np.asarray(sizes, dtype=np.int64)
    offs = np.concatenate([[0], np.cumsum(sz**2)]).astype(np.int64)
    for _ in range(10):
        A = _random_pd_flat(rng, sizes)
        D = np.concatenate([_sym(rng, s).ravel() for s in sizes])
        A_b = [A[o : o + s * s].reshape(s, s) for s, o in zip(sizes, offs, strict=False)]
        D_b = [D[o : o + s * s].reshape(s, s) for s, o in zip(sizes, offs, strict=False)]
        L_inv_b = [np.linalg.inv(np.linalg.cholesky(a)) for a in A_b]
        L_inv = np.concatenate([li.ravel() for li in L_inv_b])
        lam = min(np.linalg.eigvalsh(li @ d @ li.T)[0] for li, d in zip(L_inv_b, D_b, strict=True))
        for floor in (lam - 1.0, lam + 1e-3, 0.5 * lam, -0.93):
            got = kernels.scaled_min_eigenvalue(A, L_inv, D, offs, sz, floor)
            want = min(floor, lam)
            assert want - 1e-6 * abs(want) - 1e-12 <= got <= want + 1e-9 * abs(want) + 1e-12
        eig_A = min(np.linalg.eigvalsh(a)[0] for a in A_b)
        for floor in (eig_A - 1.0, eig_A + 0.1):
            assert kernels.min_eigenvalue_floor(A, offs, sz, floor) == pytest.approx(min(floor, eig_A), rel=1e-12)


@pytest.mark.parametrize("step_fraction", [0.91, 0.93, 0.94, 0.95, 0.99])
def test_kernel_step_is_exactly_full_when_no_eigenvalue_is_below_the_floor(step_fraction):
    """Directions that keep ``X, S`` PD for any step give ``(1.0, 1.0)`` exactly (the full step whose
    dual point is recomputed from ``z``), for any ``step_fraction``: ``step_fraction / step_fraction``
    need not round to 1 (it does not for 0.95)."""
    rng = np.random.default_rng(7)
    sizes = [7, 17]
    sz = np.asarray(sizes, dtype=np.int64)
    offs = np.concatenate([[0], np.cumsum(sz**2)]).astype(np.int64)
    X, S = _random_pd_flat(rng, sizes), _random_pd_flat(rng, sizes)
    L_inv = [
        np.concatenate(
            [np.linalg.inv(np.linalg.cholesky(M[o : o + k * k].reshape(k, k))).ravel() for k, o in zip(sizes, offs)]
        )
        for M in (X, S)
    ]
    dX, dS = 0.1 * _random_pd_flat(rng, sizes), 0.1 * _random_pd_flat(rng, sizes)  # PD directions: no boundary
    assert kernels.step_lengths(X, S, L_inv[0], L_inv[1], dX, dS, offs, sz, step_fraction) == (1.0, 1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_feasible_lmi_programs_match_clarabel(seed):
    """Random sparse programs with a strictly feasible ``z0`` and a strictly dual feasible ``X0``
    (so an optimum exists): the IPM's optimum equals Clarabel's and its ``z`` is strictly feasible."""
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(seed)
    p, sizes = 8, [5, 3, 5, 2]
    blocks = [_sparse_symmetric_stack(rng, p, s, 0.4) for s in sizes]
    for F in blocks:  # every variable enters the first diagonal entry of some block: independent F_i
        F[:, 0, 0] += rng.normal(size=p)
    z0 = rng.normal(size=p)
    offsets = [np.eye(s) - np.tensordot(z0, F, 1) for s, F in zip(sizes, blocks, strict=True)]
    X0 = [np.eye(s) + 0.1 * _sym(rng, s) / s for s in sizes]
    c = sum(np.einsum("iab,ab->i", F, x) for F, x in zip(blocks, X0, strict=True))
    res = LMIProgram(c, blocks).solve(offsets)
    z = cp.Variable(p)
    cons = [cp.Constant(f0) + sum(z[i] * F[i] for i in range(p)) >> 0 for f0, F in zip(offsets, blocks, strict=True)]
    ref = cp.Problem(cp.Minimize(c @ z), cons)
    ref.solve(solver="CLARABEL")
    assert ref.status == "optimal"
    assert res.objective == pytest.approx(ref.value, rel=1e-6, abs=1e-7)
    assert np.all(res.min_eigs > 0)
    for f0, F, e in zip(offsets, blocks, res.min_eigs, strict=True):
        assert np.linalg.eigvalsh(f0 + np.tensordot(res.z, F, 1))[0] == pytest.approx(e, abs=1e-10)


def _toy_sequence():
    """States along which the input bound of the textbook example goes from slack to binding."""
    return [np.array([0.02, 0.0]), np.array([0.05, 0.0]), np.array([0.06, 0.0]), np.array([0.2, 0.0]), np.array([0.19, 0.01])]


def test_screened_solves_reach_the_full_optimum_and_certify_what_they_left_out():
    """After the first solve, blocks with margins above SCREEN_MARGIN are left out; the solution is
    the same optimum (gamma within the solver's tolerance) and the conditions left out hold strictly.
    When a condition left out would fail (the input bound binds at x = 0.2), the problem is
    re-solved with every block."""
    args = (KOTHARE_VERTICES, np.eye(2), np.array([[2e-5]]), 2.0, [0.5, 0.5])
    screened = KothareProblem(*args, solver="IPM", fallback_solver=None, screen=True)
    full = KothareProblem(*args, solver="IPM", fallback_solver=None)  # screen=False by default
    outs = []
    for x in _toy_sequence():
        a, b = screened.solve(x), full.solve(x)
        assert b.screened_out == ()
        assert a.gamma == pytest.approx(b.gamma, rel=1e-5)
        np.testing.assert_allclose(a.K, b.K, rtol=1e-3, atol=1e-6 * np.abs(b.K).max())
        assert all(a.margins[name] > 0.0 for name in a.screened_out)
        assert min(a.margins.values()) >= 0.0
        outs.append(a.screened_out)
    assert outs[0] == ()  # no margins yet: every block
    assert "input[0]" in outs[1] and "decrease[0]" not in outs[1] and "ellipsoid" not in outs[1]
    # at x = 0.2 the input bound binds: the screened solve (input left out) fails it, re-solved in full
    assert outs[3] == () and screened.screen_retries >= 1 and full.screen_retries == 0
    screened.forget_warm_start()
    assert screened.solve(_toy_sequence()[1]).screened_out == ()  # a new episode starts in full


def test_vehicle_screening_leaves_out_the_slack_bounds():
    """On the vehicle (15 distinct blocks) the state and input bounds are far from binding: the
    screened solves keep the four cost blocks and the ellipsoid, and reach the full optimum."""
    d = TrackerDesign(use_cache=False)
    args = (d.vertices(True), *d.weights(True), *d.bounds(True))
    screened = KothareProblem(*args, solver="IPM", fallback_solver=None, screen=True)
    full = KothareProblem(*args, solver="IPM", fallback_solver=None)
    x0 = d.outermost_axis_state()
    for k in range(4):
        x = 0.1 * x0 * (1.0 - 0.1 * k)  # well inside the outermost ellipsoid, where bounds bind
        a, b = screened.solve(x), full.solve(x)
        assert a.gamma == pytest.approx(b.gamma, rel=1e-5)
        assert min(a.margins.values()) >= 0.0
    kept = {screened._condition(blk) for blk in screened.ipm_blocks} - set(a.screened_out)
    assert kept == {"ellipsoid", "decrease[0]", "decrease[1]", "decrease[2]", "decrease[3]"}
    assert all(b.margins[name] > SCREEN_MARGIN for name in a.screened_out)

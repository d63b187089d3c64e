"""The Kothare LMIs in the form of the interior-point solver of :mod:`controllers.rmpc.ipm`.

:class:`IPMBackend` extracts, once per problem, the coefficient matrices ``F_bi`` of every LMI
block of :meth:`KothareProblem.blocks <controllers.rmpc.lmi.KothareProblem.blocks>` in the scalar
variables ``z = (Q upper triangle, Y, gamma)`` (28 for the 6-state, 1-input vehicle model) and an
index map of the offsets ``F_b0``, so that the IPM solves exactly the LMIs of the cvxpy path
(without repeated blocks, e.g. a state bound whose row is the same at every vertex; the
certificate checks them all). Each solve starts from the previous solution (``warm_start``); a
cold solve that stalls is retried once at :data:`IPM_RETRY_STEP_FRACTION`.

**Screening** (``KothareProblem(screen=True)``; the online tracker's setting): most LMIs are far
from binding (on the vehicle's closed-loop states the state and input bounds keep margins above
0.6; only the four cost blocks and the ellipsoid bind). After a solve, the blocks whose
certificate margin exceeds :data:`SCREEN_MARGIN` are left out of the next solve
(:meth:`IPMBackend.screened_blocks`: 5 of 15 blocks remain, 75 of 145 rows); the full certificate
is checked as always, and the conditions left out must hold strictly (margin ``> 0``), else the
problem is re-solved with every block (:meth:`KothareProblem.solve
<controllers.rmpc.lmi.KothareProblem.solve>`). Such a solution is feasible for the full problem,
and it is optimal within the same duality gap: the reduced problem's optimum is at most the full
one's, and its dual matrices, padded with ``X_b = 0`` for the blocks left out, are dual feasible
for the full problem.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers.rmpc.ipm import LMIProgram, SDPError, SDPResult

if TYPE_CHECKING:
    from controllers.rmpc.lmi import KothareProblem

__all__ = ["FAST_SOLVER", "IPM_DEFAULTS", "IPM_RETRY_STEP_FRACTION", "SCREEN_MARGIN", "IPMBackend"]

FAST_SOLVER: str = "IPM"
"""The dense interior-point solver of :mod:`controllers.rmpc.ipm` (no cvxpy)."""

IPM_DEFAULTS: dict[str, Any] = {"tol_gap": 1e-6, "tol_feas": 1e-6, "max_iter": 60}
"""The IPM's default options (also the only options it accepts)."""

IPM_RETRY_STEP_FRACTION: float = 0.9
"""Step fraction of the one retry of a cold IPM solve that stalled, hit its iteration limit or broke
down (the solver's default is 0.93): the end game of an ill-conditioned problem can fail at one step
fraction and converge at another (measured: level 0 of the ``c`` = 1 table of the 25-26.25 m/s cell
stalls at 0.93 and converges at 0.85, 0.9 and 0.95). Reported in ``KothareSolution.ipm_retry``."""

_IPM_RETRY_STATUSES = ("stalled", "max_iterations", "numerical_error")

SCREEN_MARGIN: float = 0.1
"""``screen=True``: a block whose certificate margin at the previous solve exceeds this is left out
of the next IPM solve (and checked by the certificate afterwards)."""


class IPMBackend:
    """The IPM form of one :class:`~controllers.rmpc.lmi.KothareProblem`, built on its first solve.

    Reads the problem's formulation (:meth:`~controllers.rmpc.lmi.KothareProblem.blocks`, sizes,
    ``nested``, ``constrained_states``) and its options (``solver_options``, ``warm_start``, ``screen``).

    :param problem: the problem whose LMIs are solved
    """

    def __init__(self, problem: KothareProblem) -> None:
        self.problem = problem
        self.program: LMIProgram | None = None  # the program of every distinct block, built on the first solve
        self.blocks: list[int] = []  # indices (into block_names) of the blocks the IPM solves: no repeats
        self.retry_reason: str | None = None  # why the last solve was retried (KothareSolution.ipm_retry)
        self._last: SDPResult | None = None  # the last successful solve (of the scaled problem)
        self._last_blocks: tuple[int, ...] = ()  # the blocks _last was solved with
        self._programs: dict[tuple[int, ...], LMIProgram] = {}  # the programs by the blocks they hold
        self._coef: list[np.ndarray] = []  # F_bi of every block (p, s_b, s_b)

    def variables(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """``(gamma, Q, Y)`` from the IPM variables ``z = [Q upper triangle (row-major), Y (row-major), gamma]``."""
        n, m = self.problem.n, self.problem.m
        iu = np.triu_indices(n)
        k = len(iu[0])
        Q = np.zeros((n, n))
        Q[iu] = z[:k]
        Q = Q + np.triu(Q, 1).T
        return float(z[-1]), Q, z[k : k + m * n].reshape(m, n).copy()

    def build(self) -> LMIProgram:
        """Extract ``F_bi`` of every block for each scalar variable (blocks are affine in ``gamma, Q, Y``);
        sets and returns :attr:`program`."""
        problem = self.problem
        n, m = problem.n, problem.m
        p = n * (n + 1) // 2 + m * n + 1
        zero_x = np.zeros((n, 1))
        zero_outer = np.zeros((n, n)) if problem.nested else None
        zeros_u = [np.zeros((1, 1))] * m
        zeros_x = [np.zeros((1, 1))] * len(problem.constrained_states)

        def at(z: np.ndarray) -> list[np.ndarray]:
            gamma, Q, Y = self.variables(z)
            return [
                np.asarray(b, dtype=float) for b in problem.blocks(np.block, gamma, Q, Y, zero_x, zero_outer, zeros_u, zeros_x)
            ]

        base = at(np.zeros(p))
        coef = [np.empty((p, *b.shape)) for b in base]
        for i in range(p):
            e = np.zeros(p)
            e[i] = 1.0
            for b, (blk, b0) in enumerate(zip(at(e), base, strict=True)):
                coef[b][i] = blk - b0
        self._build_offset_map()
        self._coef = coef
        self.blocks = self._distinct_blocks(coef)
        self.program = self._program(tuple(self.blocks))
        return self.program

    def _program(self, blocks: tuple[int, ...]) -> LMIProgram:
        """The program of the blocks ``blocks`` (indices into ``block_names``), built once."""
        program = self._programs.get(blocks)
        if program is None:
            c = np.zeros(self._coef[0].shape[0])
            c[-1] = 1.0  # minimize gamma
            program = self._programs[blocks] = LMIProgram(c, [self._coef[b] for b in blocks])
        return program

    def screened_blocks(self, margins: dict[str, float] | None) -> tuple[int, ...] | None:
        """The blocks of the next screened solve, or ``None`` for every block (no margins yet, nothing to
        leave out, or ``screen=False``).

        :param margins: the certificate margins of the last solution (``None``: none yet)
        """
        if not self.problem.screen or margins is None:
            return None
        condition = self.problem._condition
        kept = tuple(b for b in self.blocks if not margins[condition(b)] > SCREEN_MARGIN)
        return kept if 0 < len(kept) < len(self.blocks) else None  # every block slack: solve them all

    def _distinct_blocks(self, coef: list[np.ndarray]) -> list[int]:
        """Indices of the blocks that differ from every earlier block (in ``F_bi`` and in ``F_b0``).

        A repeated block is the same constraint twice: e.g. the bound on a state whose row of
        ``[A_j, B_j]`` is the same at every vertex (the vehicle's steering angle: 4 blocks, one
        constraint), or a vertex given twice. The IPM solves without repeats (fewer blocks);
        the certificate still checks every block. ``F_b0`` is compared at a random ``theta``.
        """
        rng = np.random.default_rng(0)
        problem = self.problem
        n, m, nc = problem.n, problem.m, len(problem.constrained_states)
        Q_outer = rng.standard_normal((n, n)) if problem.nested else None
        probe = [b.copy() for b in self._offsets(rng.standard_normal(n), Q_outer, 1.0 + rng.random(m), 1.0 + rng.random(nc))]
        kept: list[int] = []
        for b in range(len(coef)):
            if not any(
                coef[a].shape == coef[b].shape and np.array_equal(coef[a], coef[b]) and np.array_equal(probe[a], probe[b])
                for a in kept
            ):
                kept.append(b)
        return kept

    def _build_offset_map(self) -> None:
        """Index map of the offsets ``F_b0``: affine in ``theta = [x, u_max2, x_max2, Q_outer (row-major)]``.

        Probed once from the problem's blocks at ``gamma, Q, Y = 0`` (one unit ``theta_k`` at a time), so
        :meth:`_offsets` only writes the few ``theta``-dependent entries (the ``x`` row and column of
        the ellipsoid block, the squared bounds, ``Q_outer``) into a preallocated copy of the constant part.
        """
        problem = self.problem
        n, m, nc = problem.n, problem.m, len(problem.constrained_states)
        q = n + m + nc + (n * n if problem.nested else 0)

        def at(theta: np.ndarray) -> list[np.ndarray]:
            x_col = theta[:n].reshape(n, 1)
            u2 = [theta[n + i].reshape(1, 1) for i in range(m)]
            x2 = [theta[n + m + k].reshape(1, 1) for k in range(nc)]
            Q_outer = theta[n + m + nc :].reshape(n, n) if problem.nested else None
            return [
                np.asarray(b, dtype=float)
                for b in problem.blocks(np.block, 0.0, np.zeros((n, n)), np.zeros((m, n)), x_col, Q_outer, u2, x2)
            ]

        base = at(np.zeros(q))
        self._offset_base = base
        self._offset_buffer = [b.copy() for b in base]
        # per block: (flat entry indices, theta indices, coefficients) of the theta-dependent entries
        entries: list[list[tuple[int, int, float]]] = [[] for _ in base]
        for k in range(q):
            e = np.zeros(q)
            e[k] = 1.0
            for b, (blk, b0) in enumerate(zip(at(e), base, strict=True)):
                for flat in np.flatnonzero(blk.ravel() != b0.ravel()):
                    entries[b].append((int(flat), k, float(blk.ravel()[flat] - b0.ravel()[flat])))
        self._offset_map = [
            (
                b,
                np.array([f for f, _, _ in ent], dtype=int),
                np.array([k for _, k, _ in ent], dtype=int),
                np.array([v for _, _, v in ent]),
            )
            for b, ent in enumerate(entries)
            if ent
        ]

    def _offsets(self, x: np.ndarray, Q_outer: np.ndarray | None, u_max2: np.ndarray, x_max2: np.ndarray) -> list[np.ndarray]:
        """``F_b0`` of every block at ``x`` and the (squared) bounds, in a preallocated buffer (reused per call)."""
        parts = [x, u_max2, x_max2]
        if self.problem.nested:
            assert Q_outer is not None, "a nested problem takes Q_outer (checked by KothareProblem)"
            parts.append(Q_outer.ravel())
        theta = np.concatenate(parts)
        for b, flat, k, coef in self._offset_map:
            buf = self._offset_buffer[b].reshape(-1)
            buf[flat] = self._offset_base[b].reshape(-1)[flat] + coef * theta[k]
        return self._offset_buffer

    def solve(
        self,
        x: np.ndarray,
        Q_outer: np.ndarray | None,
        u_max2: np.ndarray,
        x_max2: np.ndarray,
        blocks: tuple[int, ...] | None = None,
    ) -> tuple[float, np.ndarray, np.ndarray, int]:
        """IPM solve of the (scaled) problem: ``(gamma, Q, Y, iterations)``, not yet certified.

        :param x: the scaled state (n,)
        :param Q_outer: the scaled outer ellipsoid (n, n) of a nested problem, else ``None``
        :param u_max2: squared scaled input bounds (m,)
        :param x_max2: squared scaled bounds of the constrained states
        :param blocks: the blocks to solve with (indices into ``block_names``); ``None``: every
            distinct block (:attr:`blocks`)
        :raises SDPError: the IPM failed (after the retry of a stalled cold solve)
        """
        self.retry_reason = None
        if self.program is None:
            self.build()
        blocks = tuple(self.blocks) if blocks is None else blocks
        program = self._program(blocks)
        offsets = self._offsets(x, Q_outer, u_max2, x_max2)
        offsets = [offsets[b] for b in blocks]
        options = self.problem.solver_options
        res = None
        if self.problem.warm_start and self._last is not None:
            try:
                res = program.solve(offsets, warm=self._warm_for(blocks), **options)
            except SDPError:
                self._last = None  # retried below from the default start
        if res is None:
            try:
                res = program.solve(offsets, **options)
            except SDPError as exc:
                if exc.status not in _IPM_RETRY_STATUSES:
                    raise
                res = program.solve(offsets, step_fraction=IPM_RETRY_STEP_FRACTION, **options)
                self.retry_reason = f"{exc.status} at the default step fraction: {exc}"
        if self.problem.warm_start:
            self._last, self._last_blocks = res, blocks
        gamma, Q, Y = self.variables(res.z)
        return gamma, Q, Y, res.iterations

    def _warm_for(self, blocks: tuple[int, ...]) -> SDPResult:
        """The last solution as a start for the program of ``blocks``: its dual matrix for every
        block it had, ``X_b = 0`` for the others (the solver shifts every ``X_b`` into the interior)."""
        last = self._last
        assert last is not None, "called only with a previous solution"
        if blocks == self._last_blocks:
            return last
        where = {b: k for k, b in enumerate(self._last_blocks)}
        X = [last.X[where[b]] if b in where else np.zeros(self._coef[b].shape[1:]) for b in blocks]
        min_eigs = np.array([last.min_eigs[where[b]] if b in where else np.nan for b in blocks])
        return replace(last, X=X, min_eigs=min_eigs)

    def forget_warm_start(self) -> None:
        """Start the next solve from the default point."""
        self._last = None

"""Certificates of the robust-MPC theorems, checked in float64 from a solver's ``(gamma, Q, Y)``.

A solver returns ``gamma, Q, Y``; the guarantees of Kothare et al. (1996) and Wan & Kothare
(2003) hold only if the following properties hold, with ``K = Y Q^-1``, ``P = gamma Q^-1``,
``Phi_j = A_j + B_j K`` at every vertex ``j`` and the ellipsoid ``E(Q) = {x : x' Q^-1 x <= 1}``:

============================ ==================================================================
condition                    property
============================ ==================================================================
``decrease[j]``              ``Phi_j' P Phi_j - P + Qw + K' Rw K <= 0`` (Lyapunov decrease and
                             cost bound: ``V(x) = x' P x`` falls by at least the stage cost)
``ellipsoid``                ``x' Q^-1 x <= 1`` (the state is in the invariant set, so the
                             cost from ``x`` is at most ``gamma``)
``input[i]``                 ``max_{E(Q)} |K_i x| = sqrt(K_i Q K_i') <= u_max_i``
``state[j,i]``               ``max_{E(Q)} |(Phi_j x)_i| = sqrt((Phi_j Q Phi_j')_ii) <= x_max_i``
``nesting``                  (table) ``E(Q_inner)`` inside ``E(Q_outer)``: ``Q_inner <= Q_outer``
``interpolation[j]``         (table, Wan & Kothare's extra condition for an interpolated pair)
                             ``Q_o^-1 - Phi_j' Q_o^-1 Phi_j > 0`` with ``Phi_j = A_j + B_j K_inner``
============================ ==================================================================

Every property is evaluated in a scale-free form, so that one tolerance serves every problem
(any state scale, any ``gamma``):

- ``decrease[j]``: the largest eigenvalue of ``Q^{1/2} (Phi_j' P Phi_j - P + Qw + K'RK) Q^{1/2} /
  gamma = T'T - I + Q^{1/2} (Qw + K'RK) Q^{1/2} / gamma`` with ``T = Q^{-1/2} Phi_j Q^{1/2}``:
  the decrease matrix in the coordinates where ``P = gamma I``, i.e. relative to ``P``;
- bounds: ``value / bound - 1``; ``ellipsoid``: ``x' Q^-1 x - 1``;
- ``nesting``: ``lambda_max(Q_o^{-1/2} Q_i Q_o^{-1/2}) - 1``;
- ``interpolation[j]``: ``||Q_o^{-1/2} Phi_j Q_o^{1/2}||_2^2 - 1``.

A **margin** is minus that value (dimensionless): ``>= 0`` means the property holds, ``> 0``
with room. A property passes when its margin is ``>= -tol`` with ``tol`` =
:data:`CERTIFICATE_TOL` (1e-9), which only absorbs float64 round-off: the solutions accepted
by :mod:`controllers.rmpc.lmi` satisfy the LMIs strictly (the interior-point solver's iterates
are strictly feasible; the cvxpy path solves with a small back-off). What a margin of
``-tol`` would still mean: ``V(x+) <= (1 + tol) V(x) - stage cost`` (the Lyapunov level may
grow by a factor ``1 + tol`` per step), inputs and states within ``(1 + tol)`` of their bounds
on ``E(Q)``, ``x`` within ``E((1 + tol) Q)``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CERTIFICATE_TOL",
    "Certificate",
    "CertificateError",
    "condition_vertex",
    "interpolation_margins",
    "kothare_margins",
    "nesting_margin",
    "worst_by_condition",
]

CERTIFICATE_TOL: float = 1e-9
"""Largest accepted relative violation of a certified property (float64 round-off only)."""


class CertificateError(ValueError):
    """A certified property fails by more than the tolerance.

    :param message: names the condition, its vertex and the margin
    :param condition: the worst failing condition, e.g. ``"decrease[2]"``
    :param margin: its margin (< ``-tol``)
    :param failures: every failing condition and its margin
    """

    def __init__(self, message: str, *, condition: str, margin: float, failures: Mapping[str, float] | None = None) -> None:
        super().__init__(message)
        self.condition = condition
        self.margin = margin
        self.failures = dict(failures or {condition: margin})


@dataclass(frozen=True)
class Certificate:
    """Margins of certified properties (dimensionless, see the module docstring).

    :param margins: ``{condition: margin}``, e.g. ``{"decrease[2]": 3e-10, "input[0]": 0.2}``
    """

    margins: dict[str, float]

    @property
    def worst(self) -> tuple[str, float]:
        """``(condition, margin)`` of the smallest margin."""
        name = min(self.margins, key=self.margins.__getitem__)
        return name, self.margins[name]

    def failures(self, tol: float = CERTIFICATE_TOL) -> dict[str, float]:
        """The conditions whose margin is below ``-tol`` (or not a number), worst first."""
        bad = {k: v for k, v in self.margins.items() if not v >= -tol}
        return dict(sorted(bad.items(), key=lambda kv: kv[1] if np.isfinite(kv[1]) else -np.inf))

    def check(self, tol: float = CERTIFICATE_TOL) -> Certificate:
        """Return ``self`` if every margin is ``>= -tol``.

        :raises CertificateError: naming the worst failing condition (and the vertex, for a
            per-vertex condition) and its margin; ``failures`` holds all of them
        """
        bad = self.failures(tol)
        if bad:
            name, margin = next(iter(bad.items()))
            others = ", ".join(f"{k} {v:.2e}" for k, v in list(bad.items())[1:6])
            vertex = condition_vertex(name)
            where = f" at vertex {vertex}" if vertex is not None else ""
            raise CertificateError(
                f"certificate fails: {name}{where} has margin {margin:.3e} (must be >= {-tol:.0e})"
                + (f"; also failing: {others}" if others else ""),
                condition=name,
                margin=margin,
                failures=bad,
            )
        return self


def condition_vertex(condition: str) -> int | None:
    """The vertex index of a per-vertex condition (``decrease[2]``, ``state[2,0]``, ``interpolation[2]``)."""
    m = re.match(r"(decrease|state|interpolation)\[(\d+)", condition)
    return int(m.group(2)) if m else None


def _sqrt_pd(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(Q^{1/2}, Q^{-1/2})`` of a symmetric positive definite ``Q`` (n, n), in float64.

    :raises CertificateError: ``Q`` is not finite or not positive definite (condition ``"Q>0"``)
    """
    Q = np.asarray(Q, dtype=np.float64)
    if not np.all(np.isfinite(Q)):
        raise CertificateError("Q is not finite", condition="Q>0", margin=-np.inf)
    q, V = np.linalg.eigh(0.5 * (Q + Q.T))
    if not q[0] > 0.0:
        raise CertificateError(
            f"Q is not positive definite (smallest eigenvalue {q[0]:.3e})", condition="Q>0", margin=float(q[0])
        )
    s = np.sqrt(q)
    return (V * s) @ V.T, (V / s) @ V.T


def kothare_margins(
    vertices: Sequence[tuple[np.ndarray, np.ndarray]],
    Qw: np.ndarray,
    Rw: np.ndarray,
    gamma: float,
    Q: np.ndarray,
    Y: np.ndarray,
    x: np.ndarray | None,
    u_max: np.ndarray,
    x_max: np.ndarray,
) -> Certificate:
    """Margins of the Kothare (1996) certificate of ``(gamma, Q, Y)`` (never raises on a failing margin).

    :param vertices: ``[(A_j, B_j)]``, ``A_j`` (n, n), ``B_j`` (n, m)
    :param Qw: state weight (n, n), PSD
    :param Rw: input weight (m, m), PSD
    :param gamma: the cost bound (> 0)
    :param Q: the ellipsoid matrix (n, n), positive definite
    :param Y: ``K Q`` (m, n)
    :param x: the state the solution is for (n,), or ``None`` to skip ``ellipsoid``
    :param u_max: (m,) input bounds (> 0)
    :param x_max: (n,) state bounds, ``inf`` = unconstrained
    :return: margins of ``decrease[j]``, ``state[j,i]`` (constrained ``i`` only), ``input[i]``, ``ellipsoid``
    :raises CertificateError: ``gamma`` not finite and > 0, or ``Q`` not positive definite
    """
    if not (np.isfinite(gamma) and gamma > 0.0):
        raise CertificateError(f"gamma must be finite and > 0, got {gamma!r}", condition="gamma", margin=-np.inf)
    Q = np.asarray(Q, dtype=np.float64)
    Y = np.atleast_2d(np.asarray(Y, dtype=np.float64))
    Qh, Qih = _sqrt_pd(Q)
    n = Q.shape[0]
    K = np.linalg.solve(Q, Y.T).T
    KQh = Y @ Qih  # K Q^{1/2} = Y Q^{-1/2}
    cost = (Qh @ Qw @ Qh + KQh.T @ Rw @ KQh) / gamma  # Q^{1/2} (Qw + K'RK) Q^{1/2} / gamma
    x_max = np.asarray(x_max, dtype=np.float64).reshape(-1)
    constrained = np.flatnonzero(np.isfinite(x_max))
    margins: dict[str, float] = {}
    for j, (A, B) in enumerate(vertices):
        Phi = A + B @ K
        T = Qih @ Phi @ Qh  # P^{1/2} Phi P^{-1/2} up to the factor gamma
        D = T.T @ T - np.eye(n) + cost
        margins[f"decrease[{j}]"] = -float(np.linalg.eigvalsh(0.5 * (D + D.T))[-1])
        PhiQh = Phi @ Qh
        reach = np.sqrt(np.einsum("ik,ik->i", PhiQh, PhiQh))  # sqrt((Phi Q Phi')_ii)
        for c in constrained:
            margins[f"state[{j},{c}]"] = 1.0 - float(reach[c]) / float(x_max[c])
    reach_u = np.sqrt(np.einsum("mi,mi->m", KQh, KQh))  # sqrt(K_i Q K_i')
    for i, bound in enumerate(np.atleast_1d(np.asarray(u_max, dtype=np.float64))):
        margins[f"input[{i}]"] = 1.0 - float(reach_u[i]) / float(bound)
    if x is not None:
        z = Qih @ np.asarray(x, dtype=np.float64).reshape(-1)
        margins["ellipsoid"] = 1.0 - float(z @ z)
    return Certificate(margins)


def nesting_margin(Q_outer: np.ndarray, Q_inner: np.ndarray) -> float:
    """Margin of ``E(Q_inner)`` inside ``E(Q_outer)``: ``1 - lambda_max(Q_o^{-1/2} Q_i Q_o^{-1/2})``.

    :param Q_outer: (n, n) positive definite
    :param Q_inner: (n, n) symmetric
    :raises CertificateError: ``Q_outer`` is not positive definite
    """
    _Qh, Qih = _sqrt_pd(Q_outer)
    M = Qih @ np.asarray(Q_inner, dtype=np.float64) @ Qih
    return 1.0 - float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1])


def interpolation_margins(
    vertices: Sequence[tuple[np.ndarray, np.ndarray]], Q_outer: np.ndarray, K_inner: np.ndarray
) -> dict[str, float]:
    """Margins of Wan & Kothare's condition ``Q_o^-1 - Phi_j' Q_o^-1 Phi_j > 0``, ``Phi_j = A_j + B_j K_inner``.

    The margin is ``1 - ||Q_o^{-1/2} Phi_j Q_o^{1/2}||_2^2`` per vertex ``j``; the theorem needs it
    strictly positive.

    :param Q_outer: (n, n) the outer ellipsoid's matrix
    :param K_inner: (m, n) the gain of the inner ellipsoid
    :return: ``{"interpolation[j]": margin}``
    """
    Qh, Qih = _sqrt_pd(Q_outer)
    out = {}
    for j, (A, B) in enumerate(vertices):
        T = Qih @ (A + B @ K_inner) @ Qh
        out[f"interpolation[{j}]"] = 1.0 - float(np.linalg.norm(T, 2)) ** 2
    return out


def worst_by_condition(margins: Mapping[str, float]) -> dict[str, tuple[str, float]]:
    """The smallest margin of each kind of condition: ``{"decrease": ("decrease[2]", m), ...}``.

    The kind is the name without indices and without a ``"level[k]."`` prefix.
    """
    out: dict[str, tuple[str, float]] = {}
    for name, margin in margins.items():
        kind = name.rsplit(".", 1)[-1].split("[", 1)[0]
        if kind not in out or margin < out[kind][1]:
            out[kind] = (name, float(margin))
    return out

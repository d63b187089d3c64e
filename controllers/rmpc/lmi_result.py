"""The result and the error of a min-gamma LMI solve (:mod:`controllers.rmpc.lmi`).

:class:`KothareSolution` is what every backend returns after the certificate of
:mod:`controllers.rmpc.certificate` passed; :class:`LMIError` is what any of them raises
(infeasible, inaccurate, or not certified). Both are re-exported by :mod:`controllers.rmpc.lmi`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.rmpc.certificate import CertificateError

__all__ = ["KothareSolution", "LMIError"]


class LMIError(RuntimeError):
    """An LMI problem is infeasible, was solved inaccurately, or its solution failed verification.

    :param message: what failed, naming the condition (and vertex) and the margin
    :param constraint: a certificate failure (status ``"verification_failed"``): the worst
        failing condition, e.g. ``"decrease[2]"`` (vertex 2), ``"input[0]"``, ``"nesting"``;
        an infeasible problem: the most binding LMI block, e.g. ``"cost[2]"``; if known
    :param violation: a certificate failure: the condition's margin (< 0, dimensionless, see
        :mod:`controllers.rmpc.certificate`); an infeasible problem: the uniform relaxation
        ``t > 0`` of all blocks needed to make it feasible; if known
    :param status: the solver's status string, or ``"verification_failed"``
    :param failures: a certificate failure: every failing condition and its margin
    """

    def __init__(
        self,
        message: str,
        *,
        constraint: str | None = None,
        violation: float | None = None,
        status: str | None = None,
        failures: dict[str, float] | None = None,
    ) -> None:
        super().__init__(message)
        self.constraint = constraint
        self.violation = violation
        self.status = status
        self.failures = dict(failures or {})

    def with_context(self, context: str) -> LMIError:
        """The same failure (condition, margin, status, failures), its message prefixed: ``"<context>: ..."``."""
        return type(self)(
            f"{context}: {self}",
            constraint=self.constraint,
            violation=self.violation,
            status=self.status,
            failures=self.failures,
        )

    @classmethod
    def from_certificate(cls, error: CertificateError, what: str) -> LMIError:
        """The error of a failed certificate: ``"<what> failed: ..."`` with its condition, margin and failures."""
        return cls(
            f"{what} failed: {error}",
            constraint=error.condition,
            violation=error.margin,
            status="verification_failed",
            failures=error.failures,
        )


@dataclass(frozen=True)
class KothareSolution:
    """A verified solution of the min-gamma problem.

    :param gamma: the cost bound ``gamma`` (>= 0)
    :param Q: ellipsoid matrix ``Q = gamma P^-1`` (n, n), positive definite
    :param Y: ``Y = K Q`` (m, n)
    :param K: state-feedback gain ``Y Q^-1`` (m, n)
    :param status: the solver's status (``"optimal"``)
    :param solver: which solver produced it
    :param solve_time_s: wall-clock time of the solver call (s)
    :param margins: the certificate's margins by condition (dimensionless, all ``>= -tol``;
        see :mod:`controllers.rmpc.certificate`)
    :param iterations: solver iterations, if reported
    :param fallback: why the primary solver (``"IPM"``) was not used, when this solution
        comes from the fallback solver; ``None`` otherwise
    :param screened_out: the certificate conditions whose LMI blocks the IPM left out of this
        solve (``screen=True``); each held strictly afterwards
    :param ipm_retry: why the IPM solve was repeated at :data:`~controllers.rmpc.lmi_ipm.IPM_RETRY_STEP_FRACTION` (its first
        failure), when this solution comes from that retry; ``None`` otherwise
    """

    gamma: float
    Q: np.ndarray
    Y: np.ndarray
    K: np.ndarray
    status: str
    solver: str
    solve_time_s: float
    margins: dict[str, float] = field(default_factory=dict)
    iterations: int | None = None
    fallback: str | None = None
    screened_out: tuple[str, ...] = ()
    ipm_retry: str | None = None

    @property
    def worst_margin(self) -> tuple[str, float]:
        """``(condition, margin)`` of the smallest certificate margin."""
        name = min(self.margins, key=self.margins.__getitem__)
        return name, self.margins[name]

    @property
    def P(self) -> np.ndarray:
        """``Q^-1`` (n, n): the ellipsoid is ``{x : x' P x <= 1}``."""
        return np.linalg.inv(self.Q)

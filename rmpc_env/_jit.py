"""The one numba decorator of the project: :func:`compiled` (the env's plant and geometry, the
planner's cost, the online LMI solver).

``numba.njit(cache=True)`` without ``fastmath``: LLVM then neither reorders nor fuses
(FMA) floating-point operations, and ``math.tan``/``atan2``/``cos``/``sin``/``exp``/``sqrt``
call the same C library as CPython's ``math``, so a compiled function gives the bits of
its Python source (``.py_func``; the env's kernels are tested equal to it). Without a
signature a kernel is compiled lazily at its first call; with one, at import. Either way it
is cached in ``__pycache__`` (once per machine and numba version); with
``NUMBA_DISABLE_JIT=1`` every kernel runs as plain Python.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal, TypeVar, cast, overload

from numba import njit

__all__ = ["compiled"]

_F = TypeVar("_F", bound=Callable[..., Any])
ErrorModel = Literal["python", "numpy"]
"""numba's ``error_model``: ``"python"`` (a division by zero raises) or ``"numpy"`` (it gives inf/nan)."""


@overload
def compiled(function: _F, /) -> _F: ...
@overload
def compiled(*, signature: str | None = None, error_model: ErrorModel = "python") -> Callable[[_F], _F]: ...
def compiled(
    function: _F | None = None, /, *, signature: str | None = None, error_model: ErrorModel = "python"
) -> _F | Callable[[_F], _F]:
    """``numba.njit(cache=True)``, typed as the decorated function; ``@compiled`` or ``@compiled(...)``.

    :param signature: numba signature: compile at import instead of at the first call
    :param error_model: ``"python"`` (a division by zero raises) or ``"numpy"`` (it gives inf/nan)
    """

    def decorate(f: _F) -> _F:
        if signature is None:
            return cast(_F, njit(cache=True, error_model=error_model)(f))
        return cast(_F, njit(signature, cache=True, error_model=error_model)(f))

    return decorate if function is None else decorate(function)

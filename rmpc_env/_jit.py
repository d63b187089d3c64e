"""The one numba decorator of the package: :func:`compiled`.

``numba.njit(cache=True)`` without ``fastmath``: LLVM then neither reorders nor fuses
(FMA) floating-point operations, and ``math.tan``/``atan2``/``cos``/``sin``/``exp``/``sqrt``
call the same C library as CPython's ``math``, so a compiled function gives the bits of
its Python source (``.py_func``; each kernel is tested equal to it). Compiled lazily at the
first call and cached in ``__pycache__`` (once per machine and numba version); with
``NUMBA_DISABLE_JIT=1`` every kernel runs as plain Python.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit

__all__ = ["compiled"]

_F = TypeVar("_F", bound=Callable[..., Any])


def compiled(function: _F) -> _F:
    """``numba.njit(cache=True)`` (lazy: compiled or loaded at the first call), typed as ``function``."""
    return cast(_F, njit(cache=True)(function))

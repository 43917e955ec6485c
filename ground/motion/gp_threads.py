"""Run the GP linear algebra single-threaded.

The matrices of a motion pattern are small (at most a few hundred rows). Multi-threaded
OpenBLAS gains nothing on them and, on a loaded machine, loses badly: its threads wait for
cores that other processes hold. Every public entry point of :mod:`ground.motion.gp` and
:mod:`ground.motion.dpgp` therefore limits BLAS to one thread for its duration, using
``threadpoolctl`` when it is installed (it comes with scikit-learn); without it the calls run
unchanged (set ``OPENBLAS_NUM_THREADS=1`` yourself in that case).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

try:  # optional: threadpoolctl ships with scikit-learn
    from threadpoolctl import ThreadpoolController

    _CONTROLLER: Any = ThreadpoolController()
except Exception:  # pragma: no cover - depends on the environment
    _CONTROLLER = None


def blas_single_thread() -> AbstractContextManager[Any]:
    """Context manager limiting BLAS/LAPACK to one thread (no-op without threadpoolctl)."""
    if _CONTROLLER is None:  # pragma: no cover
        return nullcontext()
    return _CONTROLLER.limit(limits=1, user_api="blas")


def single_threaded(fn: F) -> F:
    """Decorator form of :func:`blas_single_thread`."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with blas_single_thread():
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]

"""Thin LAPACK calls for the small dense solves of the GP flow fields.

A motion pattern's matrices are small (tens to a few hundred rows) and a DPGP fit factorises
hundreds of thousands of them, so the input validation of ``scipy.linalg.cholesky`` /
``solve_triangular`` / ``cho_solve`` (array-API conversion, batch dispatch, finiteness
checks) costs as much as the factorisation itself. These functions call the same LAPACK
routines with the same arguments as those scipy functions do (``potrf``, ``trtrs``, ``potrs``)
and so return the same numbers, bit for bit, without the overhead. They take float64 arrays
only.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import LinAlgError, lapack


def chol(K: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor ``L`` of a symmetric positive definite ``K (n, n)``, ``K = L Lᵀ``
    (``scipy.linalg.cholesky(K, lower=True)``); ``LinAlgError`` if ``K`` is not positive
    definite. ``K`` is not modified."""
    if K.shape[0] == 0:
        return np.zeros((0, 0))
    L, info = lapack.dpotrf(K, lower=1, clean=1)
    if info != 0:
        raise LinAlgError(f"{info}-th leading minor of the array is not positive definite")
    return L


def tsolve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``L⁻¹ B`` for a lower-triangular ``L (n, n)`` and ``B (n,)`` or ``(n, m)``
    (``scipy.linalg.solve_triangular(L, B, lower=True)``, including its transposed call for a
    C-ordered ``L``)."""
    if B.size == 0:
        return np.zeros(B.shape)
    if L.flags.f_contiguous:
        x, info = lapack.dtrtrs(L, B, lower=1)
    else:
        x, info = lapack.dtrtrs(L.T, B, lower=0, trans=1)
    if info != 0:
        raise LinAlgError(f"singular triangular matrix (trtrs info {info})")
    return x


def cho_solve_lower(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(L Lᵀ)⁻¹ b`` from a lower Cholesky factor (``scipy.linalg.cho_solve((L, True), b)``)."""
    if b.size == 0:
        return np.zeros(b.shape)
    x, info = lapack.dpotrs(L, b, lower=1)
    if info != 0:
        raise ValueError(f"illegal value in potrs argument {-info}")
    return x


def add_to_diagonal(K: np.ndarray, value: float | np.ndarray) -> np.ndarray:
    """``K[i, i] += value`` in place for a square ``K`` (or a stack ``(S, n, n)`` with
    ``value (S,)``); returns ``K``."""
    n = K.shape[-1]
    if K.ndim == 2:
        if K.flags.c_contiguous:
            K.reshape(-1)[:: n + 1] += value     # a view of the diagonal
        else:
            K[np.diag_indices(n)] += value
        return K
    ii = np.arange(n)
    K[:, ii, ii] += np.asarray(value)[:, None]
    return K

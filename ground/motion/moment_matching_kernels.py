"""Compiled (numba) inner loops of one batched moment-matching step
(:func:`ground.motion.moment_matching.propagate_stacked`): the same formulas as the module
docstring of :mod:`ground.motion.moment_matching`, written as loops so that one step of all
``K`` mixture components costs two compiled calls and one vectorised ``numpy.exp``.

Why this split. With the supports DPGP predicts from (tens to a few hundred points per
pattern) a step's arithmetic is small and the pure-numpy version spent most of its time in
~70 small numpy calls on (K, 2, 2)-sized arrays, not in arithmetic. Here

1. :func:`fill_step` does every O(K n) part (pruning, ``q``, ``m``, ``C``, the pair
   coefficients) and writes the pair exponents

       E_ij = log k_a(x_i, μ) + log k_b(x_j, μ) + ½ z_ijᵀ R⁻¹Σ z_ij      (module docstring)

   into one flat buffer, only for kept points, with a per-(component, pair) offset and no
   padding. For the two same-output pairs (a, a) ``E`` and ``M_aa`` are symmetric, so only
   ``i ≤ j`` is written (``n(n+1)/2`` instead of ``n²`` exponentials);
2. ``numpy.exp`` evaluates the whole buffer in place (SIMD; LLVM does not vectorise ``exp``
   in a numba loop, so this stays in numpy);
3. :func:`finish_step` contracts ``Σ_ij M_ab,ij Q_ab,ij`` (off-diagonal terms of the
   symmetric pairs counted twice) and applies the state update

       μ' = μ + Δt m,     Σ' = Σ + Δt² S + Δt (C + Cᵀ).

Exponents are floored at ``exp_floor`` (as in the numpy version: ``exp`` takes a slow path
below the normal double range). Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# output pairs (a, b) of Q_ab: (0, 0), (1, 1), (0, 1)
_PA = (0, 1, 0)
_PB = (0, 1, 1)


@njit(cache=True)
def pair_buffer_size(counts: np.ndarray) -> int:
    """Entries of the flat exponent buffer for kept-point counts ``counts (K,)``."""
    total = 0
    for k in range(counts.shape[0]):
        n = counts[k]
        total += n * (n + 1) + n * n      # two symmetric pairs + one full pair
    return total


@njit(cache=True)
def fill_step(mu: np.ndarray, S: np.ndarray, X: np.ndarray, beta: np.ndarray,
              nvalid: np.ndarray, lam: np.ndarray, sf2: np.ndarray, prune_d2: float,
              exp_floor: float, idx: np.ndarray, counts: np.ndarray, E: np.ndarray,
              m: np.ndarray, C: np.ndarray, rdet: np.ndarray) -> int:
    """First half of one step for every component ``k``.

    Inputs: ``mu (K, 2)``, ``S (K, 2, 2)`` the current input Gaussians; ``X (K, n, 2)``,
    ``beta (K, 2, n)`` the padded supports with ``nvalid (K,)`` real points each;
    ``lam (K, 2, 2)`` = Λ_a diagonals, ``sf2 (K, 2)`` = σ_a².

    Outputs (written in place): ``idx (K, n)``/``counts (K,)`` the kept points,
    ``E`` the flat pair exponents (floored), ``m (K, 2)`` the output means,
    ``C (K, 2, 2)`` = cov(x, f), ``rdet (K, 3)`` = |R_ab|^(−½). Returns the number of
    entries of ``E`` used."""
    K = mu.shape[0]
    n = X.shape[1]
    nx = np.empty(n)
    ny = np.empty(n)
    logk = np.empty((2, n))
    ax = np.empty(n)
    ay = np.empty(n)
    ea = np.empty(n)
    eb = np.empty(n)
    ux = np.empty(n)
    uy = np.empty(n)
    bx = np.empty(n)
    by = np.empty(n)
    pos = 0
    for k in range(K):
        s00 = S[k, 0, 0]
        s11 = S[k, 1, 1]
        s01 = 0.5 * (S[k, 0, 1] + S[k, 1, 0])
        # prune: keep points within PRUNE of μ under Σ + Λ_a/2 for either output
        h00a, h11a = s00 + 0.5 * lam[k, 0, 0], s11 + 0.5 * lam[k, 0, 1]
        h00b, h11b = s00 + 0.5 * lam[k, 1, 0], s11 + 0.5 * lam[k, 1, 1]
        dha = h00a * h11a - s01 * s01
        dhb = h00b * h11b - s01 * s01
        c = 0
        for i in range(nvalid[k]):
            dx = X[k, i, 0] - mu[k, 0]
            dy = X[k, i, 1] - mu[k, 1]
            da = (h11a * dx * dx - 2.0 * s01 * dx * dy + h00a * dy * dy) / dha
            db = (h11b * dx * dx - 2.0 * s01 * dx * dy + h00b * dy * dy) / dhb
            if da < prune_d2 or db < prune_d2:
                idx[k, c] = i
                nx[c] = dx
                ny[c] = dy
                c += 1
        counts[k] = c
        # q_a,i = σ_a² |ΣΛ_a⁻¹ + I|^(−½) exp(−½ νᵀ(Σ + Λ_a)⁻¹ν);  m_a = Σ β q;
        # C_a = Σ (Σ + Λ_a)⁻¹ Σ_i β_a,i q_a,i ν_i ;  log k_a,i = log σ_a² − ½ νᵀΛ_a⁻¹ν
        for a in range(2):
            l0, l1 = lam[k, a, 0], lam[k, a, 1]
            B00, B11 = s00 + l0, s11 + l1
            detB = B00 * B11 - s01 * s01
            scale = sf2[k, a] * np.sqrt(l0 * l1 / detB)
            lsf = np.log(sf2[k, a])
            ma = 0.0
            vx = 0.0
            vy = 0.0
            for j in range(c):
                dx, dy = nx[j], ny[j]
                quad = (B11 * dx * dx - 2.0 * s01 * dx * dy + B00 * dy * dy) / detB
                bq = beta[k, a, idx[k, j]] * scale * np.exp(max(-0.5 * quad, exp_floor))
                ma += bq
                vx += bq * dx
                vy += bq * dy
                logk[a, j] = lsf - 0.5 * (dx * dx / l0 + dy * dy / l1)
            m[k, a] = ma
            wx = (B11 * vx - s01 * vy) / detB
            wy = (-s01 * vx + B00 * vy) / detB
            C[k, 0, a] = s00 * wx + s01 * wy
            C[k, 1, a] = s01 * wx + s11 * wy
        # pair exponents E_ij = [Ta, e_a, 1]_i · [b, 1, e_b]_j,  T = R⁻¹Σ,
        # R = Σ diag(Λ_a⁻¹ + Λ_b⁻¹) + I
        for p in range(3):
            a, b = _PA[p], _PB[p]
            ia0, ia1 = 1.0 / lam[k, a, 0], 1.0 / lam[k, a, 1]
            ib0, ib1 = 1.0 / lam[k, b, 0], 1.0 / lam[k, b, 1]
            d0, d1 = ia0 + ib0, ia1 + ib1
            r00, r01, r10, r11 = s00 * d0 + 1.0, s01 * d1, s01 * d0, s11 * d1 + 1.0
            detR = r00 * r11 - r01 * r10
            rdet[k, p] = 1.0 / np.sqrt(detR)
            t00 = (r11 * s00 - r01 * s01) / detR
            t01 = 0.5 * ((r11 * s01 - r01 * s11) + (r00 * s01 - r10 * s00)) / detR
            t11 = (r00 * s11 - r10 * s01) / detR
            for j in range(c):
                ax[j] = ia0 * nx[j]
                ay[j] = ia1 * ny[j]
                bx[j] = ib0 * nx[j]
                by[j] = ib1 * ny[j]
                ea[j] = logk[a, j] + 0.5 * (t00 * ax[j] * ax[j] + 2.0 * t01 * ax[j] * ay[j]
                                            + t11 * ay[j] * ay[j])
                eb[j] = logk[b, j] + 0.5 * (t00 * bx[j] * bx[j] + 2.0 * t01 * bx[j] * by[j]
                                            + t11 * by[j] * by[j])
                ux[j] = t00 * ax[j] + t01 * ay[j]
                uy[j] = t01 * ax[j] + t11 * ay[j]
            sym = a == b
            for i in range(c):
                j0 = i if sym else 0
                ei, uxi, uyi = ea[i], ux[i], uy[i]
                for j in range(j0, c):
                    e = ei + eb[j] + uxi * bx[j] + uyi * by[j]
                    E[pos] = e if e > exp_floor else exp_floor
                    pos += 1
    return pos


@njit(cache=True)
def finish_step(Q: np.ndarray, M: np.ndarray, idx: np.ndarray, counts: np.ndarray,
                m: np.ndarray, C: np.ndarray, rdet: np.ndarray, Dc: np.ndarray,
                dt: float, mu: np.ndarray, S: np.ndarray) -> None:
    """Second half of one step: ``Q`` = exp of :func:`fill_step`'s buffer (same layout),
    ``M (K, 3, n, n)`` = β_a β_bᵀ − δ_ab K_a⁻¹, ``Dc (K, 2, 2)`` the diagonal prior (and
    noise) variances. Contracts ``Σ_ij M_ab,ij Q_ab,ij`` (= β_aᵀ Q_ab β_b − δ_ab
    tr(K_a⁻¹ Q_aa)), forms the output covariance ``V`` and updates ``mu``, ``S`` in place."""
    K = m.shape[0]
    pos = 0
    bqb = np.empty(3)
    for k in range(K):
        c = counts[k]
        for p in range(3):
            sym = p < 2
            acc = 0.0
            for i in range(c):
                ii = idx[k, i]
                if sym:
                    acc += M[k, p, ii, ii] * Q[pos]
                    pos += 1
                    off = 0.0
                    for j in range(i + 1, c):
                        off += M[k, p, ii, idx[k, j]] * Q[pos]
                        pos += 1
                    acc += 2.0 * off
                else:
                    for j in range(c):
                        acc += M[k, p, ii, idx[k, j]] * Q[pos]
                        pos += 1
            bqb[p] = acc * rdet[k, p]
        # S_ab = Σ M Q − m_a m_b + δ_ab (σ_a² [+ σ_n,a²])
        v00 = max(bqb[0] - m[k, 0] * m[k, 0] + Dc[k, 0, 0], 0.0)
        v11 = max(bqb[1] - m[k, 1] * m[k, 1] + Dc[k, 1, 1], 0.0)
        v01 = bqb[2] - m[k, 0] * m[k, 1]
        # μ' = μ + Δt m ;  Σ' = Σ + Δt² V + Δt (C + Cᵀ)
        mu[k, 0] += dt * m[k, 0]
        mu[k, 1] += dt * m[k, 1]
        dt2 = dt * dt
        s00 = S[k, 0, 0] + dt2 * v00 + 2.0 * dt * C[k, 0, 0]
        s11 = S[k, 1, 1] + dt2 * v11 + 2.0 * dt * C[k, 1, 1]
        s01 = (0.5 * (S[k, 0, 1] + S[k, 1, 0]) + dt2 * v01
               + dt * (C[k, 0, 1] + C[k, 1, 0]))
        S[k, 0, 0] = s00
        S[k, 1, 1] = s11
        S[k, 0, 1] = s01
        S[k, 1, 0] = s01


_warm = False


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel now, on a two-point problem, so
    that the first real call does not pay for it. A mission calls this before its first
    timed decision (the anytime planner's budget would otherwise absorb a cold compile,
    about 2 s). Later calls in the same process return at once."""
    global _warm
    if _warm:
        return
    _warm = True
    K, n = 1, 2
    X = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    beta = np.ones((K, 2, n))
    nvalid = np.full(K, n, np.int64)
    lam = np.ones((K, 2, 2))
    sf2 = np.ones((K, 2))
    idx = np.zeros((K, n), np.int64)
    counts = np.zeros(K, np.int64)
    E = np.empty(pair_buffer_size(nvalid))
    m = np.empty((K, 2))
    C = np.empty((K, 2, 2))
    rdet = np.empty((K, 3))
    mu = np.zeros((K, 2))
    S = np.tile(np.eye(2), (K, 1, 1))
    used = fill_step(mu, S, X, beta, nvalid, lam, sf2, 40.0, -700.0, idx, counts, E, m, C,
                     rdet)
    Q = np.exp(E[:used])
    finish_step(Q, np.zeros((K, 3, n, n)), idx, counts, m, C, rdet, np.zeros((K, 2, 2)),
                1.0, mu, S)

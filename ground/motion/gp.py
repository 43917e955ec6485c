"""Gaussian-process flow field of one motion pattern (thesis §3.1.1, eqs. 3.4–3.5, §3.2.2).

A motion pattern maps a position ``(x, y)`` to a distribution over the trajectory derivative
``(Δx/Δt, Δy/Δt)``. Two *independent* zero-mean GPs model the x- and the y-derivative, each
with the squared-exponential kernel plus noise of eq. 3.4::

    K(p, p') = σ_x² exp(−(x−x')²/(2 w_x²) − (y−y')²/(2 w_y²)) + σ_n² δ(p, p')

(σ_x is the signal standard deviation, *not* an axis; the thesis uses the same letter).
Each output ``d ∈ {0: Δx/Δt, 1: Δy/Δt}`` has its own hyperparameters
``θ_d = (σ_x, σ_n, w_x, w_y)``; arrays of hyperparameters have shape ``(2, 4)`` with rows the
outputs and columns in that order. Optimisation works on ``log θ``.

Shapes used throughout: training positions ``X (n, 2)``, targets (derivatives) ``Y (n, 2)``,
query positions ``Xs (m, 2)``; predictive mean and variance are ``(m, 2)``.

Hyperparameters are set to their maximum-likelihood values by gradient ascent on the log
marginal likelihood (§3.2.2: "always set them to their maximum likelihood values (using
gradient ascent)"), with the analytic gradient (Rasmussen & Williams 2006, eq. 5.9)::

    ∂/∂θ_k log p(y|X,θ) = ½ tr((α αᵀ − K⁻¹) ∂K/∂θ_k),   α = K⁻¹ y

and scipy's L-BFGS-B on ``log θ`` within data-scaled bounds, from a few data-driven starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, lapack
from scipy.optimize import minimize

from ground.motion.gp_lapack import add_to_diagonal, cho_solve_lower, chol, tsolve
from ground.motion.gp_threads import single_threaded

LOG_2PI = float(np.log(2.0 * np.pi))
JITTER = 1e-8


# --------------------------------------------------------------------------------------------
# kernel and marginal likelihood (one output)
# --------------------------------------------------------------------------------------------
def sq_diffs(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Squared coordinate differences ``((a_x − b_x)², (a_y − b_y)²)``, each ``(n, m)``."""
    dx = A[:, 0, None] - B[None, :, 0]
    dy = A[:, 1, None] - B[None, :, 1]
    return dx * dx, dy * dy


def se_kernel(A: np.ndarray, B: np.ndarray, hyp: np.ndarray) -> np.ndarray:
    """Noise-free part of eq. 3.4 between ``A (n, 2)`` and ``B (m, 2)``; ``hyp`` = natural
    ``(σ_x, σ_n, w_x, w_y)`` of one output. Returns ``(n, m)``."""
    sf, _, wx, wy = hyp
    dx2, dy2 = sq_diffs(A, B)
    # k = σ_x² exp(−Δx²/(2w_x²) − Δy²/(2w_y²))
    return sf * sf * np.exp(-0.5 * (dx2 / (wx * wx) + dy2 / (wy * wy)))


def track_effect_factor(ga: np.ndarray, gb: np.ndarray, rho: float) -> np.ndarray:
    """Multiplier ``M_ab = 1 + ρ [g_a = g_b]`` (n, m) of the signal kernel between points of
    trajectories ``ga (n,)`` and ``gb (m,)``: the per-trajectory flow deviation of
    :class:`~ground.motion.dpgp.DPGP` (``track_effect``). Trajectory ``i``'s flow is
    ``f_i = f + g_i`` with ``g_i ~ GP(0, ρ k)`` independent per trajectory, so

        cov(f_i(p), f_j(p')) = k(p, p') (1 + ρ δ_ij).
    """
    ga, gb = np.asarray(ga), np.asarray(gb)
    return 1.0 + rho * (ga[:, None] == gb[None, :])


def kernel_matrix(X: np.ndarray, hyp: np.ndarray, mult: np.ndarray | None = None
                  ) -> np.ndarray:
    """Eq. 3.4 on the training set including the noise term: ``K + σ_n² I`` (n, n); with
    ``mult`` (n, n) the signal part is multiplied elementwise by it
    (:func:`track_effect_factor`)."""
    K = se_kernel(X, X, hyp)
    if mult is not None:
        K *= mult
    return add_to_diagonal(K, hyp[1] ** 2 + JITTER)


def log_marginal_likelihood(
    log_hyp: np.ndarray,
    X: np.ndarray,
    y: np.ndarray,
    eval_gradient: bool = False,
    d2: tuple[np.ndarray, np.ndarray] | None = None,
    mult: np.ndarray | None = None,
) -> float | tuple[float, np.ndarray]:
    """log p(y | X, θ) of one zero-mean GP output and, optionally, its gradient w.r.t.
    ``log θ`` (4,).

    ``X (n, 2)``, ``y (n,)``; ``d2`` = precomputed :func:`sq_diffs` ``(X, X)`` (speed);
    ``mult (n, n)`` multiplies the signal kernel elementwise (:func:`track_effect_factor`;
    every derivative below is of the multiplied kernel, so the gradient is unchanged in form).
    """
    sf, sn, wx, wy = np.exp(log_hyp)
    dx2, dy2 = sq_diffs(X, X) if d2 is None else d2
    n = len(y)
    Ks = sf * sf * np.exp(-0.5 * (dx2 / (wx * wx) + dy2 / (wy * wy)))
    if mult is not None:
        Ks *= mult
    K = Ks.copy()
    add_to_diagonal(K, sn * sn + JITTER)
    try:
        L = chol(K)
    except LinAlgError:
        return (-np.inf, np.zeros(4)) if eval_gradient else -np.inf
    # α = K⁻¹ y
    alpha = cho_solve_lower(L, y)
    # log p = −½ yᵀα − Σ log L_ii − n/2 log 2π
    lml = float(-0.5 * y @ alpha - np.log(np.diag(L)).sum() - 0.5 * n * LOG_2PI)
    if not eval_gradient:
        return lml
    Kinv, info = lapack.dpotri(L, lower=1)
    if info != 0:
        return -np.inf, np.zeros(4)
    # dpotri fills the lower triangle of K⁻¹ (the upper one keeps L's zeros). Every ∂K/∂θ_k
    # is symmetric, so tr(K⁻¹ S) = Σ_ij (2 T − D)_ij S_ij with T = tril(K⁻¹), D its diagonal:
    # the full inverse is never formed.
    Kinv *= 2.0
    add_to_diagonal(Kinv, -0.5 * np.diag(Kinv))
    # W = α αᵀ − K⁻¹ ;  ∂ log p/∂θ_k = ½ tr(W ∂K/∂θ_k)
    W = np.outer(alpha, alpha)
    W -= Kinv
    WK = W * Ks
    g = np.empty(4)
    g[0] = WK.sum()                                   # ∂K/∂log σ_x = 2 K_s
    g[1] = sn * sn * np.trace(W)                      # ∂K/∂log σ_n = 2 σ_n² I
    g[2] = 0.5 * np.sum(WK * dx2) / (wx * wx)         # ∂K/∂log w_x = K_s Δx²/w_x²
    g[3] = 0.5 * np.sum(WK * dy2) / (wy * wy)
    return lml, g


# --------------------------------------------------------------------------------------------
# data-scaled starting values and bounds
# --------------------------------------------------------------------------------------------
def data_scales(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Extent of the positions per axis (2,) and RMS of the derivatives per output (2,),
    floored so degenerate data (one point, a straight vertical line) still gives finite
    scales."""
    ext = (np.ptp(X, axis=0) if len(X) else np.ones(2)).astype(float)
    ext = np.maximum(ext, max(float(ext.max()), 1.0) * 0.05)
    rms = np.sqrt(np.mean(Y * Y, axis=0)) if len(Y) else np.ones(2)
    rms = np.maximum(rms, max(float(rms.max()), 1e-6) * 0.05)
    return ext, rms


def default_bounds(ext: np.ndarray, rms: np.ndarray, d: int) -> np.ndarray:
    """Bounds on ``log θ`` (4, 2) for output ``d`` from the data scales: length scales in
    ``[10⁻³, 10²] × extent``, σ_x in ``[10⁻³, 10²] × rms``, σ_n in ``[10⁻⁴, 10] × rms``."""
    e = float(ext.max())
    r = float(rms[d])
    return np.log(np.array([
        [1e-3 * r, 1e2 * r],
        [1e-4 * r, 1e1 * r],
        [1e-3 * e, 1e2 * e],
        [1e-3 * e, 1e2 * e],
    ]))


def default_starts(ext: np.ndarray, rms: np.ndarray, d: int, n: int) -> np.ndarray:
    """``n`` data-driven starting points on ``log θ`` (n, 4): signal at the derivative RMS,
    noise at 30 % of it, length scales at a fifth, a twentieth and half of the extent."""
    r = float(rms[d])
    fracs = [0.2, 0.05, 0.5, 0.1, 1.0][: max(n, 1)]
    rows = [[r, 0.3 * r, f * ext[0], f * ext[1]] for f in fracs]
    while len(rows) < n:
        rows.append(rows[len(rows) % 5])
    return np.log(np.array(rows[:n]))


@single_threaded
def optimize_output(
    X: np.ndarray,
    y: np.ndarray,
    starts: np.ndarray,
    bounds: np.ndarray,
    maxiter: int = 200,
    mult: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Maximum-likelihood ``log θ`` (4,) of one output by L-BFGS-B with the analytic gradient,
    best of the given starts ``(s, 4)``; returns (log θ, log marginal likelihood).
    ``mult``: see :func:`log_marginal_likelihood`."""
    d2 = sq_diffs(X, X)

    def neg(p: np.ndarray) -> tuple[float, np.ndarray]:
        lml, g = log_marginal_likelihood(p, X, y, True, d2, mult)  # type: ignore[misc]
        if not np.isfinite(lml):
            return 1e25, np.zeros(4)
        return -lml, -g

    best_p, best_f = np.clip(starts[0], bounds[:, 0], bounds[:, 1]), np.inf
    for s in starts:
        s = np.clip(s, bounds[:, 0], bounds[:, 1])
        res = minimize(neg, s, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": maxiter})
        if res.fun < best_f:
            best_p, best_f = res.x, float(res.fun)
    return np.asarray(best_p, dtype=float), -best_f


# --------------------------------------------------------------------------------------------
# predictive quantities given a factorisation (used by FlowFieldGP and DPGP)
# --------------------------------------------------------------------------------------------
@dataclass
class OutputFactor:
    """Cached factorisation of one output: Cholesky ``L`` of ``K + σ_n² I`` (n, n, lower),
    ``alpha = (K + σ_n² I)⁻¹ y`` (n,), natural hyperparameters ``hyp`` (4,)."""

    L: np.ndarray
    alpha: np.ndarray
    hyp: np.ndarray

    @classmethod
    def build(cls, X: np.ndarray, y: np.ndarray, hyp: np.ndarray,
              mult: np.ndarray | None = None) -> OutputFactor:
        return cls.from_kernel(kernel_matrix(X, hyp, mult), y, hyp)

    @classmethod
    def from_kernel(cls, K: np.ndarray, y: np.ndarray, hyp: np.ndarray) -> OutputFactor:
        """Factorise a given ``K + σ_n² I`` (n, n) (overwritten)."""
        L = chol(K)
        return cls(L, cho_solve_lower(L, y), np.asarray(hyp, float))

    def inverse(self) -> np.ndarray:
        """``(K + σ_n² I)⁻¹`` (n, n)."""
        Kinv, _ = lapack.dpotri(self.L, lower=1)
        return np.tril(Kinv) + np.tril(Kinv, -1).T


def predict_output(
    X: np.ndarray, fac: OutputFactor | None, hyp: np.ndarray, Xs: np.ndarray,
    include_noise: bool = False, self_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3.5 for one output: mean (m,) and variance (m,) at ``Xs (m, 2)``.

    ``μ* = k*ᵀ (K + σ_n² I)⁻¹ y``,  ``σ*² = σ_x² − k*ᵀ (K + σ_n² I)⁻¹ k*`` (+ σ_n² if
    ``include_noise``). The thesis writes the variance as the explained part
    ``k*ᵀ K⁻¹ k*``; the predictive variance is the prior variance minus it (R&W eq. 2.26).
    ``fac=None`` means no data: the GP prior (mean 0, variance σ_x²). ``self_scale``
    multiplies the prior variance σ_x² at the query points (``1 + ρ`` for a query trajectory
    that is not in the training set, :func:`track_effect_factor`).
    """
    sf2, sn2 = self_scale * hyp[0] ** 2, hyp[1] ** 2
    if fac is None or len(X) == 0:
        mu = np.zeros(len(Xs))
        var = np.full(len(Xs), sf2)
    else:
        Ks = se_kernel(X, Xs, hyp)                       # (n, m)
        mu = Ks.T @ fac.alpha
        V = tsolve(fac.L, Ks)
        var = np.maximum(sf2 - np.einsum("ij,ij->j", V, V), 0.0)
    return mu, (var + sn2 if include_noise else var)


def se_from_d2(d2: tuple[np.ndarray, np.ndarray], hyp: np.ndarray,
               noise: bool = False) -> np.ndarray:
    """Eq. 3.4 from precomputed :func:`sq_diffs` (so both outputs share them); with
    ``noise`` the (square) matrix gets ``σ_n² + jitter`` on its diagonal."""
    sf, sn, wx, wy = hyp
    K = np.exp(-0.5 * (d2[0] * (1.0 / (wx * wx)) + d2[1] * (1.0 / (wy * wy))))
    K *= sf * sf
    if noise:
        add_to_diagonal(K, sn * sn + JITTER)
    return K


def log_predictive_from_kernels(fac: OutputFactor, Ks: np.ndarray, Kqq: np.ndarray,
                                yq: np.ndarray, joint: bool) -> float:
    """The log predictive density of ``yq (m,)`` given a factorised training set, from the
    cross-kernel ``Ks (n, m)`` and the query kernel with noise ``Kqq (m, m)``: jointly
    (:func:`joint_log_predictive`) or pointwise (:func:`marginal_log_predictive`)."""
    m = len(yq)
    V = tsolve(fac.L, Ks)
    r = yq - Ks.T @ fac.alpha
    if not joint:
        var = np.maximum(np.diag(Kqq) - JITTER - np.einsum("ij,ij->j", V, V), 1e-300)
        return float(-0.5 * np.sum(r * r / var + np.log(var)) - 0.5 * m * LOG_2PI)
    S = Kqq - V.T @ V
    try:
        Ls = chol(S)
    except LinAlgError:
        add_to_diagonal(S, 1e-6 * (fac.hyp[1] ** 2 + fac.hyp[0] ** 2))
        Ls = chol(S)
    z = tsolve(Ls, r)
    return float(-0.5 * z @ z - np.log(np.diag(Ls)).sum() - 0.5 * m * LOG_2PI)


def marginal_log_predictive(
    X: np.ndarray, fac: OutputFactor | None, hyp: np.ndarray, Xq: np.ndarray, yq: np.ndarray,
    self_scale: float = 1.0,
) -> float:
    """Σ_t log N(yq_t; μ_t, σ_t² + σ_n²): the product over the query points of the
    *pointwise* predictive densities of eq. 3.5 given the training data (``fac``; ``None`` =
    GP prior, where it reduces to N(0, σ_x² + σ_n²) per point)."""
    mu, var = predict_output(X, fac, hyp, Xq, include_noise=True, self_scale=self_scale)
    r = yq - mu
    return float(-0.5 * np.sum(r * r / var + np.log(var)) - 0.5 * len(yq) * LOG_2PI)


def joint_log_predictive(
    X: np.ndarray, fac: OutputFactor | None, hyp: np.ndarray, Xq: np.ndarray, yq: np.ndarray,
    self_scale: float = 1.0,
) -> float:
    """log N(yq; μ, Σ) of the query targets ``yq (m,)`` at ``Xq (m, 2)`` *jointly*, given the
    training data (``fac``) — the chain-rule product of eq. 3.3 (each derivative conditioned
    on the pattern's trajectories and on the query trajectory's own earlier points).

    ``Σ = K** + σ_n² I − Vᵀ V`` with ``V = L⁻¹ K(X, Xq)``; with no data ``Σ = K** + σ_n² I``
    (the GP prior predictive used by eq. 3.9). ``self_scale`` multiplies the signal part of
    ``K**`` (``1 + ρ``: the query is one trajectory not in the training set, whose own flow
    deviation correlates its points, :func:`track_effect_factor`).
    """
    m = len(yq)
    Kqq = kernel_matrix(Xq, hyp, None if self_scale == 1.0 else np.full((m, m), self_scale))
    if fac is None or len(X) == 0:
        r, S = yq, Kqq
    else:
        Ks = se_kernel(X, Xq, hyp)
        V = tsolve(fac.L, Ks)
        # μ = Vᵀ L⁻¹ y = K*ᵀ α
        r = yq - Ks.T @ fac.alpha
        S = Kqq - V.T @ V
    try:
        Ls = chol(S)
    except LinAlgError:
        add_to_diagonal(S, 1e-6 * (hyp[1] ** 2 + hyp[0] ** 2))
        Ls = chol(S)
    z = tsolve(Ls, r)
    return float(-0.5 * z @ z - np.log(np.diag(Ls)).sum() - 0.5 * m * LOG_2PI)


def prior_log_predictive_batch(Xq: np.ndarray, yq: np.ndarray, hyps: np.ndarray,
                               self_scale: float = 1.0, joint: bool = True) -> np.ndarray:
    """The GP *prior* predictive log density of one output ``yq (m,)`` at ``Xq (m, 2)`` under
    each of ``S`` hyperparameter vectors ``hyps (S, 4)`` at once (the Monte Carlo terms of
    eq. 3.9): ``(S,)``. Equal to :func:`joint_log_predictive` (``joint``) or
    :func:`marginal_log_predictive` with ``fac=None``, draw by draw:

        joint:     log N(yq; 0, s K_h + (σ_n,h² + jitter) I),  K_h of eq. 3.4 (m, m)
        marginal:  Σ_t log N(yq_t; 0, s σ_x,h² + σ_n,h²)

    with ``s = self_scale``. One batched Cholesky of the (S, m, m) stack replaces S calls
    (the per-draw path is kept for a stack that fails to factorise)."""
    hyps = np.asarray(hyps, float).reshape(-1, 4)
    S, m = len(hyps), len(yq)
    if m == 0:
        return np.zeros(S)
    sf2, sn2 = hyps[:, 0] ** 2, hyps[:, 1] ** 2
    if not joint:
        var = self_scale * sf2 + sn2
        return -0.5 * (float(yq @ yq) / var + m * np.log(var)) - 0.5 * m * LOG_2PI
    dx2, dy2 = sq_diffs(Xq, Xq)
    iw = 1.0 / hyps[:, 2:] ** 2                                     # (S, 2)
    # K_h = s σ_x² exp(−Δx²/(2w_x²) − Δy²/(2w_y²)) + (σ_n² + jitter) I       (S, m, m)
    K = np.exp(-0.5 * (dx2[None] * iw[:, 0, None, None] + dy2[None] * iw[:, 1, None, None]))
    K *= (self_scale * sf2)[:, None, None]
    ii = np.arange(m)
    K[:, ii, ii] += (sn2 + JITTER)[:, None]
    try:
        L = np.linalg.cholesky(K)
    except np.linalg.LinAlgError:
        return np.array([joint_log_predictive(Xq, None, h, Xq, yq, self_scale)
                         for h in hyps])
    # log N = −½ |L⁻¹ y|² − Σ log diag L − (m/2) log 2π
    z = np.linalg.solve(L, np.broadcast_to(yq, (S, m))[..., None])[..., 0]
    return (-0.5 * np.einsum("sm,sm->s", z, z)
            - np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1) - 0.5 * m * LOG_2PI)


STACK_ELEMENTS = 2_000_000   # kernel entries per chunk of prior_log_predictive_stack


def prior_log_predictive_stack(Xq: np.ndarray, yq: np.ndarray, hyps: np.ndarray,
                               self_scale: float = 1.0, joint: bool = True) -> np.ndarray:
    """The GP prior predictive log density of one output ``yq (m,)`` at ``Xq (m, 2)`` under
    each of ``P`` hyperparameter vectors ``hyps (P, 4)`` (one per motion pattern): ``(P,)``,
    the same numbers as :func:`joint_log_predictive` (``joint``) or
    :func:`marginal_log_predictive` with ``fac=None`` called pattern by pattern::

        joint:     log N(yq; 0, s K_p + (σ_n,p² + jitter) I),  K_p of eq. 3.4
        marginal:  Σ_t log N(yq_t; 0, s σ_x,p² + σ_n,p²)

    The kernel matrices are built as one ``(P, m, m)`` stack (in chunks of at most
    ``STACK_ELEMENTS`` entries) with the operations of :func:`kernel_matrix`; each is then
    factorised by the same LAPACK call. Unlike :func:`prior_log_predictive_batch` this
    reproduces the per-pattern results bit for bit (the likelihoods of eq. 3.3 for patterns
    too far from a query to condition on it, where the sampler's choices must not change)."""
    hyps = np.asarray(hyps, float).reshape(-1, 4)
    P, m = len(hyps), len(yq)
    out = np.empty(P)
    if not joint:
        for k, h in enumerate(hyps):
            var = np.full(m, self_scale * h[0] ** 2) + h[1] ** 2
            out[k] = float(-0.5 * np.sum(yq * yq / var + np.log(var)) - 0.5 * m * LOG_2PI)
        return out
    dx2, dy2 = sq_diffs(Xq, Xq)
    step = max(1, STACK_ELEMENTS // max(m * m, 1))
    for a in range(0, P, step):
        h = hyps[a:a + step]
        sf, sn, wx, wy = (h[:, j, None, None] for j in range(4))
        # K_p = σ_x² exp(−Δx²/(2w_x²) − Δy²/(2w_y²)) (× s) + (σ_n² + jitter) I
        K = sf * sf * np.exp(-0.5 * (dx2[None] / (wx * wx) + dy2[None] / (wy * wy)))
        if self_scale != 1.0:
            K *= self_scale
        add_to_diagonal(K, h[:, 1] ** 2 + JITTER)
        for k in range(len(h)):
            try:
                Ls = chol(K[k])
            except LinAlgError:
                out[a + k] = joint_log_predictive(Xq, None, h[k], Xq, yq, self_scale)
                continue
            z = tsolve(Ls, yq)
            out[a + k] = float(-0.5 * z @ z - np.log(np.diag(Ls)).sum() - 0.5 * m * LOG_2PI)
    return out


# --------------------------------------------------------------------------------------------
# the estimator
# --------------------------------------------------------------------------------------------
class FlowFieldGP:
    """GP flow field of one motion pattern (§3.1.1): position (x, y) → (Δx/Δt, Δy/Δt).

    Parameters
    ----------
    hyperparameters : (2, 4) array or None
        Natural ``(σ_x, σ_n, w_x, w_y)`` per output (rows: Δx/Δt, Δy/Δt). Used as given when
        ``optimize=False`` and as the first optimiser start otherwise.
    optimize : bool
        Set hyperparameters to maximum likelihood in :meth:`fit` (§3.2.2).
    n_restarts : int
        Number of L-BFGS-B starts per output (data-driven, see :func:`default_starts`).
    bounds : (2, 4, 2) array or None
        Bounds on ``log θ``; default :func:`default_bounds` from the data scales.

    Attributes
    ----------
    hyperparameters_ : (2, 4) natural hyperparameters after :meth:`fit`.
    log_marginal_likelihood_ : float, summed over both outputs.
    X_, Y_ : (n, 2) training positions and derivatives.
    """

    def __init__(self, hyperparameters: np.ndarray | None = None, optimize: bool = True,
                 n_restarts: int = 2, bounds: np.ndarray | None = None,
                 maxiter: int = 200) -> None:
        self.hyperparameters = hyperparameters
        self.optimize = optimize
        self.n_restarts = n_restarts
        self.bounds = bounds
        self.maxiter = maxiter

    # -- fitting ---------------------------------------------------------------------------
    @single_threaded
    def fit(self, X: np.ndarray, Y: np.ndarray) -> FlowFieldGP:
        """Fit to positions ``X (n, 2)`` and derivatives ``Y (n, 2)``."""
        X = np.asarray(X, float).reshape(-1, 2)
        Y = np.asarray(Y, float).reshape(-1, 2)
        if len(X) != len(Y):
            raise ValueError(f"X has {len(X)} rows but Y has {len(Y)}")
        if self.n_restarts < 1:
            raise ValueError("n_restarts must be >= 1")
        ext, rms = data_scales(X, Y)
        hyp = np.empty((2, 4))
        lml = 0.0
        for d in range(2):
            if self.optimize and len(X) > 0:
                b = (default_bounds(ext, rms, d) if self.bounds is None
                     else np.asarray(self.bounds, float)[d])
                starts = default_starts(ext, rms, d, self.n_restarts)
                if self.hyperparameters is not None:
                    starts = np.vstack([np.log(np.asarray(self.hyperparameters, float)[d]),
                                        starts])[: self.n_restarts]
                p, l_d = optimize_output(X, Y[:, d], starts, b, self.maxiter)
                hyp[d] = np.exp(p)
                lml += l_d
            else:
                if self.hyperparameters is None:
                    hyp[d] = np.exp(default_starts(ext, rms, d, 1)[0])
                else:
                    hyp[d] = np.asarray(self.hyperparameters, float)[d]
        self.hyperparameters_ = hyp
        self._set_data(X, Y)
        if not self.optimize:
            lml = self.log_marginal_likelihood()
        self.log_marginal_likelihood_ = float(lml)
        return self

    def _set_data(self, X: np.ndarray, Y: np.ndarray) -> None:
        self.X_, self.Y_ = X, Y
        self._fac = ([OutputFactor.build(X, Y[:, d], self.hyperparameters_[d]) for d in range(2)]
                     if len(X) else [None, None])

    @single_threaded
    def condition(self, X: np.ndarray, Y: np.ndarray,
                  hyperparameters: np.ndarray) -> FlowFieldGP:
        """Condition on data with fixed hyperparameters (2, 4) (no optimisation)."""
        self.hyperparameters_ = np.asarray(hyperparameters, float).reshape(2, 4)
        self._set_data(np.asarray(X, float).reshape(-1, 2), np.asarray(Y, float).reshape(-1, 2))
        self.log_marginal_likelihood_ = self.log_marginal_likelihood()
        return self

    @single_threaded
    def add_points(self, X_new: np.ndarray, Y_new: np.ndarray) -> FlowFieldGP:
        """Append data with the hyperparameters fixed by a block Cholesky update, O(n² k)::

            L' = [[L, 0], [Bᵀ, chol(K₂₂ − Bᵀ B)]],  B = L⁻¹ K₁₂
        """
        X_new = np.asarray(X_new, float).reshape(-1, 2)
        Y_new = np.asarray(Y_new, float).reshape(-1, 2)
        if len(self.X_) == 0:
            self._set_data(X_new, Y_new)
            return self
        X = np.vstack([self.X_, X_new])
        Y = np.vstack([self.Y_, Y_new])
        facs = []
        for d in range(2):
            f = self._fac[d]
            hyp = self.hyperparameters_[d]
            K12 = se_kernel(self.X_, X_new, hyp)
            B = tsolve(f.L, K12)
            C = kernel_matrix(X_new, hyp) - B.T @ B
            L22 = chol(C)
            n, k = len(self.X_), len(X_new)
            L = np.zeros((n + k, n + k))
            L[:n, :n] = f.L
            L[n:, :n] = B.T
            L[n:, n:] = L22
            facs.append(OutputFactor(L, cho_solve_lower(L, Y[:, d]), hyp))
        self.X_, self.Y_, self._fac = X, Y, facs
        return self

    # -- queries ---------------------------------------------------------------------------
    @single_threaded
    def log_marginal_likelihood(self, log_hyperparameters: np.ndarray | None = None,
                                eval_gradient: bool = False):
        """Summed log marginal likelihood of both outputs at ``log θ (2, 4)`` (default: the
        fitted ones); with ``eval_gradient`` also the gradient (2, 4)."""
        lh = (np.log(self.hyperparameters_) if log_hyperparameters is None
              else np.asarray(log_hyperparameters, float).reshape(2, 4))
        d2 = sq_diffs(self.X_, self.X_)
        out = [log_marginal_likelihood(lh[d], self.X_, self.Y_[:, d], eval_gradient, d2)
               for d in range(2)]
        if not eval_gradient:
            return float(sum(out))  # type: ignore[arg-type]
        return float(sum(o[0] for o in out)), np.vstack([o[1] for o in out])  # type: ignore

    @single_threaded
    def predict(self, Xs: np.ndarray, return_var: bool = True,
                include_noise: bool = False):
        """Eq. 3.5 at ``Xs (m, 2)``: mean (m, 2) and, if ``return_var``, variance (m, 2)
        (latent flow; plus σ_n² if ``include_noise``)."""
        Xs = np.asarray(Xs, float).reshape(-1, 2)
        mus, vs = [], []
        for d in range(2):
            mu, v = predict_output(self.X_, self._fac[d], self.hyperparameters_[d], Xs,
                                   include_noise)
            mus.append(mu)
            vs.append(v)
        mean = np.column_stack(mus)
        return (mean, np.column_stack(vs)) if return_var else mean

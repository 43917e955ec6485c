"""The new-pattern prediction that falls back on the target's own motion.

Eq. 3.9 gives the probability that a target follows *none* of the learned patterns (the DP's
α term of eq. 3.8). The thesis predicts that term from the GP prior, whose mean is zero
(eq. 3.4): away from the target's few own tuples the flow reverts to zero and the predicted
target drifts to a stop. Kestrel (deviation, ``prediction.new_pattern_mean="velocity"``) gives
the unknown pattern's flow a constant mean function instead, estimated from the history:
the GP with explicit basis functions of Rasmussen & Williams (2006, §2.7), one constant
basis ``h(x) = 1`` per output, coefficient ``β`` under a vague prior. For the history's last
derivatives ``y (n,)`` at positions ``X`` (one output) and ``K_y = K(X, X) + σ_n² I`` with the
new pattern's prior-median hyperparameters (R&W eqs. 2.41–2.42, ``B⁻¹ → 0``):

    β̄      = (1ᵀ K_y⁻¹ 1)⁻¹ 1ᵀ K_y⁻¹ y                 (the GLS mean of the derivatives)
    f̄(x*)  = β̄ + k*ᵀ K_y⁻¹ (y − β̄ 1)
    V(x*)  = k** − k*ᵀ K_y⁻¹ k* + r(x*)² (1ᵀ K_y⁻¹ 1)⁻¹,   r = 1 − 1ᵀ K_y⁻¹ k*

So the flow is the constant β̄ (the target's observed velocity, weighted by how independent
the tuples are) plus a zero-mean GP on the residuals ``y − β̄``; far from the history it
continues at β̄ — constant velocity — instead of stopping. Propagation is the moment matching
of :mod:`ground.motion.moment_matching` for the residual GP with the constant added to every
step's mean (a constant shifts ``m`` only, not ``S`` or ``C``). The coefficient's variance
``(1ᵀ K_y⁻¹ 1)⁻¹`` is an error of the velocity that persists along the path, so (with
``r ≤ 1``, its value far from the history, an upper bound) it enters as ``t² Var β̄`` next to
the persistent noise ``t² σ_n²`` of :mod:`ground.motion.dpgp.prediction`.

Evidence of the new-pattern term on the recent window (:mod:`ground.motion.dpgp.recent`).
The mixture weight of the term is the posterior probability that the target's *recent*
derivatives ``y_w`` (those of the last ``prediction.weight_window`` fixes, at ``X_w``) come
from "its own velocity continues" rather than from a learned pattern. The term's hypothesis is the
constant-mean GP above, whose coefficient is not vague here but carries what the history
*before* the window (the context ``X_c, y_c``) says about the velocity: its eq. 2.42
posterior ``β ~ N(β̄_c, V_c)`` with ``V_c = (1ᵀ K_c⁻¹ 1)⁻¹`` (no context: the prior
``N(0, σ_f²)``, eq. 3.9's zero-mean prior with its σ_f² as the coefficient's spread). With
``y_w = β 1 + g(X_w) + ε`` and β integrated out (R&W eq. 2.39 with ``b = β̄_c``, ``B = V_c``):

    log p(y_w | new, y_c) = log N(y_w; β̄_c 1, K_w + σ_n² I + V_c 11ᵀ)        (eq. F.1)

per output, summed over the two outputs. The residual GP is *not* conditioned on the context
(as the learned patterns' window likelihoods are not conditioned on the target's own earlier
tuples): the context enters only through the velocity it implies, so the term is scored on
how well the observed velocity carried forward explains the recent derivatives.
"""

from __future__ import annotations

import numpy as np

from ground.motion.gp import se_kernel
from ground.motion.moment_matching import PatternSupport, output_moments


def constant_mean(X: np.ndarray, Y: np.ndarray, hyp: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """R&W eq. 2.42 with a vague prior: the GLS constant mean ``β̄ (2,)`` of the history's
    derivatives ``Y (n, 2)`` at ``X (n, 2)`` and its variance ``(1ᵀ K_y⁻¹ 1)⁻¹ (2,)``, per
    output with hyperparameters ``hyp (2, 4)`` = (σ_f, σ_n, w_x, w_y). With no tuple: zero
    mean, the prior variance σ_f² (no information about the velocity)."""
    hyp = np.asarray(hyp, float).reshape(2, 4)
    if len(X) == 0:
        return np.zeros(2), hyp[:, 0] ** 2
    beta = np.empty(2)
    var = np.empty(2)
    ones = np.ones(len(X))
    for a in range(2):
        # K_y = K(X, X) + σ_n² I
        Ky = se_kernel(X, X, hyp[a]) + hyp[a, 1] ** 2 * np.eye(len(X))
        kinv1 = np.linalg.solve(Ky, ones)
        # (1ᵀ K_y⁻¹ 1)⁻¹ and β̄ = (1ᵀ K_y⁻¹ 1)⁻¹ 1ᵀ K_y⁻¹ y
        var[a] = 1.0 / float(ones @ kinv1)
        beta[a] = var[a] * float(kinv1 @ Y[:, a])
    return beta, var


def window_log_evidence(context: tuple[np.ndarray, np.ndarray],
                        window: tuple[np.ndarray, np.ndarray], hyp: np.ndarray) -> float:
    """Eq. F.1 of the module docstring: log p(y_w | new pattern, context) of the window's
    derivatives ``window = (X_w, Y_w) (m, 2)`` given the context tuples ``context = (X_c,
    Y_c)`` (possibly empty), both outputs, hyperparameters ``hyp (2, 4)``. 0 for an empty
    window. O(n_c³ + m³)."""
    Xw, Yw = (np.asarray(a, float).reshape(-1, 2) for a in window)
    if len(Xw) == 0:
        return 0.0
    hyp = np.asarray(hyp, float).reshape(2, 4)
    beta, vbeta = constant_mean(*(np.asarray(a, float).reshape(-1, 2) for a in context), hyp)
    m = len(Xw)
    tot = 0.0
    for a in range(2):
        # C = K_w + σ_n² I + V_c 11ᵀ
        C = se_kernel(Xw, Xw, hyp[a]) + hyp[a, 1] ** 2 * np.eye(m) + vbeta[a]
        L = np.linalg.cholesky(C)
        u = np.linalg.solve(L, Yw[:, a] - beta[a])
        # log N(y; β̄ 1, C) = −½ |L⁻¹(y − β̄)|² − Σ log diag L − m/2 log 2π
        tot += float(-0.5 * u @ u - np.log(np.diag(L)).sum() - 0.5 * m * np.log(2 * np.pi))
    return tot


def propagate_velocity_prior(x0: np.ndarray, X: np.ndarray, Y: np.ndarray,
                             hyp: np.ndarray, dts: np.ndarray, include_noise: bool
                             ) -> tuple[np.ndarray, np.ndarray]:
    """The new pattern's prediction from the last point ``x0 (2,)`` over steps ``dts (L,)``:
    flow = β̄ + residual GP conditioned on the history tuples ``X, Y (n, 2)`` (module
    docstring); ``x ← x + f(x) Δt`` moment-matched. Returns means (L, 2), covs (L, 2, 2)."""
    X = np.asarray(X, float).reshape(-1, 2)
    Y = np.asarray(Y, float).reshape(-1, 2)
    beta, vbeta = constant_mean(X, Y, hyp)
    sup = PatternSupport.build(X, Y - beta, hyp)
    L = len(dts)
    means = np.empty((L, 2))
    covs = np.empty((L, 2, 2))
    mu = np.asarray(x0, float).reshape(2).copy()
    S = np.zeros((2, 2))
    for k in range(L):
        m, V, C = output_moments(mu, S, sup, include_noise=False)
        dtk = float(dts[k])
        # μ' = μ + Δt (β̄ + m_g);  Σ' = Σ + Δt² V_g + Δt (C + Cᵀ)
        mu = mu + dtk * (beta + m)
        S = S + dtk * dtk * V + dtk * (C + C.T)
        S = 0.5 * (S + S.T)
        means[k], covs[k] = mu, S
    # the velocity error (and with noise, the target's own offset) persist: + t² Var
    elapsed2 = np.cumsum(np.asarray(dts, float)) ** 2
    persist = vbeta + (hyp[:, 1] ** 2 if include_noise else 0.0)
    covs[:, 0, 0] += elapsed2 * persist[0]
    covs[:, 1, 1] += elapsed2 * persist[1]
    return means, covs

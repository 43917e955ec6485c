"""Multi-step prediction through a GP flow field with Gaussian inputs (thesis §3.1.1,
"Estimating Future Trajectories"): the exact-moment approximation of Girard et al. (2003)
and Deisenroth et al. (2009, PILCO), for the squared-exponential kernel of eq. 3.4.

Given a position ``x ~ N(μ, Σ)`` (2,), (2, 2) and a pattern's two independent GPs
``f_a(x)`` with ``β_a = (K_a + σ_n² I)⁻¹ y_a`` and ``Λ_a = diag(w_x², w_y²)``, the output
``f(x)`` has exactly these first two moments (Deisenroth 2009 §3; ``ν_i = x_i − μ``):

    q_a,i   = σ_a² |Σ Λ_a⁻¹ + I|^(−½) exp(−½ ν_iᵀ (Σ + Λ_a)⁻¹ ν_i)
    m_a     = β_aᵀ q_a
    Q_ab,ij = k_a(x_i, μ) k_b(x_j, μ) |R|^(−½) exp(½ z_ijᵀ R⁻¹ Σ z_ij),
              R = Σ (Λ_a⁻¹ + Λ_b⁻¹) + I,  z_ij = Λ_a⁻¹ ν_i + Λ_b⁻¹ ν_j
    S_ab    = β_aᵀ Q_ab β_b − m_a m_b + δ_ab (σ_a² − tr(K_a⁻¹ Q_aa)) [+ δ_ab σ_n,a²]
    C_a     = cov(x, f_a) = Σ (Σ + Λ_a)⁻¹ Σ_i β_a,i q_a,i ν_i

and the state update of §3.1.1, ``x_{k+1} = x_k + f(x_k) Δt``, is matched to a Gaussian with

    μ' = μ + m Δt,     Σ' = Σ + Δt² S + Δt (C + Cᵀ).

One GP query per step: L steps cost L queries (the thesis's point versus sampling, which
needs N·L). With Σ = 0 the moments reduce to the GP posterior of eq. 3.5 (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ground.motion.gp import OutputFactor, se_kernel

# Support points whose squared Mahalanobis distance to the input (under Σ + Λ/2) exceeds
# this contribute less than e^(−PRUNE/2) ≈ 2e-9 of a kernel value and are skipped.
PRUNE_D2 = 40.0


@dataclass
class PatternSupport:
    """What moment matching needs of one pattern, precomputed once per hyperparameter
    setting: support positions ``X (n, 2)``, natural hyperparameters ``hyp (2, 4)``,
    ``beta (2, n)`` = (K_a + σ_n² I)⁻¹ y_a and ``Kinv (2, n, n)``."""

    X: np.ndarray
    hyp: np.ndarray
    beta: np.ndarray
    Kinv: np.ndarray
    Y: np.ndarray | None = None

    @classmethod
    def build(cls, X: np.ndarray, Y: np.ndarray, hyp: np.ndarray) -> PatternSupport:
        X = np.asarray(X, float).reshape(-1, 2)
        hyp = np.asarray(hyp, float).reshape(2, 4)
        Y = np.asarray(Y, float).reshape(-1, 2)
        if len(X) == 0:
            return cls(X, hyp, np.zeros((2, 0)), np.zeros((2, 0, 0)), Y)
        facs = [OutputFactor.build(X, Y[:, a], hyp[a]) for a in range(2)]
        return cls(X, hyp, np.vstack([f.alpha for f in facs]),
                   np.stack([f.inverse() for f in facs]), Y)

    def with_points(self, X: np.ndarray, Y: np.ndarray) -> PatternSupport:
        """A support that also conditions on extra tuples ``X, Y (k, 2)`` (same
        hyperparameters), e.g. the target's own recent derivatives."""
        if len(X) == 0:
            return self
        Y0 = self.Y if self.Y is not None else np.zeros((0, 2))
        return PatternSupport.build(np.vstack([self.X, X]), np.vstack([Y0, Y]), self.hyp)

    def predict(self, Xs: np.ndarray, include_noise: bool = False
                ) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 3.5 at ``Xs (m, 2)`` from the cached β and K⁻¹: mean, var (m, 2)."""
        Xs = np.asarray(Xs, float).reshape(-1, 2)
        mean = np.empty((len(Xs), 2))
        var = np.empty((len(Xs), 2))
        for a in range(2):
            h = self.hyp[a]
            if len(self.X) == 0:
                mean[:, a], var[:, a] = 0.0, h[0] ** 2
            else:
                Ks = se_kernel(self.X, Xs, h)
                mean[:, a] = Ks.T @ self.beta[a]
                var[:, a] = np.maximum(
                    h[0] ** 2 - np.sum(Ks * (self.Kinv[a] @ Ks), axis=0), 0.0)
            if include_noise:
                var[:, a] += h[1] ** 2
        return mean, var


_PAIRS_A = np.array([0, 1, 0])
_PAIRS_B = np.array([0, 1, 1])


def output_moments(mu: np.ndarray, S: np.ndarray, sup: PatternSupport,
                   include_noise: bool = True
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact mean ``m (2,)``, covariance ``V (2, 2)`` of ``f(x)`` and cross-covariance
    ``C (2, 2) = cov(x, f(x))`` for ``x ~ N(mu, S)`` (formulas in the module docstring).

    The 2 × 2 algebra is written out in closed form and the two outputs, and the three output
    pairs (a, b) ∈ {(0,0), (1,1), (0,1)} of ``Q_ab``, are stacked into arrays (speed)."""
    hyp = sup.hyp
    sf2 = hyp[:, 0] ** 2
    sn2 = hyp[:, 1] ** 2 if include_noise else np.zeros(2)
    if len(sup.X) == 0:
        return np.zeros(2), np.diag(sf2 + sn2), np.zeros((2, 2))
    s00, s01, s11 = float(S[0, 0]), float(0.5 * (S[0, 1] + S[1, 0])), float(S[1, 1])
    lam = hyp[:, 2:] ** 2                                         # Λ_a diagonals (2, 2)
    nx = sup.X[:, 0] - mu[0]
    ny = sup.X[:, 1] - mu[1]
    # prune support points that cannot contribute (under Σ + Λ_a/2 for either output)
    h0 = s00 + 0.5 * lam[:, 0:1]
    h1 = s11 + 0.5 * lam[:, 1:2]
    d2 = (h1 * nx * nx - 2.0 * s01 * nx * ny + h0 * ny * ny) / (h0 * h1 - s01 * s01)
    keep = (d2 < PRUNE_D2).any(axis=0)
    beta, Kinv = sup.beta, sup.Kinv
    if not keep.all():
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            return np.zeros(2), np.diag(sf2 + sn2), np.zeros((2, 2))
        nx, ny, beta = nx[idx], ny[idx], beta[:, idx]
        Kinv = Kinv[:, idx][:, :, idx]
    iL = 1.0 / lam                                                # (2, 2)
    # log k_a(x_i, μ) = log σ_a² − ½ νᵀ Λ_a⁻¹ ν                    (2, n)
    logk = np.log(sf2)[:, None] - 0.5 * (iL[:, 0:1] * nx * nx + iL[:, 1:2] * ny * ny)
    if s00 == 0.0 and s11 == 0.0 and s01 == 0.0:
        # deterministic input: the moments are the GP posterior of eq. 3.5
        k = np.exp(logk)
        m = np.einsum("an,an->a", beta, k)
        V = np.zeros((2, 2))
        for a in range(2):
            V[a, a] = sf2[a] - float(k[a] @ Kinv[a] @ k[a]) + sn2[a]
        V[0, 0], V[1, 1] = max(V[0, 0], 0.0), max(V[1, 1], 0.0)
        return m, V, np.zeros((2, 2))
    B00 = s00 + lam[:, 0]
    B11 = s11 + lam[:, 1]
    detB = B00 * B11 - s01 * s01                                  # |Σ + Λ_a|, (2,)
    quad = (B11[:, None] * nx * nx - 2.0 * s01 * nx * ny + B00[:, None] * ny * ny) / detB[:,
                                                                                          None]
    # q_a,i = σ_a² |ΣΛ_a⁻¹ + I|^(−½) exp(−½ νᵀ(Σ + Λ_a)⁻¹ν),  |ΣΛ⁻¹ + I| = |Σ + Λ| / |Λ|
    q = (sf2 * np.sqrt(lam[:, 0] * lam[:, 1] / detB))[:, None] * np.exp(-0.5 * quad)
    bq = beta * q
    m = bq.sum(axis=1)
    # C_a = Σ (Σ + Λ_a)⁻¹ Σ_i β_i q_i ν_i
    vx, vy = bq @ nx, bq @ ny
    wx = (B11 * vx - s01 * vy) / detB
    wy = (-s01 * vx + B00 * vy) / detB
    C = np.vstack([s00 * wx + s01 * wy, s01 * wx + s11 * wy])
    # Q_ab for the pairs (0,0), (1,1), (0,1)
    ia, ib = iL[_PAIRS_A], iL[_PAIRS_B]                           # (3, 2)
    d0, d1 = ia[:, 0] + ib[:, 0], ia[:, 1] + ib[:, 1]
    # R = Σ diag(Λ_a⁻¹ + Λ_b⁻¹) + I ;  T = R⁻¹ Σ (symmetric)
    r00, r01, r10, r11 = s00 * d0 + 1.0, s01 * d1, s01 * d0, s11 * d1 + 1.0
    detR = r00 * r11 - r01 * r10
    t00 = ((r11 * s00 - r01 * s01) / detR)[:, None]
    t01 = (0.5 * ((r11 * s01 - r01 * s11) + (-r10 * s00 + r00 * s01)) / detR)[:, None]
    t11 = ((-r10 * s01 + r00 * s11) / detR)[:, None]
    ax, ay = ia[:, 0:1] * nx, ia[:, 1:2] * ny                     # (3, n)
    bx, by = ib[:, 0:1] * nx, ib[:, 1:2] * ny
    # ½ zᵀTz = ½ aᵀTa + ½ bᵀTb + aᵀ T b
    ea = logk[_PAIRS_A] + 0.5 * (t00 * ax * ax + 2.0 * t01 * ax * ay + t11 * ay * ay)
    eb = logk[_PAIRS_B] + 0.5 * (t00 * bx * bx + 2.0 * t01 * bx * by + t11 * by * by)
    ux, uy = t00 * ax + t01 * ay, t01 * ax + t11 * ay
    E = ea[:, :, None] + eb[:, None, :]
    E += ux[:, :, None] * bx[:, None, :]
    E += uy[:, :, None] * by[:, None, :]
    Q = np.exp(E, out=E)
    Q *= (1.0 / np.sqrt(detR))[:, None, None]
    Qb = np.matmul(Q, beta[_PAIRS_B][:, :, None])[:, :, 0]        # (3, n)
    bqb = (beta[_PAIRS_A] * Qb).sum(axis=1)
    tr = (Kinv.reshape(2, -1) * Q[:2].reshape(2, -1)).sum(axis=1)
    v00 = bqb[0] - m[0] * m[0] + sf2[0] - tr[0] + sn2[0]
    v11 = bqb[1] - m[1] * m[1] + sf2[1] - tr[1] + sn2[1]
    v01 = bqb[2] - m[0] * m[1]
    V = np.array([[max(v00, 0.0), v01], [v01, max(v11, 0.0)]])
    return m, V, C


def step(mu: np.ndarray, S: np.ndarray, sup: PatternSupport, dt: float,
         include_noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """One moment-matched step ``x' = x + f(x) Δt``: returns (μ' (2,), Σ' (2, 2))."""
    m, V, C = output_moments(mu, S, sup, include_noise)
    mu2 = mu + dt * m
    # Σ' = Σ + Δt² V + Δt (C + Cᵀ)
    S2 = S + dt * dt * V + dt * (C + C.T)
    S2 = 0.5 * (S2 + S2.T)
    return mu2, S2


def propagate_pattern(mu0: np.ndarray, S0: np.ndarray, sup: PatternSupport,
                      dts: np.ndarray, include_noise: bool = True
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched propagation over step sizes ``dts (L,)``: means (L, 2), covs (L, 2, 2)
    after each step."""
    L = len(dts)
    means = np.empty((L, 2))
    covs = np.empty((L, 2, 2))
    mu, S = np.asarray(mu0, float), np.asarray(S0, float)
    for k in range(L):
        mu, S = step(mu, S, sup, float(dts[k]), include_noise)
        means[k], covs[k] = mu, S
    return means, covs


def mix_gaussians(weights: np.ndarray, means: np.ndarray, covs: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Moment-match a mixture: weights (K,), means (K, L, 2), covs (K, L, 2, 2) →
    mean (L, 2) and cov (L, 2, 2):  μ = Σ w_j μ_j,  Σ = Σ w_j (Σ_j + μ_j μ_jᵀ) − μ μᵀ."""
    w = np.asarray(weights, float)
    w = w / w.sum()
    mean = np.einsum("k,kld->ld", w, means)
    second = np.einsum("k,klde->lde", w, covs + means[..., :, None] * means[..., None, :])
    cov = second - mean[:, :, None] * mean[:, None, :]
    return mean, 0.5 * (cov + np.swapaxes(cov, 1, 2))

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

from ground.motion import moment_matching_kernels as kernels
from ground.motion.gp import OutputFactor, se_kernel, track_effect_factor

# Support points whose squared Mahalanobis distance to the input (under Σ + Λ/2) exceeds
# this contribute less than e^(−PRUNE/2) ≈ 2e-9 of a kernel value and are skipped.
PRUNE_D2 = 40.0


@dataclass
class PatternSupport:
    """What moment matching needs of one pattern, precomputed once per hyperparameter
    setting: support positions ``X (n, 2)``, natural hyperparameters ``hyp (2, 4)``,
    ``beta (2, n)`` = (K_a + σ_n² I)⁻¹ y_a and ``Kinv (2, n, n)``.

    With ``groups (n,)`` (the trajectory of each point) and ``rho`` > 0 the training kernel
    carries the per-trajectory flow deviation of :class:`~ground.motion.dpgp.DPGP`
    (signal × (1 + ρ) within a trajectory) and the support describes the flow
    ``f_* = f + g_*`` of a *new* trajectory ``*``: its prior variance is (1 + ρ) σ²
    (``self_scale``) and, if some support points are its own (``self_group``, e.g. its
    recent history), their covariance with ``f_*`` is (1 + ρ) k instead of k. With
    ``c`` = 1 + ρ on those points and 1 elsewhere (``C = diag(c)``) every formula of the
    module docstring holds with ``β → C β`` and ``K⁻¹ → C K⁻¹ C``, which is what is stored:

        μ_* = (C k_*)ᵀ K⁻¹ y,   σ_*² = (1 + ρ) σ² − (C k_*)ᵀ K⁻¹ (C k_*).
    """

    X: np.ndarray
    hyp: np.ndarray
    beta: np.ndarray
    Kinv: np.ndarray
    Y: np.ndarray | None = None
    groups: np.ndarray | None = None
    rho: float = 0.0
    self_scale: float = 1.0

    SELF = -1   # group id of the predicted trajectory's own points (with_points)

    @classmethod
    def build(cls, X: np.ndarray, Y: np.ndarray, hyp: np.ndarray,
              groups: np.ndarray | None = None, rho: float = 0.0) -> PatternSupport:
        X = np.asarray(X, float).reshape(-1, 2)
        hyp = np.asarray(hyp, float).reshape(2, 4)
        Y = np.asarray(Y, float).reshape(-1, 2)
        g = None if groups is None else np.asarray(groups).reshape(-1)
        scale = 1.0 + float(rho) if (g is not None and rho > 0) else 1.0
        if len(X) == 0:
            return cls(X, hyp, np.zeros((2, 0)), np.zeros((2, 0, 0)), Y, g, rho, scale)
        mult = None if scale == 1.0 else track_effect_factor(g, g, rho)
        facs = [OutputFactor.build(X, Y[:, a], hyp[a], mult) for a in range(2)]
        beta = np.vstack([f.alpha for f in facs])
        Kinv = np.stack([f.inverse() for f in facs])
        if scale != 1.0 and np.any(g == cls.SELF):
            c = np.where(g == cls.SELF, scale, 1.0)
            beta = beta * c
            Kinv = Kinv * (c[:, None] * c[None, :])
        return cls(X, hyp, beta, Kinv, Y, g, rho, scale)

    def with_points(self, X: np.ndarray, Y: np.ndarray) -> PatternSupport:
        """A support that also conditions on extra tuples ``X, Y (k, 2)`` (same
        hyperparameters), e.g. the target's own recent derivatives — one more trajectory
        of the pattern (its own group when the support has groups)."""
        if len(X) == 0:
            return self
        Y0 = self.Y if self.Y is not None else np.zeros((0, 2))
        g = None
        if self.groups is not None:
            g = np.concatenate([self.groups, np.full(len(X), self.SELF)])
        return PatternSupport.build(np.vstack([self.X, X]), np.vstack([Y0, Y]), self.hyp,
                                    g, self.rho)

    def predict(self, Xs: np.ndarray, include_noise: bool = False
                ) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 3.5 at ``Xs (m, 2)`` from the cached β and K⁻¹: mean, var (m, 2)."""
        Xs = np.asarray(Xs, float).reshape(-1, 2)
        mean = np.empty((len(Xs), 2))
        var = np.empty((len(Xs), 2))
        for a in range(2):
            h = self.hyp[a]
            sf2 = self.self_scale * h[0] ** 2
            if len(self.X) == 0:
                mean[:, a], var[:, a] = 0.0, sf2
            else:
                Ks = se_kernel(self.X, Xs, h)
                mean[:, a] = Ks.T @ self.beta[a]
                var[:, a] = np.maximum(sf2 - np.sum(Ks * (self.Kinv[a] @ Ks), axis=0), 0.0)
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
    vf2 = sup.self_scale * sf2        # prior variance of the predicted flow (1 + ρ) σ²
    sn2 = hyp[:, 1] ** 2 if include_noise else np.zeros(2)
    if len(sup.X) == 0:
        return np.zeros(2), np.diag(vf2 + sn2), np.zeros((2, 2))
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
            return np.zeros(2), np.diag(vf2 + sn2), np.zeros((2, 2))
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
            V[a, a] = vf2[a] - float(k[a] @ Kinv[a] @ k[a]) + sn2[a]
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
    v00 = bqb[0] - m[0] * m[0] + vf2[0] - tr[0] + sn2[0]
    v11 = bqb[1] - m[1] * m[1] + vf2[1] - tr[1] + sn2[1]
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


@dataclass
class StackedSupports:
    """Several patterns' supports stacked into padded arrays so that one moment-matching
    step of *all* mixture components is one batched numpy pass (no per-pattern Python loop).

    Shapes (``K`` components, ``n`` = largest support; shorter supports are padded with
    ``valid = False`` entries whose ``β`` and ``M`` rows/columns are zero, so they add
    nothing to any moment): ``X (K, n, 2)``, ``beta (K, 2, n)``, ``valid (K, n)``,
    ``hyp (K, 2, 4)`` and, per output pair (a, b) ∈ {(0,0), (1,1), (0,1)}, the constant

        M_ab = β_a β_bᵀ − δ_ab K_a⁻¹          (K, 3, n, n)

    so that the two n × n contractions of the module docstring collapse into one,
    ``β_aᵀ Q_ab β_b − δ_ab tr(K_a⁻¹ Q_aa) = Σ_ij M_ab,ij Q_ab,ij`` (the same sum,
    re-associated). Built once per set of supports and reused (the caller caches it;
    :meth:`DPGP.propagate` keys the cache on the support objects, which are rebuilt
    whenever a pattern changes)."""

    X: np.ndarray
    beta: np.ndarray
    M: np.ndarray
    valid: np.ndarray
    hyp: np.ndarray
    sups: tuple[PatternSupport, ...]
    self_scale: np.ndarray | None = None   # (K,) PatternSupport.self_scale

    @classmethod
    def build(cls, sups: list[PatternSupport] | tuple[PatternSupport, ...]) -> StackedSupports:
        K = len(sups)
        n = max([len(s.X) for s in sups] + [1])
        X = np.zeros((K, n, 2))
        beta = np.zeros((K, 2, n))
        M = np.zeros((K, 3, n, n))
        valid = np.zeros((K, n), bool)
        for k, s in enumerate(sups):
            m = len(s.X)
            if m:
                X[k, :m], beta[k, :, :m] = s.X, s.beta
                X[k, m:] = s.X[0]          # harmless finite padding (β = M = 0 there)
                valid[k, :m] = True
                b = s.beta
                M[k, 0, :m, :m] = np.outer(b[0], b[0]) - s.Kinv[0]
                M[k, 1, :m, :m] = np.outer(b[1], b[1]) - s.Kinv[1]
                M[k, 2, :m, :m] = np.outer(b[0], b[1])
        hyp = np.stack([s.hyp for s in sups]) if K else np.zeros((0, 2, 4))
        return cls(X, beta, M, valid, hyp, tuple(sups),
                   np.array([s.self_scale for s in sups], float))

    def matches(self, sups: list[PatternSupport] | tuple[PatternSupport, ...]) -> bool:
        """True if built from exactly these support objects (identity, in order)."""
        return len(sups) == len(self.sups) and all(
            a is b for a, b in zip(sups, self.sups, strict=True))


# Exponents are floored at −700 before exp (e^−700 ≈ 1e-304): results below the normal
# double range (e^−708) take a slow path in exp, many times slower, and are zero
# for every purpose (a term is then ≤ 1e-304 |M_ij|).
_EXP_FLOOR = -700.0


def propagate_stacked(mu0: np.ndarray, S0: np.ndarray, st: StackedSupports, dts: np.ndarray,
                      include_noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """:func:`propagate_pattern` for all ``K`` stacked components at once: the same
    formulas (module docstring) and the same support-point pruning (``PRUNE_D2``). Every
    component starts from ``N(mu0 (2,), S0 (2, 2))``; returns means (K, L, 2) and covs
    (K, L, 2, 2) after each step.

    Organisation (speed; same maths): each step is two compiled calls
    (:mod:`ground.motion.moment_matching_kernels`) around one vectorised ``numpy.exp`` of
    the pair exponents ``E_ij`` of the points each component keeps. The first call does all
    O(K n) work and writes ``E`` (only ``i ≤ j`` for the symmetric same-output pairs); the
    second contracts ``Σ_ij M_ab,ij Q_ab,ij`` with the precomputed ``M`` of
    :class:`StackedSupports` and updates ``μ, Σ``. Cost per step: ``K × 2 n_kept²``
    exponentials and multiply-adds, ``n_kept`` = points within ``PRUNE_D2`` of the input.
    Equal to the per-pattern path to rounding (tested). The deterministic input Σ = 0 needs
    no special branch: the general formulas then reduce to eq. 3.5 (R = I, T = 0, q = k,
    C = 0)."""
    K, n = st.valid.shape
    L = len(dts)
    means = np.empty((K, L, 2))
    covs = np.empty((K, L, 2, 2))
    if K == 0:
        return means, covs
    hyp = st.hyp
    sf2 = np.ascontiguousarray(hyp[:, :, 0] ** 2)                 # (K, 2)
    sn2 = hyp[:, :, 1] ** 2 if include_noise else np.zeros((K, 2))
    lam = np.ascontiguousarray(hyp[:, :, 2:] ** 2)                # (K, a, axis)
    vf2 = sf2 * (st.self_scale[:, None] if st.self_scale is not None else 1.0)
    Dc = np.zeros((K, 2, 2))
    Dc[:, 0, 0], Dc[:, 1, 1] = vf2[:, 0] + sn2[:, 0], vf2[:, 1] + sn2[:, 1]
    nvalid = st.valid.sum(axis=1).astype(np.int64)
    X = np.ascontiguousarray(st.X, dtype=float)
    beta = np.ascontiguousarray(st.beta, dtype=float)
    M = np.ascontiguousarray(st.M, dtype=float)
    E = np.empty(kernels.pair_buffer_size(nvalid))
    idx = np.zeros((K, n), np.int64)
    counts = np.zeros(K, np.int64)
    m = np.empty((K, 2))
    C = np.empty((K, 2, 2))
    rdet = np.empty((K, 3))
    mu = np.tile(np.asarray(mu0, float).reshape(1, 2), (K, 1))
    S = np.tile(np.asarray(S0, float).reshape(1, 2, 2), (K, 1, 1))
    for step_k in range(L):
        used = kernels.fill_step(mu, S, X, beta, nvalid, lam, sf2, PRUNE_D2, _EXP_FLOOR,
                                 idx, counts, E, m, C, rdet)
        Q = np.exp(E[:used], out=E[:used])
        kernels.finish_step(Q, M, idx, counts, m, C, rdet, Dc, float(dts[step_k]), mu, S)
        means[:, step_k] = mu
        covs[:, step_k] = S
    return means, covs

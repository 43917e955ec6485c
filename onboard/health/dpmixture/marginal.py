"""The new-behaviour integral of eq. 4.8: ∫ p(v_i|θ) p(e_i|θ) dH(θ) for every trajectory.

The thesis approximates the integral by Monte Carlo (after Rasmussen & Ghahramani 2001).
kestrel Rao-Blackwellises it: the coefficients that enter linearly -- (d0..d3), and (b0, c)
given b3 -- are integrated analytically (a Gaussian marginal likelihood), b3 is summed exactly
over its discretised prior, and only the noise precisions s_v, s_e are integrated by
importance-sampled Monte Carlo, with a log-normal proposal centred on each trajectory's
least-squares precision. The standard-normal draws ``eps`` are made once per fit (seeded) and
reused for every trajectory; the integral does not depend on the assignments, so it is
evaluated once per fit.

For linear coefficients β with prior N(μ0, S0⁻¹), design X and noise precision s::

    log m(s) = n/2 log(s/2π) − s/2 yᵀy − ½ μ0ᵀS0μ0 + ½ log|S0| − ½ log|A| + ½ hᵀA⁻¹h
    A = S0 + s XᵀX,  h = S0 μ0 + s Xᵀy

and ``log ∫ m(s) G(s) ds ≈ log mean_r m(s_r) G(s_r)/q(s_r)`` with
``log s_r = log ŝ + τ ε_r`` (q log-normal, ŝ the least-squares precision, τ its spread).
"""

from __future__ import annotations

import math

import numpy as np

from onboard.health.curves import TrajectoryStats, hankel4
from onboard.health.dpmixture.densities import log_gamma_pdf, logmeanexp_rows, logsumexp_rows
from onboard.health.dpmixture.prior import BehaviourPrior


def log_marginal_new(prior: BehaviourPrior, st: TrajectoryStats, eps: np.ndarray) -> np.ndarray:
    """Eq. 4.8: log ∫ p(v_i|θ_v) p(e_i|θ_e) dH(θ) for each trajectory [N] (module doc)."""
    return log_marginal_temperature(prior, st, eps) + log_marginal_voltage(prior, st, eps)


def _importance_draws(n: np.ndarray, sse_ls: np.ndarray, p: int, eps: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Importance draws of s [.., R] and log q(s) (log-normal proposal in s)."""
    dof = np.maximum(n - p, 1.0)
    s_hat = dof / np.maximum(sse_ls, 1e-300)
    s_hat = np.clip(s_hat, 1e-12, 1e15)
    tau = 2.0 * np.sqrt(2.0 / dof) + 0.05
    log_s = np.log(s_hat)[..., None] + tau[..., None] * eps
    log_q = (-0.5 * eps**2 - 0.5 * math.log(2 * math.pi) - np.log(tau)[..., None]) - log_s
    return np.exp(log_s), log_q


def log_marginal_temperature(prior: BehaviourPrior, st: TrajectoryStats, eps: np.ndarray
                             ) -> np.ndarray:
    """log ∫ p(e_i | d, s_e) N(d; μ_e, S_e⁻¹) G(s_e; a_e, b_e) dd ds_e [N] (eq. 4.3 part)."""
    mu0 = np.asarray(prior.mu_e, float)
    s0 = np.asarray(prior.prec_e, float)
    a_e, b_e = prior.gamma_e
    h_xx = hankel4(st.tpow)  # [N,4,4]
    # least-squares residual for the proposal centre
    d_ls = np.linalg.solve(h_xx + 1e-8 * np.eye(4), st.et[..., None])[..., 0]
    sse_ls = np.maximum(st.ee - 2 * np.einsum("ik,ik->i", d_ls, st.et)
                        + np.einsum("ik,ikl,il->i", d_ls, h_xx, d_ls), 0.0)
    s, log_q = _importance_draws(st.n, sse_ls, 4, eps)  # [N,R]
    a_mat = s[..., None, None] * h_xx[:, None] + np.diag(s0)  # [N,R,4,4]
    h = s[..., None] * st.et[:, None, :] + s0 * mu0  # [N,R,4]
    _, logdet = np.linalg.slogdet(a_mat)  # A is SPD; LU never fails where Cholesky might
    sol = np.linalg.solve(a_mat, h[..., None])[..., 0]
    quad = np.einsum("nrk,nrk->nr", h, sol)
    const = 0.5 * np.sum(np.log(s0)) - 0.5 * float(np.sum(s0 * mu0**2))
    # log m(s) of the module docstring, then the importance weights m(s) G(s) / q(s)
    log_m = (0.5 * st.n[:, None] * np.log(s / (2 * np.pi)) - 0.5 * s * st.ee[:, None]
             + const - 0.5 * logdet + 0.5 * quad)
    log_w = log_m + log_gamma_pdf(s, a_e, b_e) - log_q
    return logmeanexp_rows(log_w)


def _voltage_ls_sse(st: TrajectoryStats, sl: slice) -> np.ndarray:
    """Residual of the least-squares (b0, c) for grid points ``sl`` [N,g] (proposal centre)."""
    n = st.n
    ph, ph2, vph = st.phi[:, sl], st.phi2[:, sl], st.vphi[:, sl]
    det = n[:, None] * (ph2 + 1e-8 * (1 + ph2)) - ph**2
    det = np.where(np.abs(det) < 1e-300, 1e-300, det)
    b0 = (ph2 * st.v1[:, None] - ph * vph) / det
    c = (n[:, None] * vph - ph * st.v1[:, None]) / det
    sse_ls = np.maximum(st.vv[:, None] - 2 * b0 * st.v1[:, None] - 2 * c * vph
                        + n[:, None] * b0**2 + 2 * b0 * c * ph + c**2 * ph2, 0.0)
    return np.where(np.isfinite(sse_ls), sse_ls, 1e300)


def log_marginal_voltage(prior: BehaviourPrior, st: TrajectoryStats, eps: np.ndarray
                         ) -> np.ndarray:
    """log Σ_g π_g ∫ p(v_i | b0, c, b3_g, s_v) dH(b0, c, s_v) [N] (eq. 4.2 part).

    Given b3 = b3_g the design is X = [1, φ_g] with the 2×2 A and h of the module doc.
    """
    p0, m0 = prior.prec_v[0], prior.mu_v[0]
    mc, pc = prior.c_prior
    a_v, b_v = prior.gamma_v
    grid = prior.grid
    n = st.n
    const = 0.5 * (math.log(p0) + math.log(pc)) - 0.5 * (p0 * m0**2 + pc * mc**2)
    per_g = np.empty((len(n), len(grid)))
    chunk = max(1, int(2_000_000 // max(1, len(n) * len(eps))))
    nn, v1, vv = n[:, None, None], st.v1[:, None, None], st.vv[:, None, None]
    for g0 in range(0, len(grid), chunk):
        sl = slice(g0, min(g0 + chunk, len(grid)))
        s, log_q = _importance_draws(n[:, None], _voltage_ls_sse(st, sl), 2, eps)  # [N,g,R]
        ph, ph2, vph = st.phi[:, sl, None], st.phi2[:, sl, None], st.vphi[:, sl, None]
        a11 = s * nn + p0
        a12 = s * ph
        a22 = s * ph2 + pc
        h1 = s * v1 + p0 * m0
        h2 = s * vph + pc * mc
        det_a = a11 * a22 - a12**2
        # hᵀA⁻¹h for the 2×2 A
        quad = (a22 * h1**2 - 2 * a12 * h1 * h2 + a11 * h2**2) / det_a
        log_m = (0.5 * nn * np.log(s / (2 * np.pi)) - 0.5 * s * vv
                 + const - 0.5 * np.log(det_a) + 0.5 * quad)
        log_w = log_m + log_gamma_pdf(s, a_v, b_v) - log_q
        log_w = np.where(np.isfinite(log_w), log_w, -np.inf)
        per_g[:, sl] = logmeanexp_rows(log_w)
    return logsumexp_rows(per_g + prior.log_b3_prior)

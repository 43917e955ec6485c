"""One cooling behaviour's θ^j: its likelihood (eqs. 4.2 × 4.3) and its MAP given members.

Behaviour parameters are carried as a dict of arrays over behaviours [K]: ``b0``, ``c``
(= b1·e^{b2}), ``g`` (index of b3 on the prior's grid), ``s_v``, ``d`` [K,4], ``s_e``.

Step 2 of Algorithm 3 sets each behaviour's θ^j to its maximum a posteriori value given the
trajectories assigned to it (thesis §4.1.2: "In practice we found that simply choosing the
maximum a posteriori θ^j worked well"). The cubic and b0 have the closed-form Gaussian / gamma
conditionals of §4.1.2; coordinate ascent over those conditionals (all d_k jointly, then s_e,
repeated) reaches the joint mode. b0 and c likewise, for every grid value of b3; the best b3 on
the grid (discretised-prior log posterior) is chosen: this is kestrel's "optimisation of the
log posterior" for b1..b3, where the thesis used importance sampling (the grid makes it exact
and deterministic).
"""

from __future__ import annotations

import numpy as np

from onboard.health.curves import (
    TrajectoryStats,
    cubic_sse,
    gaussian_loglik,
    hankel4,
    voltage_sse,
)
from onboard.health.dpmixture.densities import gamma_mode, log_gamma_pdf, log_normal_pdf
from onboard.health.dpmixture.prior import BehaviourPrior

Params = dict[str, np.ndarray]

MAP_ITERATIONS = 12
"""Coordinate-ascent rounds of the MAP step (the thesis gives no number; a fixed count keeps
every fit deterministic)."""


def log_likelihood(st: TrajectoryStats, p: Params) -> np.ndarray:
    """log p(v_i|θ_v^j) + log p(e_i|θ_e^j) (eqs. 4.2, 4.3) for trajectories × behaviours [N,K]."""
    n = st.n[:, None]
    with np.errstate(over="ignore", invalid="ignore"):
        sv = voltage_sse(st, p["b0"], p["c"], p["g"])
        ll = gaussian_loglik(n, p["s_v"], sv)
        ll = ll + gaussian_loglik(n, p["s_e"], cubic_sse(st, p["d"]))
    return np.where(np.isfinite(ll), ll, -1e300)


def _cubic_sse_diag(agg: TrajectoryStats, d: np.ndarray, h_xx: np.ndarray) -> np.ndarray:
    """Σ(e − Xd)² of each behaviour with its own d [K]."""
    return np.maximum(agg.ee - 2 * np.einsum("ik,ik->i", d, agg.et)
                      + np.einsum("ik,ikl,il->i", d, h_xx, d), 0.0)


def map_temperature(prior: BehaviourPrior, agg: TrajectoryStats
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Joint mode of (d, s_e) per behaviour [K,4], [K] by coordinate ascent on the closed-form
    conditionals of §4.1.2::

        d | s_e  ~ N(A⁻¹h, A⁻¹),  A = s_e XᵀX + S0,  h = s_e Xᵀe + S0 μ0
        s_e | d  ~ G(a_e + n/2, 1/(½Σ(e − Xd)² + 1/b_e))        (mode (shape−1)·scale)

    ``agg`` holds one row of summed statistics per behaviour.
    """
    mu0 = np.asarray(prior.mu_e, float)
    s0 = np.asarray(prior.prec_e, float)
    a_e, b_e = prior.gamma_e
    h_xx = hankel4(agg.tpow)
    d = np.linalg.solve(h_xx + 1e-8 * np.eye(4), agg.et[..., None])[..., 0]
    sse = _cubic_sse_diag(agg, d, h_xx)
    s = gamma_mode(a_e + agg.n / 2, sse / 2 + 1 / b_e)
    for _ in range(MAP_ITERATIONS):
        a_mat = s[:, None, None] * h_xx + np.diag(s0)
        h = s[:, None] * agg.et + s0 * mu0
        d = np.linalg.solve(a_mat, h[..., None])[..., 0]
        sse = _cubic_sse_diag(agg, d, h_xx)
        s = gamma_mode(a_e + agg.n / 2, sse / 2 + 1 / b_e)
    return d, s


def map_voltage(prior: BehaviourPrior, agg: TrajectoryStats
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mode of (b0, c, s_v) for every grid b3, then the best grid point → b0, c, g, s_v [K].

    Given b3 = b3_g, with A = [[s n + s_{v,0}, s Σφ], [s Σφ, s Σφ² + s_c]] and
    h = [s Σv + s_{v,0} μ_{v,0}, s Σvφ + s_c μ_c], (b0, c) = A⁻¹h (the §4.1.2 b0 conditional,
    taken jointly with c); s_v from its gamma conditional as for the cubic.
    """
    p0, m0 = prior.prec_v[0], prior.mu_v[0]
    mc, pc = prior.c_prior
    a_v, b_v = prior.gamma_v
    n = agg.n[:, None]
    ph, ph2, vph = agg.phi, agg.phi2, agg.vphi
    v1, vv = agg.v1[:, None], agg.vv[:, None]

    def solve(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a11, a12, a22 = s * n + p0, s * ph, s * ph2 + pc
        h1, h2 = s * v1 + p0 * m0, s * vph + pc * mc
        det = a11 * a22 - a12**2
        return (a22 * h1 - a12 * h2) / det, (a11 * h2 - a12 * h1) / det

    def sse_of(b0: np.ndarray, c: np.ndarray) -> np.ndarray:
        return np.maximum(vv - 2 * b0 * v1 - 2 * c * vph + n * b0**2 + 2 * b0 * c * ph
                          + c**2 * ph2, 0.0)

    with np.errstate(over="ignore", invalid="ignore"):
        s = np.full(ph.shape, 1.0)
        for _ in range(MAP_ITERATIONS):
            b0, c = solve(s)
            sse = sse_of(b0, c)
            sse = np.where(np.isfinite(sse), sse, 1e300)
            s = gamma_mode(a_v + n / 2, sse / 2 + 1 / b_v)
        # log posterior of each grid point's mode: eq. 4.2 likelihood × the priors of H
        logpost = (gaussian_loglik(n, s, sse) + log_normal_pdf(b0, m0, p0)
                   + log_normal_pdf(c, mc, pc) + log_gamma_pdf(s, a_v, b_v)
                   + prior.log_b3_prior)
    logpost = np.where(np.isfinite(logpost), logpost, -np.inf)
    g = np.argmax(logpost, axis=1)
    r = np.arange(len(g))
    return b0[r, g], c[r, g], g, s[r, g]


def map_params(prior: BehaviourPrior, agg: TrajectoryStats) -> Params:
    """θ^j = MAP given each behaviour's summed statistics (one row of ``agg`` per behaviour)."""
    b0, c, g, s_v = map_voltage(prior, agg)
    d, s_e = map_temperature(prior, agg)
    return {"b0": b0, "c": c, "g": g, "s_v": s_v, "d": d, "s_e": s_e}

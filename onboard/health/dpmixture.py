"""Dirichlet-process mixture of cooling behaviours (thesis §4.1.2, Algorithm 3, eqs. 4.1-4.10).

Model (eq. 4.1): each cooling trajectory i belongs to behaviour z_i; given z_i = j its voltage and
temperature are independent, ``v ~ N(b0 + b1·exp(b2 + b3·t), 1/s_v)`` (eq. 4.2) and
``e ~ N(d0 + d1 t + d2 t² + d3 t³, 1/s_e)`` (eq. 4.3). Priors (§4.1.2): ``s_v ~ G(a_v, b_v)``,
``s_e ~ G(a_e, b_e)`` (shape, *scale* -- the thesis's conditionals use ``1/(… + 1/b)`` as the
second gamma parameter, i.e. a scale), ``b_k ~ N(μ_{v,k}, 1/s_{v,k})``, ``d_k ~ N(μ_{e,k},
1/s_{e,k})``; the assignments follow a CRP with concentration ``α ~ G(a_α, b_α)`` (eqs. 4.4-4.6).
Parameters are in normalised units (see :mod:`onboard.health.curves`; b2 fixed at μ_{v,2} and b3
on a grid -- both explained there).

Inference (Algorithm 3, after Rasmussen 2000 / Neal 2000 "algorithm 2"), one sweep =

1. for each i in random order, resample z_i from (eq. 4.7 / 4.8)::

       p(z_i = j)     ∝ p(v_i|θ_v^j) p(e_i|θ_e^j) · n_{-i,j} / (N − 1 + α)
       p(z_i = new)   ∝ ∫ p(v_i|θ) p(e_i|θ) dH(θ) · α / (N − 1 + α)

   (a behaviour left empty by removing i is dropped; a trajectory opening a new behaviour gets
   the MAP parameters given itself);
2. given z, set each behaviour's θ^j to its MAP ("In practice we found that simply choosing the
   maximum a posteriori θ^j worked well"). The cubic and b0 have the closed-form Gaussian /
   gamma conditionals of §4.1.2; coordinate ascent over those conditionals (all d_k jointly, then
   s_e, repeated) reaches the joint mode. b0 and c = b1·e^{b2} likewise, for every grid value of
   b3; the best b3 on the grid (discretised-prior log posterior) is chosen -- this is the
   "optimisation of the log posterior" for b1..b3;
3. resample α from eq. 4.6, ``p(α | k, N) ∝ p(k | α, N) p(α)`` with Antoniak's
   ``p(k | α, N) ∝ α^k Γ(α)/Γ(α + N)``, by the auxiliary-variable method of Escobar & West
   (1995, JASA 90:577, §6): ``η ~ Beta(α+1, N)``, then α from a two-component gamma mixture.

The new-behaviour integral (eq. 4.8) is computed by Monte Carlo as the thesis suggests, made
usable by Rao-Blackwellisation: the coefficients that enter linearly ((d0..d3) and (b0, c) given
b3) are integrated analytically (Gaussian marginal likelihood), b3 is summed exactly over its
discretised prior, and only the noise precisions s_v, s_e are integrated by importance-sampled
Monte Carlo with a log-normal proposal centred on each trajectory's least-squares precision.
The ``n_mc`` standard-normal draws are made once per fit (seeded) and reused for every
trajectory and sweep; because the integral does not depend on the assignments it is evaluated
once per fit (log-mean-exp of the weights).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.special import gammaln, logsumexp

from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError
from onboard.health.curves import (
    DEFAULT_B3_GRID,
    Normalisation,
    TrajectoryStats,
    compute_stats,
    cubic_sse,
    gaussian_loglik,
    hankel4,
    stats_from_arrays,
    voltage_sse,
)
from onboard.health.data import CoolingCycle

FORMAT_NAME = "kestrel-cooling-behaviour-model"
FORMAT_VERSION = 1
_MAP_ITERS = 12


def _log_gamma_pdf(s: np.ndarray, shape: float, scale: float) -> np.ndarray:
    """log G(s; shape, scale) = (a−1)log s − s/b − a log b − lnΓ(a)."""
    return (shape - 1.0) * np.log(s) - s / scale - shape * math.log(scale) - gammaln(shape)


def _log_normal_pdf(x: np.ndarray, mu: float, prec: float) -> np.ndarray:
    return 0.5 * math.log(prec / (2 * math.pi)) - 0.5 * prec * (x - mu) ** 2


def _logsumexp(a: np.ndarray) -> np.ndarray:
    """log Σ exp(a) over the last axis (plain numpy: scipy's is slow for tiny arrays)."""
    mx = np.max(a, axis=-1, keepdims=True)
    mx = np.where(np.isfinite(mx), mx, 0.0)
    with np.errstate(divide="ignore"):
        return np.log(np.sum(np.exp(a - mx), axis=-1)) + mx[..., 0]


def _logmeanexp(a: np.ndarray) -> np.ndarray:
    """log mean exp(a) over the last axis (the Monte Carlo estimate of eq. 4.8)."""
    return _logsumexp(a) - math.log(a.shape[-1])


def _gamma_mode(shape_post: np.ndarray, rate_post: np.ndarray) -> np.ndarray:
    """Mode of G(shape, scale=1/rate) = (shape − 1)/rate (clamped for shape ≤ 1)."""
    return np.maximum(shape_post - 1.0, 1e-3) / rate_post


class CoolingBehaviourModel:
    """DP mixture of cooling behaviours (scikit-learn style estimator).

    Parameters
    ----------
    alpha_prior : (a_α, b_α), gamma shape and scale of the concentration α (eq. 4.6).
    gamma_v, gamma_e : (a, b) gamma shape and scale of the precisions s_v, s_e (§4.1.2).
    mu_v, prec_v : prior means / precisions of (b0, b1, b2, b3); ``prec_v[2]`` is unused (b2 is
        fixed at ``mu_v[2]``, see :mod:`onboard.health.curves`); b3's Gaussian is discretised on
        ``b3_grid``.
    mu_e, prec_e : prior means / precisions of (d0, d1, d2, d3).
    n_sweeps : Gibbs sweeps (Algorithm 3). n_mc : Monte Carlo draws for eq. 4.8.
    sigma_l : width of the Gaussians of eq. 4.9 (cycles; the thesis used 25).
    b3_grid : grid of voltage rates b3 (normalised time units).
    random_state : seed (int) or None.

    Learned attributes: ``norm_``, ``behaviours_`` (list of dicts b0,b1,b2,b3,s_v,d,s_e,count),
    ``alpha_``, ``assignments_`` [N], ``n_behaviours_``, ``counts_`` [M], ``train_remaining_``
    (list of int arrays, one per behaviour), ``life_grid_`` [L], ``life_pmf_`` [M+1, L],
    ``initial_pmf_`` [L] (smoothed training cycles-to-death: the tracker's prior at cycle 0),
    ``alpha_trace_``, ``n_behaviours_trace_``.
    """

    def __init__(
        self,
        *,
        alpha_prior: tuple[float, float] = (1.0, 1.0),
        gamma_v: tuple[float, float] = (1.0, 1e6),
        gamma_e: tuple[float, float] = (1.0, 1e6),
        mu_v: Sequence[float] = (0.0, 0.0, 0.0, -1.0),
        prec_v: Sequence[float] = (0.01, 0.01, 1.0, 0.1),
        mu_e: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        prec_e: Sequence[float] = (0.01, 0.01, 0.01, 0.01),
        n_sweeps: int = 30,
        n_mc: int = 32,
        sigma_l: float = 25.0,
        b3_grid: Sequence[float] | None = None,
        random_state: int | None = None,
    ) -> None:
        self.alpha_prior = alpha_prior
        self.gamma_v = gamma_v
        self.gamma_e = gamma_e
        self.mu_v = mu_v
        self.prec_v = prec_v
        self.mu_e = mu_e
        self.prec_e = prec_e
        self.n_sweeps = n_sweeps
        self.n_mc = n_mc
        self.sigma_l = sigma_l
        self.b3_grid = b3_grid
        self.random_state = random_state

    # ------------------------------------------------------------------ configuration
    def _validate(self) -> None:
        def pos_pair(name: str, p: Any) -> None:
            if (len(p) != 2 or not all(math.isfinite(float(x)) and float(x) > 0 for x in p)):
                raise ValueError(f"{name} must be two positive numbers (shape, scale), got {p!r}")

        pos_pair("alpha_prior", self.alpha_prior)
        pos_pair("gamma_v", self.gamma_v)
        pos_pair("gamma_e", self.gamma_e)
        for name in ("mu_v", "prec_v", "mu_e", "prec_e"):
            val = getattr(self, name)
            if len(val) != 4 or not all(math.isfinite(float(x)) for x in val):
                raise ValueError(f"{name} must be 4 finite numbers, got {val!r}")
        for name in ("prec_v", "prec_e"):
            if any(float(x) <= 0 for x in getattr(self, name)):
                raise ValueError(f"{name} must be positive")
        if int(self.n_sweeps) < 1 or int(self.n_mc) < 1:
            raise ValueError("n_sweeps and n_mc must be >= 1")
        if not float(self.sigma_l) > 0:
            raise ValueError("sigma_l must be > 0")
        grid = self._grid()
        if grid.ndim != 1 or len(grid) < 2 or not np.all(np.isfinite(grid)):
            raise ValueError("b3_grid must be a 1-D finite array of at least 2 values")

    def _grid(self) -> np.ndarray:
        return np.asarray(DEFAULT_B3_GRID if self.b3_grid is None else self.b3_grid, float)

    def _log_b3_prior(self, grid: np.ndarray) -> np.ndarray:
        """Discretised Gaussian prior of b3 on the grid: log π_g, Σ π_g = 1."""
        lp = _log_normal_pdf(grid, float(self.mu_v[3]), float(self.prec_v[3]))
        return lp - logsumexp(lp)

    def _c_prior(self) -> tuple[float, float]:
        """Prior of c = b1·exp(b2) with b2 ≡ μ_{v,2}: N(μ_{v,1} e^{μ2}, e^{2μ2}/s_{v,1})."""
        e2 = math.exp(float(self.mu_v[2]))
        return float(self.mu_v[1]) * e2, float(self.prec_v[1]) / e2**2

    # ------------------------------------------------------------------ eq. 4.8
    def _log_marginal_new(self, st: TrajectoryStats, eps: np.ndarray) -> np.ndarray:
        """log ∫ p(v_i|θ_v) p(e_i|θ_e) dH(θ) for each trajectory [N] (eq. 4.8, see module doc).

        Linear coefficients β with prior N(μ0, S0⁻¹), design X, noise precision s::

            log m(s) = n/2 log(s/2π) − s/2 yᵀy − ½ μ0ᵀS0μ0 + ½ log|S0| − ½ log|A| + ½ hᵀA⁻¹h
            A = S0 + s XᵀX,  h = S0 μ0 + s Xᵀy

        then ``log ∫ m(s) G(s) ds ≈ log mean_r m(s_r) G(s_r)/q(s_r)`` with
        ``log s_r = log ŝ + τ ε_r`` (q log-normal, ŝ the least-squares precision, τ its spread).
        """
        return self._log_marg_temperature(st, eps) + self._log_marg_voltage(st, eps)

    @staticmethod
    def _is_draws(n: np.ndarray, sse_ls: np.ndarray, p: int, eps: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Importance draws of s [.., R] and log q(s) (log-normal proposal in s)."""
        dof = np.maximum(n - p, 1.0)
        s_hat = dof / np.maximum(sse_ls, 1e-300)
        s_hat = np.clip(s_hat, 1e-12, 1e15)
        tau = 2.0 * np.sqrt(2.0 / dof) + 0.05
        log_s = np.log(s_hat)[..., None] + tau[..., None] * eps
        log_q = (-0.5 * eps**2 - 0.5 * math.log(2 * math.pi) - np.log(tau)[..., None]) - log_s
        return np.exp(log_s), log_q

    def _log_marg_temperature(self, st: TrajectoryStats, eps: np.ndarray) -> np.ndarray:
        mu0 = np.asarray(self.mu_e, float)
        s0 = np.asarray(self.prec_e, float)
        a_e, b_e = (float(x) for x in self.gamma_e)
        h_xx = hankel4(st.tpow)  # [N,4,4]
        # least-squares residual for the proposal centre
        d_ls = np.linalg.solve(h_xx + 1e-8 * np.eye(4), st.et[..., None])[..., 0]
        sse_ls = np.maximum(st.ee - 2 * np.einsum("ik,ik->i", d_ls, st.et)
                            + np.einsum("ik,ikl,il->i", d_ls, h_xx, d_ls), 0.0)
        s, log_q = self._is_draws(st.n, sse_ls, 4, eps)  # [N,R]
        a_mat = s[..., None, None] * h_xx[:, None] + np.diag(s0)  # [N,R,4,4]
        h = s[..., None] * st.et[:, None, :] + s0 * mu0  # [N,R,4]
        _, logdet = np.linalg.slogdet(a_mat)  # A is SPD; LU never fails where Cholesky might
        sol = np.linalg.solve(a_mat, h[..., None])[..., 0]
        quad = np.einsum("nrk,nrk->nr", h, sol)
        const = 0.5 * np.sum(np.log(s0)) - 0.5 * float(np.sum(s0 * mu0**2))
        log_m = (0.5 * st.n[:, None] * np.log(s / (2 * np.pi)) - 0.5 * s * st.ee[:, None]
                 + const - 0.5 * logdet + 0.5 * quad)
        log_w = log_m + _log_gamma_pdf(s, a_e, b_e) - log_q
        return _logmeanexp(log_w)

    def _log_marg_voltage(self, st: TrajectoryStats, eps: np.ndarray) -> np.ndarray:
        p0, m0 = float(self.prec_v[0]), float(self.mu_v[0])
        mc, pc = self._c_prior()
        a_v, b_v = (float(x) for x in self.gamma_v)
        grid = self._grid()
        log_pi = self._log_b3_prior(grid)
        n = st.n
        const = 0.5 * (math.log(p0) + math.log(pc)) - 0.5 * (p0 * m0**2 + pc * mc**2)
        per_g = np.empty((len(n), len(grid)))
        chunk = max(1, int(2_000_000 // max(1, len(n) * len(eps))))
        nn, v1, vv = n[:, None, None], st.v1[:, None, None], st.vv[:, None, None]
        for g0 in range(0, len(grid), chunk):
            sl = slice(g0, min(g0 + chunk, len(grid)))
            ph, ph2, vph = st.phi[:, sl], st.phi2[:, sl], st.vphi[:, sl]  # [N,g]
            # least-squares (b0, c) for the proposal centre
            det = n[:, None] * (ph2 + 1e-8 * (1 + ph2)) - ph**2
            det = np.where(np.abs(det) < 1e-300, 1e-300, det)
            b0 = (ph2 * st.v1[:, None] - ph * vph) / det
            c = (n[:, None] * vph - ph * st.v1[:, None]) / det
            sse_ls = np.maximum(st.vv[:, None] - 2 * b0 * st.v1[:, None] - 2 * c * vph
                                + n[:, None] * b0**2 + 2 * b0 * c * ph + c**2 * ph2, 0.0)
            sse_ls = np.where(np.isfinite(sse_ls), sse_ls, 1e300)
            s, log_q = self._is_draws(n[:, None], sse_ls, 2, eps)  # [N,g,R]
            ph, ph2, vph = ph[..., None], ph2[..., None], vph[..., None]
            a11 = s * nn + p0
            a12 = s * ph
            a22 = s * ph2 + pc
            h1 = s * v1 + p0 * m0
            h2 = s * vph + pc * mc
            det_a = a11 * a22 - a12**2
            quad = (a22 * h1**2 - 2 * a12 * h1 * h2 + a11 * h2**2) / det_a
            log_m = (0.5 * nn * np.log(s / (2 * np.pi)) - 0.5 * s * vv
                     + const - 0.5 * np.log(det_a) + 0.5 * quad)
            log_w = log_m + _log_gamma_pdf(s, a_v, b_v) - log_q
            log_w = np.where(np.isfinite(log_w), log_w, -np.inf)
            per_g[:, sl] = _logmeanexp(log_w)
        return _logsumexp(per_g + log_pi)

    # ------------------------------------------------------------------ MAP (step 2)
    def _map_temperature(self, agg: TrajectoryStats) -> tuple[np.ndarray, np.ndarray]:
        """Joint mode of (d, s_e) per behaviour [K,4], [K] by coordinate ascent on the
        closed-form conditionals of §4.1.2::

            d | s_e  ~ N(A⁻¹h, A⁻¹),  A = s_e XᵀX + S0,  h = s_e Xᵀe + S0 μ0
            s_e | d  ~ G(a_e + n/2, 1/(½Σ(e − Xd)² + 1/b_e))        (mode (shape−1)·scale)
        """
        mu0 = np.asarray(self.mu_e, float)
        s0 = np.asarray(self.prec_e, float)
        a_e, b_e = (float(x) for x in self.gamma_e)
        h_xx = hankel4(agg.tpow)
        d = np.linalg.solve(h_xx + 1e-8 * np.eye(4), agg.et[..., None])[..., 0]
        sse = self._diag_cubic_sse(agg, d, h_xx)
        s = _gamma_mode(a_e + agg.n / 2, sse / 2 + 1 / b_e)
        for _ in range(_MAP_ITERS):
            a_mat = s[:, None, None] * h_xx + np.diag(s0)
            h = s[:, None] * agg.et + s0 * mu0
            d = np.linalg.solve(a_mat, h[..., None])[..., 0]
            sse = self._diag_cubic_sse(agg, d, h_xx)
            s = _gamma_mode(a_e + agg.n / 2, sse / 2 + 1 / b_e)
        return d, s

    @staticmethod
    def _diag_cubic_sse(agg: TrajectoryStats, d: np.ndarray, h_xx: np.ndarray) -> np.ndarray:
        return np.maximum(agg.ee - 2 * np.einsum("ik,ik->i", d, agg.et)
                          + np.einsum("ik,ikl,il->i", d, h_xx, d), 0.0)

    def _map_voltage(self, agg: TrajectoryStats
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Mode of (b0, c, s_v) for every grid b3, then the best grid point → b0, c, g, s_v [K].

        Given b3 = b3_g, with A = [[s n + s_{v,0}, s Σφ], [s Σφ, s Σφ² + s_c]] and
        h = [s Σv + s_{v,0} μ_{v,0}, s Σvφ + s_c μ_c], (b0, c) = A⁻¹h (the §4.1.2 b0 conditional,
        taken jointly with c); s_v from its gamma conditional as for the cubic.
        """
        p0, m0 = float(self.prec_v[0]), float(self.mu_v[0])
        mc, pc = self._c_prior()
        a_v, b_v = (float(x) for x in self.gamma_v)
        grid = self._grid()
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
            for _ in range(_MAP_ITERS):
                b0, c = solve(s)
                sse = sse_of(b0, c)
                sse = np.where(np.isfinite(sse), sse, 1e300)
                s = _gamma_mode(a_v + n / 2, sse / 2 + 1 / b_v)
            logpost = (gaussian_loglik(n, s, sse) + _log_normal_pdf(b0, m0, p0)
                       + _log_normal_pdf(c, mc, pc) + _log_gamma_pdf(s, a_v, b_v)
                       + self._log_b3_prior(grid))
        logpost = np.where(np.isfinite(logpost), logpost, -np.inf)
        g = np.argmax(logpost, axis=1)
        r = np.arange(len(g))
        return b0[r, g], c[r, g], g, s[r, g]

    def _map_params(self, agg: TrajectoryStats) -> dict[str, np.ndarray]:
        b0, c, g, s_v = self._map_voltage(agg)
        d, s_e = self._map_temperature(agg)
        return {"b0": b0, "c": c, "g": g, "s_v": s_v, "d": d, "s_e": s_e}

    # ------------------------------------------------------------------ eq. 4.2 × 4.3
    @staticmethod
    def _loglik(st: TrajectoryStats, p: dict[str, np.ndarray]) -> np.ndarray:
        """log p(v_i|θ_v^j) + log p(e_i|θ_e^j) for all trajectories × behaviours → [N,K]."""
        n = st.n[:, None]
        with np.errstate(over="ignore", invalid="ignore"):
            sv = voltage_sse(st, p["b0"], p["c"], p["g"])
            ll = gaussian_loglik(n, p["s_v"], sv)
            ll = ll + gaussian_loglik(n, p["s_e"], cubic_sse(st, p["d"]))
        return np.where(np.isfinite(ll), ll, -1e300)

    # ------------------------------------------------------------------ α (eq. 4.6)
    @staticmethod
    def resample_alpha(alpha: float, k: int, n: int, shape: float, scale: float,
                       rng: np.random.Generator, n_steps: int = 1) -> float:
        """Escobar & West (1995) auxiliary-variable update targeting eq. 4.6::

            p(α | k, n) ∝ α^k Γ(α)/Γ(α+n) · G(α; a, b)          (Antoniak 1974)
            η | α ~ Beta(α + 1, n)
            α | η ~ π G(a + k, rate) + (1 − π) G(a + k − 1, rate),  rate = 1/b − log η,
            π/(1 − π) = (a + k − 1) / (n · rate)
        """
        for _ in range(n_steps):
            eta = rng.beta(alpha + 1.0, n)
            rate = 1.0 / scale - math.log(eta)
            odds = (shape + k - 1.0) / (n * rate)
            pi = odds / (1.0 + odds)
            sh = shape + k if rng.random() < pi else shape + k - 1.0
            alpha = float(rng.gamma(max(sh, 1e-8), 1.0 / rate))
        return max(alpha, 1e-12)

    # ------------------------------------------------------------------ Gibbs (step 1)
    @staticmethod
    def site_log_weights(loglik_i: np.ndarray, counts_minus_i: np.ndarray, log_marg_i: float,
                         log_alpha: float) -> np.ndarray:
        """Unnormalised log weights of z_i over existing behaviours and, last, a new one::

            log w_j   = log p(v_i|θ_v^j) + log p(e_i|θ_e^j) + log n_{-i,j}      (eq. 4.7)
            log w_new = log ∫ p(v_i, e_i | θ) dH(θ) + log α                    (eq. 4.8)

        (the common factor 1/(N − 1 + α) cancels; n_{-i,j} = 0 gives weight 0). This is the
        function the Gibbs sweep samples from."""
        with np.errstate(divide="ignore"):
            lw = np.empty(len(loglik_i) + 1)
            lw[:-1] = loglik_i + np.log(counts_minus_i)
        lw[-1] = log_marg_i + log_alpha
        return lw

    def conditional_log_probs(self, i: int, z: np.ndarray, params: dict[str, np.ndarray],
                              loglik_i: np.ndarray, log_marg_i: float, alpha: float
                              ) -> np.ndarray:
        """Normalised log p(z_i = j | z_{-i}, θ, α) for j = 0..K-1 and, last, a new behaviour
        (eqs. 4.7 and 4.8), from :meth:`site_log_weights`."""
        k = len(params["b0"])
        counts = np.bincount(np.delete(z, i), minlength=k)[:k].astype(float)
        lw = self.site_log_weights(loglik_i, counts, log_marg_i, math.log(alpha))
        return lw - logsumexp(lw)

    def fit(self, cycles: Sequence[CoolingCycle], remaining: Sequence[int] | np.ndarray,
            *, progress: Any = None) -> CoolingBehaviourModel:
        """Learn behaviours from training cycles and their remaining lives (Algorithm 3).

        ``progress``: optional callable wrapping the sweep iterable (e.g. kestrel.progress).
        """
        self._validate()
        cycles = list(cycles)
        remaining = np.asarray(remaining, dtype=np.int64)
        if len(cycles) < 2 or len(remaining) != len(cycles):
            raise ValueError("need at least two cycles and one remaining life per cycle")
        rng = np.random.default_rng(self.random_state)
        grid = self._grid()
        self.norm_ = Normalisation.from_cycles(cycles)
        st = compute_stats(cycles, self.norm_, grid)
        self.mc_draws_ = rng.standard_normal(int(self.n_mc))
        log_marg = self._log_marginal_new(st, self.mc_draws_)
        n = len(cycles)
        a_alpha, b_alpha = (float(x) for x in self.alpha_prior)
        alpha = a_alpha * b_alpha
        z = np.zeros(n, dtype=np.int64)
        params = self._map_params(st.sum_by(z, 1))
        sweeps = range(int(self.n_sweeps))
        if progress is not None:
            sweeps = progress(sweeps)
        self.alpha_trace_, self.n_behaviours_trace_ = [], []
        for _ in sweeps:
            z, params = self._sweep(st, z, params, log_marg, alpha, rng)
            params = self._map_params(st.sum_by(z, len(params["b0"])))
            alpha = self.resample_alpha(alpha, len(params["b0"]), n, a_alpha, b_alpha, rng,
                                        n_steps=5)
            self.alpha_trace_.append(alpha)
            self.n_behaviours_trace_.append(len(params["b0"]))
        # order behaviours by mean remaining life (purely cosmetic; ids stay stable per model)
        k = len(params["b0"])
        mean_rem = np.bincount(z, weights=remaining, minlength=k) / np.bincount(z, minlength=k)
        order = np.argsort(mean_rem, kind="stable")
        relabel = np.empty(k, dtype=np.int64)
        relabel[order] = np.arange(k)
        z = relabel[z]
        params = {key: val[order] for key, val in params.items()}
        self._set_learned(params, z, alpha, remaining, cycles)
        return self

    def _sweep(self, st: TrajectoryStats, z: np.ndarray, params: dict[str, np.ndarray],
               log_marg: np.ndarray, alpha: float, rng: np.random.Generator
               ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        n = len(z)
        k = len(params["b0"])
        cap = max(2 * k, 16)
        ll = np.empty((n, cap))
        ll[:, :k] = self._loglik(st, params)
        plist = {key: list(val) for key, val in params.items()}
        counts = np.zeros(cap)
        counts[:k] = np.bincount(z, minlength=k)
        log_alpha = math.log(alpha)
        order = rng.permutation(n)
        u = rng.random(n)
        z = z.copy()
        for i in order:
            old = z[i]
            counts[old] -= 1.0
            lw = self.site_log_weights(ll[i, :k], counts[:k], log_marg[i], log_alpha)
            cw = np.cumsum(np.exp(lw - lw.max()))
            j = min(int(np.searchsorted(cw, u[i] * cw[-1], side="right")), k)
            if j == k:
                if counts[old] == 0:
                    j = old  # singleton re-opens: its MAP given itself is the new θ
                    one = self._map_params(st.take(slice(i, i + 1)))
                else:
                    one = self._map_params(st.take(slice(i, i + 1)))
                    j = k
                    k += 1
                    if k > cap:
                        cap *= 2
                        ll = np.concatenate([ll, np.empty((n, cap - ll.shape[1]))], axis=1)
                        counts = np.concatenate([counts, np.zeros(cap - len(counts))])
                    for key in plist:
                        plist[key].append(one[key][0])
                for key in plist:
                    plist[key][j] = one[key][0]
                ll[:, j] = self._loglik(st, {key: val[:1] for key, val in one.items()})[:, 0]
            z[i] = j
            counts[j] += 1.0
        # drop empty behaviours and relabel 0..K'-1
        used = np.flatnonzero(counts[:k] > 0)
        relabel = np.full(k, -1, dtype=np.int64)
        relabel[used] = np.arange(len(used))
        new_params = {key: np.asarray(val)[used] for key, val in plist.items()}
        return relabel[z], new_params

    # ------------------------------------------------------------------ eq. 4.9
    def _set_learned(self, params: dict[str, np.ndarray], z: np.ndarray, alpha: float,
                     remaining: np.ndarray, cycles: Sequence[CoolingCycle]) -> None:
        k = len(params["b0"])
        self.params_ = params
        self.assignments_ = z
        self.alpha_ = float(alpha)
        self.n_behaviours_ = k
        self.counts_ = np.bincount(z, minlength=k).astype(np.int64)
        self.n_train_ = len(z)
        self.train_remaining_ = [remaining[z == j] for j in range(k)]
        ctd: dict[str, int] = {}
        for c, r in zip(cycles, remaining, strict=True):
            ctd[c.pack_id] = int(r) + int(c.cycle)
        self.train_lives_ = np.array(sorted(ctd.values()), dtype=np.int64)
        l_max = int(max(remaining.max(), self.train_lives_.max()) + math.ceil(4 * self.sigma_l))
        self.life_grid_ = np.arange(l_max + 1)
        self._build_life_pmfs()

    def _smooth(self, values_per_row: Sequence[np.ndarray]) -> np.ndarray:
        """Rows ∝ Σ_i N(l; l_i, σ_l²) on the integer grid (eq. 4.9), renormalised on the grid."""
        grid = self.life_grid_
        size = len(grid)
        hist = np.zeros((len(values_per_row), size))
        for r, vals in enumerate(values_per_row):
            np.add.at(hist[r], np.clip(np.asarray(vals, np.int64), 0, size - 1), 1.0)
        diff = grid[:, None] - grid[None, :]
        kern = np.exp(-0.5 * (diff / float(self.sigma_l)) ** 2)
        pmf = hist @ kern
        tot = pmf.sum(axis=1, keepdims=True)
        return pmf / np.where(tot > 0, tot, 1.0)

    def _build_life_pmfs(self) -> None:
        """``life_pmf_[j]`` = eq. 4.9 for behaviour j; the last row (new behaviour) is the pooled
        training distribution (the thesis leaves p(l | new) unspecified; the pooled one is the
        prior predictive of eq. 4.9 averaged over behaviours, Σ_j n_j p(l|j)/N)."""
        rows = [*self.train_remaining_, np.concatenate(self.train_remaining_)]
        self.life_pmf_ = self._smooth(rows)
        self.initial_pmf_ = self._smooth([self.train_lives_])[0]

    # ------------------------------------------------------------------ prediction
    @property
    def behaviours_(self) -> list[dict[str, Any]]:
        p = self.params_
        grid = self._grid()
        e2 = math.exp(float(self.mu_v[2]))
        return [{"b0": float(p["b0"][j]), "b1": float(p["c"][j]) / e2, "b2": float(self.mu_v[2]),
                 "b3": float(grid[p["g"][j]]), "s_v": float(p["s_v"][j]),
                 "d": [float(x) for x in p["d"][j]], "s_e": float(p["s_e"][j]),
                 "count": int(self.counts_[j])} for j in range(self.n_behaviours_)]

    def _stats_for(self, cycles: Sequence[CoolingCycle]) -> TrajectoryStats:
        return compute_stats(cycles, self.norm_, self._grid())

    def behaviour_posteriors(self, cycles: Sequence[CoolingCycle]) -> np.ndarray:
        """p(j | trajectory) for many trajectories → [n, M+1] (last column: new behaviour)."""
        return self._posteriors_from_stats(self._stats_for(cycles))

    def _posteriors_from_stats(self, st: TrajectoryStats) -> np.ndarray:
        """Eqs. 4.4/4.5 × 4.7/4.8 for a new trajectory: ∝ p(x|θ_j) n_j and ∫p(x|θ)dH · α."""
        ll = self._loglik(st, self.params_)
        lm = self._log_marginal_new(st, self.mc_draws_)
        lp = np.column_stack([ll + np.log(self.counts_), lm + math.log(self.alpha_)])
        return np.exp(lp - _logsumexp(lp)[:, None])

    def behaviour_posterior(self, t: np.ndarray, v: np.ndarray, e: np.ndarray) -> np.ndarray:
        """p(j | t, v, e) [M+1] for one trajectory (raw units, as measured)."""
        t, v, e = (np.asarray(x, float).ravel() for x in (t, v, e))
        if not (len(t) == len(v) == len(e)) or len(t) < 2:
            raise ValueError("t, v, e must have the same length >= 2")
        tn, vn, en = self.norm_.apply(t, v, e)
        st = stats_from_arrays(tn, vn, en, np.array([len(t)]), self._grid())
        return self._posteriors_from_stats(st)[0]

    def predict_pmf(self, t: np.ndarray, v: np.ndarray, e: np.ndarray) -> np.ndarray:
        """Eq. 4.10: p(l | trajectory) = Σ_j p(l | j) p(j | trajectory) on ``life_grid_``."""
        return self.behaviour_posterior(t, v, e) @ self.life_pmf_

    def predict_curves(self, t: np.ndarray, behaviour: int) -> tuple[np.ndarray, np.ndarray]:
        """Characteristic voltage and temperature curves (raw units) of a behaviour at times t."""
        p = self.params_
        nm = self.norm_
        tn = (np.asarray(t, float) - nm.t_mean) / nm.t_scale
        b3 = self._grid()[p["g"][behaviour]]
        vn = p["b0"][behaviour] + p["c"][behaviour] * np.exp(np.clip(b3 * tn, -300, 300))
        en = np.polyval(p["d"][behaviour][::-1], tn)
        return vn * nm.v_scale + nm.v_mean, en * nm.e_scale + nm.e_mean

    # ------------------------------------------------------------------ persistence
    def get_params(self) -> dict[str, Any]:
        return {"alpha_prior": list(map(float, self.alpha_prior)),
                "gamma_v": list(map(float, self.gamma_v)),
                "gamma_e": list(map(float, self.gamma_e)),
                "mu_v": list(map(float, self.mu_v)), "prec_v": list(map(float, self.prec_v)),
                "mu_e": list(map(float, self.mu_e)), "prec_e": list(map(float, self.prec_e)),
                "n_sweeps": int(self.n_sweeps), "n_mc": int(self.n_mc),
                "sigma_l": float(self.sigma_l),
                "b3_grid": [float(x) for x in self._grid()],
                "random_state": self.random_state}

    def to_dict(self) -> dict[str, Any]:
        p = self.params_
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "description": "DP mixture of battery cooling behaviours (Joseph 2014, ch. 4); "
                           "parameters in normalised units x_n = (x - mean)/scale",
            "params": self.get_params(),
            "normalisation": self.norm_.to_dict(),
            "alpha": self.alpha_,
            "n_train": int(self.n_train_),
            "mc_draws": [float(x) for x in self.mc_draws_],
            "behaviours": [
                {"count": int(self.counts_[j]), "b0": float(p["b0"][j]), "c": float(p["c"][j]),
                 "b3_index": int(p["g"][j]), "s_v": float(p["s_v"][j]),
                 "d": [float(x) for x in p["d"][j]], "s_e": float(p["s_e"][j]),
                 "train_remaining": [int(x) for x in self.train_remaining_[j]]}
                for j in range(self.n_behaviours_)],
            "train_lives": [int(x) for x in self.train_lives_],
            "life": {"grid_max": int(self.life_grid_[-1]),
                     "pmf": [[float(x) for x in row] for row in self.life_pmf_],
                     "initial_pmf": [float(x) for x in self.initial_pmf_]},
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the model as JSON atomically (temp file in the same dir, fsync, os.replace)."""
        write_json_atomic(path, self.to_dict(), separators=(",", ":"))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CoolingBehaviourModel:
        """Read and validate a model file; any problem → InputError with a one-line reason."""
        name = os.fspath(path)
        try:
            with open(name, encoding="utf-8") as fh:
                data = json.load(fh)
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"{name}: cannot read model: {exc}") from exc
        except json.JSONDecodeError as exc:
            raise InputError(f"{name}:{exc.lineno}: not a JSON model file ({exc.msg})") from exc
        try:
            return cls.from_dict(data)
        except InputError as exc:
            raise InputError(f"{name}: {exc}") from None
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise InputError(f"{name}: invalid model: {type(exc).__name__}: {exc}") from None

    @classmethod
    def from_dict(cls, data: Any) -> CoolingBehaviourModel:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise InputError(msg)

        def finite(x: Any, what: str) -> np.ndarray:
            a = np.asarray(x, dtype=float)
            need(bool(np.all(np.isfinite(a))), f"{what} must be finite numbers")
            return a

        need(isinstance(data, dict), "model file must hold a JSON object")
        need(data.get("format") == FORMAT_NAME, f"format is {data.get('format')!r}, "
                                                 f"expected {FORMAT_NAME!r}")
        need(data.get("version") == FORMAT_VERSION,
             f"unsupported model version {data.get('version')!r} (this reader: {FORMAT_VERSION})")
        prm = data["params"]
        model = cls(alpha_prior=tuple(prm["alpha_prior"]), gamma_v=tuple(prm["gamma_v"]),
                    gamma_e=tuple(prm["gamma_e"]), mu_v=tuple(prm["mu_v"]),
                    prec_v=tuple(prm["prec_v"]), mu_e=tuple(prm["mu_e"]),
                    prec_e=tuple(prm["prec_e"]), n_sweeps=int(prm["n_sweeps"]),
                    n_mc=int(prm["n_mc"]), sigma_l=float(prm["sigma_l"]),
                    b3_grid=list(finite(prm["b3_grid"], "params.b3_grid")),
                    random_state=prm.get("random_state"))
        try:
            model._validate()
        except ValueError as exc:
            raise InputError(f"bad params: {exc}") from None
        nd = data["normalisation"]
        vals = {k: float(nd[k]) for k in ("t_mean", "t_scale", "v_mean", "v_scale",
                                          "e_mean", "e_scale")}
        finite(list(vals.values()), "normalisation")
        need(all(vals[k] > 0 for k in ("t_scale", "v_scale", "e_scale")),
             "normalisation scales must be > 0")
        model.norm_ = Normalisation(**vals)
        model.alpha_ = float(data["alpha"])
        need(math.isfinite(model.alpha_) and model.alpha_ > 0, "alpha must be > 0")
        model.mc_draws_ = finite(data["mc_draws"], "mc_draws")
        need(model.mc_draws_.ndim == 1 and len(model.mc_draws_) == model.n_mc,
             "mc_draws must have n_mc entries")
        beh = data["behaviours"]
        need(isinstance(beh, list) and len(beh) >= 1, "behaviours must be a non-empty list")
        g_len = len(model._grid())
        params: dict[str, list[Any]] = {k: [] for k in ("b0", "c", "g", "s_v", "d", "s_e")}
        counts, rems = [], []
        for j, b in enumerate(beh):
            need(isinstance(b, dict), f"behaviour {j} is not an object")
            cnt = int(b["count"])
            gi = int(b["b3_index"])
            need(cnt >= 1, f"behaviour {j}: count must be >= 1")
            need(0 <= gi < g_len, f"behaviour {j}: b3_index out of range")
            d = finite(b["d"], f"behaviour {j}: d")
            need(d.shape == (4,), f"behaviour {j}: d must have 4 numbers")
            s_v, s_e = float(b["s_v"]), float(b["s_e"])
            need(math.isfinite(s_v) and s_v > 0 and math.isfinite(s_e) and s_e > 0,
                 f"behaviour {j}: precisions must be > 0")
            rem = np.asarray(b["train_remaining"], dtype=np.int64)
            need(rem.ndim == 1 and len(rem) == cnt and bool(np.all(rem >= 0)),
                 f"behaviour {j}: train_remaining must be {cnt} non-negative integers")
            for key, val in (("b0", b["b0"]), ("c", b["c"])):
                finite(val, f"behaviour {j}: {key}")
                params[key].append(float(val))
            params["g"].append(gi)
            params["s_v"].append(s_v)
            params["s_e"].append(s_e)
            params["d"].append(d)
            counts.append(cnt)
            rems.append(rem)
        model.params_ = {k: np.asarray(v) for k, v in params.items()}
        model.params_["g"] = model.params_["g"].astype(np.int64)
        model.counts_ = np.asarray(counts, dtype=np.int64)
        model.n_behaviours_ = len(beh)
        model.n_train_ = int(data["n_train"])
        need(model.n_train_ == int(model.counts_.sum()), "n_train != sum of behaviour counts")
        model.train_remaining_ = rems
        model.train_lives_ = np.asarray(data["train_lives"], dtype=np.int64)
        need(model.train_lives_.ndim == 1 and len(model.train_lives_) >= 1,
             "train_lives must be a non-empty list")
        life = data["life"]
        gmax = int(life["grid_max"])
        need(gmax >= 1, "life.grid_max must be >= 1")
        model.life_grid_ = np.arange(gmax + 1)
        pmf = finite(life["pmf"], "life.pmf")
        need(pmf.shape == (model.n_behaviours_ + 1, gmax + 1),
             f"life.pmf must be {model.n_behaviours_ + 1}x{gmax + 1}")
        need(bool(np.all(pmf >= 0)) and bool(np.allclose(pmf.sum(axis=1), 1.0, atol=1e-6)),
             "life.pmf rows must be non-negative and sum to 1")
        init = finite(life["initial_pmf"], "life.initial_pmf")
        need(init.shape == (gmax + 1,) and bool(np.all(init >= 0))
             and abs(float(init.sum()) - 1.0) < 1e-6, "life.initial_pmf must be a pmf on grid")
        model.life_pmf_ = pmf
        model.initial_pmf_ = init
        model.assignments_ = None  # not stored: training cycles are not part of the model
        return model

"""GP hyperparameters of the patterns: maximum likelihood (ML-II, §3.2.2), the pooled noise
of §3.2.3, and the data scales and eq. 3.9 Monte Carlo draws they are bounded by.

Each pattern has per output ``θ = (σ_x, σ_n, w_x, w_y)`` of the kernel of eq. 3.4; after
every sweep (Algorithm 1) it is set to the maximiser of the pattern's log marginal
likelihood (gradient ascent, warm-started), within data-scaled bounds (:func:`bounds`).
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from ground.motion.dpgp.likelihoods import mult, new_loglik_samples
from ground.motion.dpgp.options import Settings
from ground.motion.dpgp.state import DPGPState, Pattern
from ground.motion.dpgp_prior import DataScale
from ground.motion.gp import optimize_output


def bounds(cfg: Settings, scale: DataScale, d: int) -> np.ndarray:
    """Log-space bounds (4, 2) of ``(σ_x, σ_n, w_x, w_y)`` for output ``d`` in ML-II.

    σ_x within [10⁻², 10²] × the derivative RMS, σ_n within [``min_noise_rel``, 10] × RMS,
    length scales within [w_lo, 10² × extent] with ``w_lo = max(10⁻³ × extent,
    min_length_resolution × resolution)``. Kestrel deviation (the thesis gives no bounds):
    length scales are bounded below by the data's resolution (median nearest-neighbour
    distance between flow-tuple positions, :class:`DataScale`), not only by 10⁻³ of the
    extent: a length scale shorter than the spacing of the inputs makes ``K ≈ σ² I``, a
    signal indistinguishable from white noise, and with σ_n shared by all patterns
    (§3.2.3) ML-II would use it as per-pattern extra noise."""
    r, e = float(scale.rms[d]), scale.extent
    w_lo = max(1e-3 * e, cfg.kernel.min_length_resolution * scale.resolution)
    return np.log(np.array([[1e-2 * r, 1e2 * r], [cfg.kernel.min_noise_rel * r, 1e1 * r],
                            [w_lo, 1e2 * e], [w_lo, 1e2 * e]]))


def set_scale(cfg: Settings, st: DPGPState) -> None:
    """(Re)derive the data scales and the eq. 3.9 Monte Carlo draws (σ_n floored at its
    bound) from all trajectories, then every trajectory's new-pattern likelihoods."""
    Xa = np.concatenate(st.X) if st.X else np.zeros((0, 2))
    Ya = np.concatenate(st.Y) if st.Y else np.zeros((0, 2))
    st.scale = DataScale.from_data(Xa, Ya)
    n_mc = cfg.sampler.n_mc
    st.mc_hyp = cfg.prior.sample(n_mc, st.scale, st.rng)
    lo = np.exp(bounds(cfg, st.scale, 0)[1, 0]), np.exp(bounds(cfg, st.scale, 1)[1, 0])
    st.mc_hyp[:, 0, 1] = np.maximum(st.mc_hyp[:, 0, 1], lo[0])
    st.mc_hyp[:, 1, 1] = np.maximum(st.mc_hyp[:, 1, 1], lo[1])
    st.prior_median = cfg.prior.median(st.scale)
    n = len(st.X)
    st.lnew_s = np.zeros((n, n_mc))
    for i in range(n):
        st.lnew_s[i] = new_loglik_samples(cfg, st, st.X[i], st.Y[i])
    st.lnew = logsumexp(st.lnew_s, axis=1) - np.log(n_mc) if n else np.zeros(0)


def finish_ingest(cfg: Settings, st: DPGPState) -> None:
    """After trajectories were added: data scales (:func:`set_scale`) and, without a fixed
    ``dt``, the integration step = the median sampling interval of the training data."""
    set_scale(cfg, st)
    if cfg.dt is None:
        dts = np.concatenate(st.dts) if st.dts else np.zeros(0)
        st.dt = float(np.median(dts)) if len(dts) else 1.0


def pool_noise(st: DPGPState) -> None:
    """§3.2.3: "the noise parameter σ_n … was fit from the current trajectory set": one σ_n
    per output shared by all patterns, the point-weighted geometric mean of the patterns'
    maximum-likelihood values (later fits keep it fixed)."""
    if not st.patterns:
        return
    w = np.array([st.n_points(p.members) for p in st.patterns.values()], float)
    lsn = np.array([p.log_hyp[:, 1] for p in st.patterns.values()])   # (K, 2)
    st.log_sn = (w[:, None] * lsn).sum(0) / max(w.sum(), 1.0)
    for p in st.patterns.values():
        p.log_hyp = p.log_hyp.copy()
        p.log_hyp[:, 1] = st.log_sn
        p.invalidate()


def _fit_members(cfg: Settings, st: DPGPState, p: Pattern) -> list[int]:
    """The members a fit uses: all, or random ones up to ``max_fit_points`` points."""
    members = list(p.members)
    cap = cfg.approx.max_fit_points
    if st.n_points(members) > cap and len(members) > 1:
        members = list(st.rng.permutation(members))
        keep, tot = [], 0
        for k in members:
            keep.append(int(k))
            tot += len(st.X[k])
            if tot >= cap:
                break
        members = keep
    return members


def fit_hyper(cfg: Settings, st: DPGPState, p: Pattern) -> None:
    """Maximum-likelihood hyperparameters of one pattern (§3.2.2), warm-started from the
    current values (plus a data-driven start for patterns not fitted before); σ_n stays at
    the pooled value when it is shared."""
    members = _fit_members(cfg, st, p)
    X, Y, g = st.gather_groups(members, cfg.approx.max_fit_points)
    if len(X) < 2:
        return
    m = mult(cfg, g)
    new_lh = np.empty((2, 4))
    s = st.scale
    assert s is not None
    shared = cfg.kernel.shared_noise and st.log_sn is not None
    for d in range(2):
        b = bounds(cfg, s, d)
        if shared:
            assert st.log_sn is not None
            b[1] = st.log_sn[d]
        starts = [p.log_hyp[d]]
        if p.fitted_size == 0:
            starts.append(np.log([s.rms[d], 0.3 * s.rms[d], 0.1 * s.extent, 0.1 * s.extent]))
        new_lh[d], _ = optimize_output(X, Y[:, d], np.array(starts), b, maxiter=100, mult=m)
    p.log_hyp = new_lh
    p.fitted_size = len(p.members)
    p.fitted_members = frozenset(p.members)
    p.invalidate()

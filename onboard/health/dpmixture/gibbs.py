"""The Gibbs sampler of Algorithm 3 (thesis §4.1.2, after Rasmussen 2000 / Neal 2000 "alg. 2").

One sweep:

1. for each trajectory i in random order, resample z_i from (eqs. 4.7 / 4.8)::

       p(z_i = j)     ∝ p(v_i|θ_v^j) p(e_i|θ_e^j) · n_{-i,j} / (N − 1 + α)
       p(z_i = new)   ∝ ∫ p(v_i|θ) p(e_i|θ) dH(θ) · α / (N − 1 + α)

   (a behaviour left empty by removing i is dropped; a trajectory opening a new behaviour gets
   the MAP parameters given itself);
2. given z, set each behaviour's θ^j to its MAP (:mod:`~onboard.health.dpmixture.behaviour`);
3. resample α from eq. 4.6 with :func:`kestrel.dirichlet.resample_concentration`, the
   Escobar & West (1995) auxiliary-variable update shared with DPGP. The thesis samples eq. 4.6
   by importance sampling; the auxiliary-variable update samples it exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
from scipy.special import logsumexp

from kestrel.dirichlet import GammaPrior, resample_concentration
from onboard.health.curves import TrajectoryStats
from onboard.health.dpmixture.behaviour import Params, log_likelihood, map_params
from onboard.health.dpmixture.prior import BehaviourPrior

ALPHA_STEPS_PER_SWEEP = 5
"""Escobar–West updates of α after each sweep (the thesis gives no number; several steps
bring α closer to its conditional given K at negligible cost)."""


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


def conditional_log_probs(i: int, z: np.ndarray, n_behaviours: int, loglik_i: np.ndarray,
                          log_marg_i: float, alpha: float) -> np.ndarray:
    """Normalised log p(z_i = j | z_{-i}, θ, α) for j = 0..K-1 and, last, a new behaviour
    (eqs. 4.7 and 4.8), from :func:`site_log_weights`."""
    counts = np.bincount(np.delete(z, i), minlength=n_behaviours)[:n_behaviours].astype(float)
    lw = site_log_weights(loglik_i, counts, log_marg_i, math.log(alpha))
    return lw - logsumexp(lw)


def sweep(prior: BehaviourPrior, st: TrajectoryStats, z: np.ndarray, params: Params,
          log_marg: np.ndarray, alpha: float, rng: np.random.Generator
          ) -> tuple[np.ndarray, Params]:
    """Step 1 of Algorithm 3: resample every z_i once; returns relabelled z and θ (empty
    behaviours dropped). ``log_marg`` is eq. 4.8 per trajectory."""
    n = len(z)
    k = len(params["b0"])
    cap = max(2 * k, 16)
    ll = np.empty((n, cap))
    ll[:, :k] = log_likelihood(st, params)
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
        lw = site_log_weights(ll[i, :k], counts[:k], log_marg[i], log_alpha)
        cw = np.cumsum(np.exp(lw - lw.max()))
        j = min(int(np.searchsorted(cw, u[i] * cw[-1], side="right")), k)
        if j == k:
            one = map_params(prior, st.take(slice(i, i + 1)))
            if counts[old] == 0:
                j = old  # singleton re-opens: its MAP given itself is the new θ
            else:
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
            ll[:, j] = log_likelihood(st, {key: val[:1] for key, val in one.items()})[:, 0]
        z[i] = j
        counts[j] += 1.0
    # drop empty behaviours and relabel 0..K'-1
    used = np.flatnonzero(counts[:k] > 0)
    relabel = np.full(k, -1, dtype=np.int64)
    relabel[used] = np.arange(len(used))
    new_params = {key: np.asarray(val)[used] for key, val in plist.items()}
    return relabel[z], new_params


@dataclass
class Chain:
    """State of the sampler after its last sweep, and the traces of α and K per sweep."""

    assignments: np.ndarray
    params: Params
    alpha: float
    alpha_trace: list[float] = field(default_factory=list)
    n_behaviours_trace: list[int] = field(default_factory=list)


def run_chain(prior: BehaviourPrior, alpha_prior: GammaPrior, st: TrajectoryStats,
              log_marg: np.ndarray, n_sweeps: int, rng: np.random.Generator,
              progress: Callable[[Iterable[int]], Iterable[int]] | None = None) -> Chain:
    """Algorithm 3 from one behaviour holding every trajectory and α at its prior mean."""
    n = len(log_marg)
    z = np.zeros(n, dtype=np.int64)
    chain = Chain(z, map_params(prior, st.sum_by(z, 1)), alpha_prior.mean)
    sweeps: Iterable[int] = range(int(n_sweeps))
    if progress is not None:
        sweeps = progress(sweeps)
    for _ in sweeps:
        z, params = sweep(prior, st, chain.assignments, chain.params, log_marg, chain.alpha,
                          rng)
        chain.assignments = z
        chain.params = map_params(prior, st.sum_by(z, len(params["b0"])))
        k = len(chain.params["b0"])
        chain.alpha = resample_concentration(chain.alpha, k, n, alpha_prior, rng,
                                             n_steps=ALPHA_STEPS_PER_SWEEP)
        chain.alpha_trace.append(chain.alpha)
        chain.n_behaviours_trace.append(k)
    return chain

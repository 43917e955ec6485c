"""The cooling-behaviour model as an estimator: fit (Algorithm 3), predict (eq. 4.10), files."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError
from kestrel.dirichlet import GammaPrior
from onboard.health.curves import Normalisation, TrajectoryStats, compute_stats, stats_from_arrays
from onboard.health.data import CoolingCycle
from onboard.health.dpmixture.behaviour import log_likelihood
from onboard.health.dpmixture.densities import logsumexp_rows
from onboard.health.dpmixture.gibbs import run_chain
from onboard.health.dpmixture.lifetimes import life_tables
from onboard.health.dpmixture.marginal import log_marginal_new
from onboard.health.dpmixture.model_io import decode_learned, decode_settings, encode, read_json
from onboard.health.dpmixture.prior import BehaviourPrior

DEFAULT_ALPHA_PRIOR = GammaPrior(1.0, 1.0)
"""α ~ Gamma(shape 1, rate 1): exponential with mean 1 (the thesis gives no value)."""
DEFAULT_PRIOR = BehaviourPrior()

_LEARNED = ("norm_", "alpha_", "mc_draws_", "params_", "counts_", "n_behaviours_", "n_train_",
            "train_remaining_", "train_ages_", "train_lives_", "life_grid_", "life_pmf_",
            "initial_pmf_")


class CoolingBehaviourModel:
    """DP mixture of cooling behaviours (thesis §4.1.2, Algorithm 3; scikit-learn style).

    Parameters
    ----------
    alpha_prior : prior on the DP concentration α (eqs. 4.4-4.6), a
        :class:`kestrel.dirichlet.GammaPrior` or a ``(shape, rate)`` pair: density
        ∝ α^{shape−1} e^{−rate·α}, mean shape/rate. The thesis writes G(a_α, b_α) in its
        shape–scale form (eq. A.1); kestrel states every α prior as shape and rate, as DPGP
        does, so a thesis b_α is ``rate = 1/b_α``. The thesis gives no value; the default
        (1, 1) is the exponential prior with mean 1.
    prior : the base measure H, :class:`~onboard.health.dpmixture.prior.BehaviourPrior`.
    n_sweeps : Gibbs sweeps of Algorithm 3 (the thesis gives no number; default 30).
    n_mc : Monte Carlo draws per trajectory for the eq. 4.8 integral (default 32).
    sigma_l : width in cycles of the Gaussians of eq. 4.9 (the thesis used 25).
    random_state : seed (int) or None.

    Learned attributes: ``norm_``, ``params_`` (dict of arrays over behaviours: b0, c, g,
    s_v, d, s_e), ``behaviours_`` (the same per behaviour, in the thesis's b0..b3 form),
    ``alpha_``, ``assignments_`` [N], ``n_behaviours_``, ``counts_`` [M], ``n_train_``,
    ``train_remaining_`` (one int array per behaviour), ``train_lives_``, ``life_grid_`` [L],
    ``life_pmf_`` [M+1, L], ``initial_pmf_`` [L] (smoothed training cycles-to-death: the
    tracker's prior at cycle 0), ``mc_draws_`` [n_mc], ``alpha_trace_``,
    ``n_behaviours_trace_``.
    """

    def __init__(
        self,
        *,
        alpha_prior: GammaPrior | tuple[float, float] = DEFAULT_ALPHA_PRIOR,
        prior: BehaviourPrior = DEFAULT_PRIOR,
        n_sweeps: int = 30,
        n_mc: int = 32,
        sigma_l: float = 25.0,
        random_state: int | None = None,
    ) -> None:
        self.alpha_prior = alpha_prior
        self.prior = prior
        self.n_sweeps = n_sweeps
        self.n_mc = n_mc
        self.sigma_l = sigma_l
        self.random_state = random_state

    def get_params(self) -> dict[str, Any]:
        """Constructor arguments (``alpha_prior`` as a :class:`GammaPrior`)."""
        return {"alpha_prior": self._alpha_prior(), "prior": self.prior,
                "n_sweeps": self.n_sweeps, "n_mc": self.n_mc, "sigma_l": self.sigma_l,
                "random_state": self.random_state}

    def _alpha_prior(self) -> GammaPrior:
        try:
            return GammaPrior.of(self.alpha_prior)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"alpha_prior must be a GammaPrior or (shape, rate): {exc}"
                             ) from None

    def _validate(self) -> GammaPrior:
        alpha_prior = self._alpha_prior()
        if not isinstance(self.prior, BehaviourPrior):
            raise ValueError(f"prior must be a BehaviourPrior, got {type(self.prior).__name__}")
        if int(self.n_sweeps) < 1 or int(self.n_mc) < 1:
            raise ValueError("n_sweeps and n_mc must be >= 1")
        if not float(self.sigma_l) > 0:
            raise ValueError("sigma_l must be > 0")
        return alpha_prior

    # ------------------------------------------------------------------ fit
    def fit(self, cycles: Sequence[CoolingCycle], remaining: Sequence[int] | np.ndarray, *,
            progress: Callable[[Iterable[int]], Iterable[int]] | None = None
            ) -> CoolingBehaviourModel:
        """Learn behaviours from training cycles and their remaining lives (Algorithm 3).

        ``progress``: optional callable wrapping the sweep iterable (e.g. kestrel.progress).
        """
        alpha_prior = self._validate()
        cycles = list(cycles)
        remaining = np.asarray(remaining, dtype=np.int64)
        if len(cycles) < 2 or len(remaining) != len(cycles):
            raise ValueError("need at least two cycles and one remaining life per cycle")
        rng = np.random.default_rng(self.random_state)
        self.norm_ = Normalisation.from_cycles(cycles)
        st = compute_stats(cycles, self.norm_, self.prior.grid)
        self.mc_draws_ = rng.standard_normal(int(self.n_mc))
        log_marg = log_marginal_new(self.prior, st, self.mc_draws_)
        chain = run_chain(self.prior, alpha_prior, st, log_marg, int(self.n_sweeps), rng,
                          progress)
        self.alpha_trace_ = chain.alpha_trace
        self.n_behaviours_trace_ = chain.n_behaviours_trace
        # order behaviours by mean remaining life (purely cosmetic; ids stay stable per model)
        z, params = chain.assignments, chain.params
        k = len(params["b0"])
        mean_rem = np.bincount(z, weights=remaining, minlength=k) / np.bincount(z, minlength=k)
        order = np.argsort(mean_rem, kind="stable")
        relabel = np.empty(k, dtype=np.int64)
        relabel[order] = np.arange(k)
        self._set_learned({key: val[order] for key, val in params.items()}, relabel[z],
                          chain.alpha, remaining, cycles)
        return self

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
        ages = np.array([int(c.cycle) for c in cycles], dtype=np.int64)
        self.train_ages_ = [ages[z == j] for j in range(k)]
        ctd: dict[str, int] = {}
        for c, r in zip(cycles, remaining, strict=True):
            ctd[c.pack_id] = int(r) + int(c.cycle)
        self.train_lives_ = np.array(sorted(ctd.values()), dtype=np.int64)
        tables = life_tables(self.train_remaining_, self.train_lives_, float(self.sigma_l))
        self.life_grid_, self.life_pmf_, self.initial_pmf_ = (tables.grid, tables.pmf,
                                                              tables.initial)

    # ------------------------------------------------------------------ prediction
    @property
    def behaviours_(self) -> list[dict[str, Any]]:
        """Each behaviour's θ^j in the thesis's form (b0..b3, s_v, d0..d3, s_e) and size."""
        p = self.params_
        mu2 = self.prior.mu_v[2]
        e2 = math.exp(mu2)
        return [{"b0": float(p["b0"][j]), "b1": float(p["c"][j]) / e2, "b2": mu2,
                 "b3": float(self.prior.grid[p["g"][j]]), "s_v": float(p["s_v"][j]),
                 "d": [float(x) for x in p["d"][j]], "s_e": float(p["s_e"][j]),
                 "count": int(self.counts_[j])} for j in range(self.n_behaviours_)]

    def stats_for(self, cycles: Sequence[CoolingCycle]) -> TrajectoryStats:
        """Sufficient statistics of ``cycles`` in this model's normalisation and b3 grid."""
        return compute_stats(cycles, self.norm_, self.prior.grid)

    def log_likelihood(self, st: TrajectoryStats) -> np.ndarray:
        """log p(v_i|θ_v^j) p(e_i|θ_e^j) (eqs. 4.2 × 4.3) for trajectories × behaviours [N,M]."""
        return log_likelihood(st, self.params_)

    def behaviour_posteriors(self, cycles: Sequence[CoolingCycle]) -> np.ndarray:
        """p(j | trajectory) for many trajectories → [n, M+1] (last column: new behaviour)."""
        return self._posteriors_from_stats(self.stats_for(cycles))

    def _posteriors_from_stats(self, st: TrajectoryStats) -> np.ndarray:
        """Eqs. 4.4/4.5 × 4.7/4.8 for a new trajectory: ∝ p(x|θ_j) n_j and ∫p(x|θ)dH · α."""
        ll = log_likelihood(st, self.params_)
        lm = log_marginal_new(self.prior, st, self.mc_draws_)
        lp = np.column_stack([ll + np.log(self.counts_), lm + math.log(self.alpha_)])
        return np.exp(lp - logsumexp_rows(lp)[:, None])

    def behaviour_posterior(self, t: np.ndarray, v: np.ndarray, e: np.ndarray) -> np.ndarray:
        """p(j | t, v, e) [M+1] for one trajectory (raw units, as measured)."""
        t, v, e = (np.asarray(x, float).ravel() for x in (t, v, e))
        if not (len(t) == len(v) == len(e)) or len(t) < 2:
            raise ValueError("t, v, e must have the same length >= 2")
        tn, vn, en = self.norm_.apply(t, v, e)
        st = stats_from_arrays(tn, vn, en, np.array([len(t)]), self.prior.grid)
        return self._posteriors_from_stats(st)[0]

    def predict_pmf(self, t: np.ndarray, v: np.ndarray, e: np.ndarray) -> np.ndarray:
        """Eq. 4.10: p(l | trajectory) = Σ_j p(l | j) p(j | trajectory) on ``life_grid_``."""
        return self.behaviour_posterior(t, v, e) @ self.life_pmf_

    def predict_curves(self, t: np.ndarray, behaviour: int) -> tuple[np.ndarray, np.ndarray]:
        """Characteristic voltage (eq. 4.2) and temperature (eq. 4.3) curves of a behaviour at
        times t, in raw units."""
        p = self.params_
        nm = self.norm_
        tn = (np.asarray(t, float) - nm.t_mean) / nm.t_scale
        b3 = self.prior.grid[p["g"][behaviour]]
        vn = p["b0"][behaviour] + p["c"][behaviour] * np.exp(np.clip(b3 * tn, -300, 300))
        en = np.polyval(p["d"][behaviour][::-1], tn)
        return vn * nm.v_scale + nm.v_mean, en * nm.e_scale + nm.e_mean

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict[str, Any]:
        """The model file's JSON object (:mod:`~onboard.health.dpmixture.model_io`)."""
        return encode(self.get_params(), {k: getattr(self, k) for k in _LEARNED})

    @classmethod
    def from_dict(cls, data: Any) -> CoolingBehaviourModel:
        """A fitted model from a model file's JSON object; bad content → InputError."""
        settings = decode_settings(data)
        learned = decode_learned(data, settings)
        model = cls(**settings)
        for key, value in learned.items():
            setattr(model, key, value)
        return model

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the model as JSON atomically (temp file in the same dir, fsync, os.replace)."""
        write_json_atomic(path, self.to_dict(), separators=(",", ":"))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CoolingBehaviourModel:
        """Read and validate a model file; any problem → InputError with a one-line reason
        naming the file."""
        name = os.fspath(path)
        data = read_json(name)
        try:
            return cls.from_dict(data)
        except InputError as exc:
            raise InputError(f"{name}: {exc}") from None
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise InputError(f"{name}: invalid model: {type(exc).__name__}: {exc}") from None

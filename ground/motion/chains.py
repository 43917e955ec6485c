"""Posterior averaging over independent Gibbs chains of :class:`~ground.motion.dpgp.DPGP`.

One DPGP fit ends in one state of its Gibbs chain: one partition ``z`` of the training
trajectories into patterns and one set of hyperparameters θ. The posterior predictive of
§3.2.2 averages over that posterior, not just over the patterns of one state:

    p(x* | D) = Σ_z p(z | D) p(x* | z, θ_z, D)  ≈  (1/C) Σ_c p(x* | z⁽ᶜ⁾, θ⁽ᶜ⁾, D),

with ``z⁽ᶜ⁾`` the final state of chain ``c`` of ``C`` chains run from different seeds (a
Monte Carlo estimate with equal weights; §3.3.2 averages its completions the same way).
Each chain's prediction is its moment-matched pattern mixture (eq. 3.5 pushed through
:meth:`DPGP.predict`); the C Gaussians are moment-matched once more into one
(:func:`~ground.motion.moment_matching.mix_gaussians`). Independent chains, not successive
sweeps of one chain: after its first sweeps a chain's state barely moves, while chains
from different seeds settle in different partitions (docs/results/ch3.md measures both).

Cost: C fits (one task each on :mod:`kestrel.executor`: ``n_jobs`` local processes or a Ray
cluster) and C predictions.
Chains fitted elsewhere (e.g. ``ground train --seed S`` in separate processes, saved as
model files) are averaged with :meth:`DPGPChains.from_models`.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import numpy as np

from ground.motion.base import Prediction
from ground.motion.dpgp import DPGP
from ground.motion.moment_matching import mix_gaussians
from kestrel.executor import Executor, make_executor
from kestrel.tracks.trajectory import Trajectory


def _fit_one(params: dict, seed: int | None, trajectories: list[Trajectory]) -> DPGP:
    return DPGP(random_state=seed, **params).fit(trajectories)


class DPGPChains:
    """``n_chains`` DPGP models fitted from seeds ``random_state + c`` (c = 0 … C−1; all
    unseeded if ``random_state`` is None) and predicting as their equal-weight mixture.

    Parameters
    ----------
    n_chains : int
        Number of independent chains C (1 reproduces a single :class:`DPGP`).
    random_state : int or None
        Seed of chain 0; chain c uses ``random_state + c``.
    dpgp_params : dict or None
        Constructor arguments shared by every chain (not ``random_state``), e.g.
        :func:`ground.motion.dpgp.presets.preset_params` of a preset.
    n_jobs : int
        Processes used to fit the chains (1: in this process, one after another).
    executor : kestrel.executor.Executor or None
        Where the chains are fitted, one task per chain (e.g. a Ray cluster); None: ``n_jobs``
        local processes. The chains are the same wherever they run (chain c: seed
        ``random_state + c``).

    Attributes
    ----------
    chains_ : list[DPGP], the fitted chains
    n_patterns_ : list[int], patterns of each chain
    """

    def __init__(self, n_chains: int = 3, random_state: int | None = None,
                 dpgp_params: dict | None = None, n_jobs: int = 1,
                 executor: Executor | None = None) -> None:
        self.n_chains = n_chains
        self.random_state = random_state
        self.dpgp_params = dpgp_params
        self.n_jobs = n_jobs
        self.executor = executor
        self._validate()

    def _validate(self) -> None:
        if int(self.n_chains) < 1:
            raise ValueError("n_chains must be >= 1")
        if int(self.n_jobs) < 1:
            raise ValueError("n_jobs must be >= 1")
        params = dict(self.dpgp_params or {})
        if "random_state" in params:
            raise ValueError("set the seed with random_state, not in dpgp_params")
        DPGP(**params)   # validates every shared constructor argument now

    def _seeds(self) -> list[int | None]:
        if self.random_state is None:
            return [None] * int(self.n_chains)
        return [int(self.random_state) + c for c in range(int(self.n_chains))]

    @classmethod
    def from_models(cls, models: Sequence[DPGP]) -> DPGPChains:
        """Average already fitted chains (e.g. loaded model files). They must have been
        fitted on the same training tracks (the same ``track_ids_``, in any order);
        ``ValueError`` otherwise, or if one is not fitted."""
        models = list(models)
        if not models:
            raise ValueError("from_models needs at least one fitted DPGP")
        for k, m in enumerate(models):
            if not isinstance(m, DPGP) or not hasattr(m, "patterns_"):
                raise ValueError(f"model {k} is not a fitted DPGP")
        ids = sorted(models[0].track_ids_)
        for k, m in enumerate(models[1:], start=1):
            if sorted(m.track_ids_) != ids:
                raise ValueError(f"model {k} was trained on other tracks than model 0 "
                                 f"({len(m.track_ids_)} against {len(ids)}); chains average "
                                 f"fits of the same data")
        out = cls(len(models))   # random_state None: the chains' seeds are their own
        out.chains_ = models
        out.n_patterns_ = [m.n_patterns_ for m in models]
        return out

    def fit(self, trajectories: Sequence[Trajectory]) -> DPGPChains:
        """Fit every chain on the same trajectories."""
        self._validate()
        trajs = list(trajectories)
        params = dict(self.dpgp_params or {})
        seeds = self._seeds()
        ex = make_executor(jobs=min(int(self.n_jobs), len(seeds))) if self.executor is None \
            else self.executor
        tasks = {f"chain {c} (seed {s})": s for c, s in enumerate(seeds)}
        self.chains_ = ex.map(partial(_fit_one, params, trajectories=trajs), tasks).values()
        self.n_patterns_ = [m.n_patterns_ for m in self.chains_]
        return self

    def predict(self, history: Trajectory, horizons_s: np.ndarray, mode: str = "average"
                ) -> Prediction:
        """Positions ``horizons_s`` seconds after the last fix of ``history``: the
        moment-matched equal-weight mixture of the chains' :meth:`DPGP.predict`
        (``mode`` as there). Returns ``Prediction(mean (H, 2), cov (H, 2, 2))``."""
        if not hasattr(self, "chains_"):
            raise RuntimeError("DPGPChains is not fitted; call fit() first")
        preds = [m.predict(history, horizons_s, mode) for m in self.chains_]
        if len(preds) == 1:
            return preds[0]
        # p(x*) ≈ (1/C) Σ_c N(μ_c, Σ_c), matched to one Gaussian
        mean, cov = mix_gaussians(np.ones(len(preds)), np.stack([p.mean for p in preds]),
                                  np.stack([p.cov for p in preds]))
        return Prediction(mean, cov)

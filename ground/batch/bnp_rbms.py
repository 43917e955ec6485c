"""RBMS for Bayesian nonparametric models by data removal (thesis §5.4.1-5.4.2).

In a nonparametric model the data are part of the model, so the search moves through the
model class by changing the data the model is conditioned on; the thesis tested "stochastically
removing data, which proved sufficient" (§5.4.2) and left the schedule open. Ours (recorded
in the results): greedy stochastic search; each move drops the kept transitions within a
random radius of a random kept transition (a local chunk of data), refits the per-action GPs
with the MAP kernels fixed, plans, and scores the policy by MFMC (unchanged from §5.1.1); the
move is kept when the MFMC estimate improves. ``n_moves`` moves (default 40), radii uniform in
``radius`` (default 0.05-0.3 in state units).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ground.batch.gp_model import GPActionModel, fit_gp_model
from ground.batch.mfmc import MFMC
from ground.batch.transitions import Transitions
from kestrel.cli import InputError


@dataclass(frozen=True)
class RemovalConfig:
    """Settings of the data-removal search (all our choices)."""

    n_moves: int = 40
    radius: tuple[float, float] = (0.05, 0.3)
    min_kept: int = 10
    seed: int = 0


@dataclass
class DataRemovalRBMS:
    """Greedy data-removal search; learned: ``model_``, ``policy_``, ``estimate_``,
    ``keep_`` (the kept rows), ``trace_`` (value per move, accepted or not)."""

    data: Transitions
    n_actions: int
    planner: Callable[[GPActionModel], Callable[[np.ndarray], np.ndarray]]
    mfmc: MFMC
    start_states: np.ndarray
    config: RemovalConfig

    def _score(self, model: GPActionModel):
        policy = self.planner(model)
        return policy, self.mfmc.evaluate(policy, self.start_states)

    def fit(self, map_model: GPActionModel) -> DataRemovalRBMS:
        cfg = self.config
        if cfg.n_moves < 0 or cfg.radius[0] <= 0 or cfg.radius[1] < cfg.radius[0]:
            raise InputError("bnp-rbms: need n_moves >= 0 and 0 < radius low <= high")
        rng = np.random.default_rng(cfg.seed)
        kernels = tuple(gp.kernel_ for gp in map_model.gps)
        keep = np.zeros(len(self.data), bool)
        for rows in map_model.rows:
            keep[rows] = True
        model = map_model
        policy, est = self._score(model)
        self.trace_ = [{"move": 0, "value": est.value, "kept": int(keep.sum()),
                        "accepted": True}]
        for move in range(1, cfg.n_moves + 1):
            centre = self.data.observations[rng.choice(np.flatnonzero(keep))]
            r = rng.uniform(*cfg.radius)
            near = np.abs(self.data.observations - centre).max(axis=1) <= r
            cand = keep & ~near
            counts = np.bincount(self.data.actions[cand], minlength=self.n_actions)
            if counts.min() < cfg.min_kept:
                self.trace_.append({"move": move, "value": None, "kept": int(cand.sum()),
                                    "accepted": False})
                continue
            m = fit_gp_model(self.data, self.n_actions, keep=cand, kernels=kernels)
            pol, e = self._score(m)
            ok = e.value > est.value
            self.trace_.append({"move": move, "value": e.value, "kept": int(cand.sum()),
                                "accepted": bool(ok)})
            if ok:
                keep, model, policy, est = cand, m, pol, e
        self.keep_, self.model_, self.policy_, self.estimate_ = keep, model, policy, est
        return self

"""Behaviour given life *and age*: eq. 4.9 restricted to the members of a life stage.

Thesis §4.1.2 predicts remaining life from the behaviour's own empirical distribution (eq. 4.9)::

    p(l | j) ∝ Σ_{i: z_i = j} N(l; l_i, σ_l²)

Every training trajectory i also carries the cycles its pack had already survived, its age
c_i. A behaviour that pools trajectories from very different life stages (the confusion the
thesis names in §4.2.2: a short pack near death cools like a long pack in mid-life) then has a
wide, often bimodal p(l | j), although its members *of a given age* are not mixed: a long pack
reaches that behaviour hundreds of cycles later than a short one. The pack being filtered has
survived c cycles, which the thesis's model allows us to condition on. kestrel smooths the
members over age with the same kind of kernel as eq. 4.9 (bandwidth σ_c, in cycles)::

    J(j, l; c) = Σ_{i: z_i = j} N(c; c_i, σ_c²) N(l; l_i, σ_l²)                  (eq. 4.9 × age)
    J(new, l; c) = α/N Σ_i N(c; c_i, σ_c²) N(l; l_i, σ_l²)         (DP weight of a new behaviour)
    q(j | l, c) = J(j, l; c) / Σ_k J(k, l; c)

For σ_c → ∞ this is the age-free q(j | l) = w_j p(l | j) / Σ_k w_k p(l | k) of
:class:`~onboard.health.filters.LifeModel` (up to eq. 4.9's renormalisation of each row on the
grid). A floor ε on the age weights (``AGE_FLOOR``) makes q fall back to that age-free form where
no training member was near age c (a pack older than any the stand saw). σ_c is kestrel's
choice (the thesis has no age kernel): σ_c = σ_l by default, both in cycles.

The filters need q at the pack's current age only. Ages (the members' and the pack's) are
rounded to a grid of step ``age_step`` = σ_c / 5 cycles; the members' smoothed life rows are
precomputed once per (behaviour, age on the grid), so building q at one age is a weighted sum
of the rows within 5 σ_c, and the last tables are cached (one build every ``age_step`` cycles).
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.sparse import csr_matrix

AGE_FLOOR = 1e-6
"""Weight ε added to every member's age kernel (relative to its peak 1): ages no member
reaches fall back to the age-free q(j | l)."""


_TABLES: weakref.WeakKeyDictionary[object, tuple[tuple[int, float | None], StageTable]] = \
    weakref.WeakKeyDictionary()


class StageTable:
    """q(j | l, c) [M+1, G] of the module docstring for one trained model.

    ``behaviour`` [N] (0..M−1), ``age`` [N] and ``remaining`` [N] describe the training
    trajectories; ``alpha`` is the DP concentration, ``size`` the life grid length G.
    """

    def __init__(self, behaviour: np.ndarray, age: np.ndarray, remaining: np.ndarray, *,
                 n_behaviours: int, alpha: float, size: int, sigma_l: float,
                 sigma_age: float | None = None) -> None:
        z = np.asarray(behaviour, np.int64)
        c = np.asarray(age, float)
        r = np.asarray(remaining, np.int64)
        if not (z.shape == c.shape == r.shape) or z.ndim != 1 or len(z) == 0:
            raise ValueError("behaviour, age and remaining must be equal-length 1-D arrays")
        if np.any((z < 0) | (z >= n_behaviours)):
            raise ValueError("behaviour index out of range")
        if not sigma_l > 0 or (sigma_age is not None and not sigma_age > 0):
            raise ValueError("sigma_l and sigma_age must be > 0")
        self.n_behaviours = int(n_behaviours)
        self.alpha = float(alpha)
        self.size = int(size)
        self.sigma_l = float(sigma_l)
        self.sigma_age = float(sigma_l if sigma_age is None else sigma_age)
        self.age_step = max(1, int(round(self.sigma_age / 5)))
        self._n = len(z)
        # the members' smoothed life rows, one per (behaviour, age on the grid), sorted by j
        bins = np.rint(c / self.age_step).astype(np.int64)
        width = int(bins.max()) + 1
        pairs, inv = np.unique(z * width + bins, return_inverse=True)
        r = np.clip(r, 0, self.size - 1)
        hist = np.bincount(inv * self.size + r, minlength=len(pairs) * self.size)
        self._rows = gaussian_filter1d(hist.reshape(len(pairs), self.size).astype(float),
                                       self.sigma_l, axis=1, mode="constant")
        self._pair_j = pairs // width
        self._pair_age = (pairs % width).astype(float) * self.age_step
        self._floor = AGE_FLOOR * self._by_behaviour(np.ones(len(pairs), bool),
                                                     np.ones(len(pairs)))
        self._members = (z, c, r)
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self.cache_size = 4

    def _by_behaviour(self, sel: np.ndarray, wi: np.ndarray) -> np.ndarray:
        """Σ over the selected (behaviour, age) rows, weighted by ``wi``, per behaviour [M, G]
        (a sparse weight matrix times the rows: the cost grows with the rows selected)."""
        idx = np.flatnonzero(sel)
        weights = csr_matrix((wi, (self._pair_j[idx], idx)),
                             shape=(self.n_behaviours, len(self._pair_j)))
        return np.asarray(weights @ self._rows)

    @classmethod
    def of(cls, model: object, sigma_age: float | None = None) -> StageTable | None:
        """From a fitted :class:`~onboard.health.dpmixture.CoolingBehaviourModel`; None when
        the model carries no training ages (files written before ages were stored). One table
        per model is kept (every pack's tracker of a monitor shares it)."""
        ages: Sequence[np.ndarray] | None = getattr(model, "train_ages_", None)
        if ages is None:
            return None
        key = (id(ages), sigma_age)
        cached = _TABLES.get(model)
        if cached is not None and cached[0] == key:
            return cached[1]
        rems = model.train_remaining_  # type: ignore[attr-defined]
        z = np.concatenate([np.full(len(a), j) for j, a in enumerate(ages)])
        table = cls(z, np.concatenate(ages), np.concatenate(rems),
                    n_behaviours=len(ages), alpha=float(model.alpha_),  # type: ignore[attr-defined]
                    size=len(model.life_grid_),  # type: ignore[attr-defined]
                    sigma_l=float(model.sigma_l), sigma_age=sigma_age)  # type: ignore[attr-defined]
        _TABLES[model] = (key, table)
        return table

    def members(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(behaviour, age, remaining) of the training trajectories."""
        return self._members

    def _build(self, c: float) -> np.ndarray:
        # J(j, l; c) = Σ_i [N(c; c_i, σ_c²) + ε] N(l; l_i, σ_l²) (age kernel peak 1), the age
        # kernel cut at 5 σ_c (below 4e-6 of its peak), ε's share precomputed
        near = np.abs(c - self._pair_age) <= 5 * self.sigma_age
        wi = np.exp(-0.5 * ((c - self._pair_age) / self.sigma_age) ** 2)
        joint = np.empty((self.n_behaviours + 1, self.size))
        joint[:-1] = self._by_behaviour(near, wi[near]) + self._floor
        joint[-1] = joint[:-1].sum(axis=0) * (self.alpha / self._n)
        joint += 1e-300
        # q(j | l, c) = J(j, l; c) / Σ_k J(k, l; c)
        return joint / joint.sum(axis=0, keepdims=True)

    def behaviour_given_life(self, cycle: int) -> np.ndarray:
        """q(j | l, c) [M+1, G] at age ``cycle`` (rounded to the age grid, cached)."""
        key = int(round(max(float(cycle), 0.0) / self.age_step))
        q = self._cache.get(key)
        if q is None:
            q = self._build(key * self.age_step)
            self._cache[key] = q
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return q

    def spread_by_age(self, width: float = 50.0) -> float:
        """Count-weighted sd of remaining life inside behaviour × age band (``width`` cycles):
        how much of eq. 4.9's within-behaviour spread the age removes (docs/results)."""
        z, c, r = self._members
        band = np.floor(c / width).astype(np.int64)
        key = z * (int(band.max()) + 1) + band
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        mean = np.bincount(inv, weights=r) / cnt
        var = np.bincount(inv, weights=(r - mean[inv]) ** 2) / cnt
        return float(cnt @ np.sqrt(var) / cnt.sum())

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

The filters need q at the pack's current age only, and only for the few behaviours in play
(those with evidence, :data:`~onboard.health.filters.EVIDENCE_FLOOR`). Ages (the members' and
the pack's) are rounded to a grid of step ``age_step`` = σ_c / 5 cycles; the members' smoothed
life rows are precomputed once per (behaviour, age on the grid). The denominator
Σ_k J(k, l; c) = (1 + α/N) Σ_{j<M} J(j, l; c) is precomputed for every age on the grid (one
matrix product per model), so q(j | ·, c) for one behaviour j is a weighted sum of j's rows
within 5 σ_c divided by it (:class:`AgeRows`, O(rows of j × G)); a full table at one age costs
what one row costs times M + 1.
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
        self._bounds = np.searchsorted(self._pair_j, np.arange(self.n_behaviours + 1))
        self._members = (z, c, r)
        # Σ_{j<M} J(j, l; c) at every age on the grid up to the last one any member reaches
        # (the last age is past every member's 5 σ_c: the floor alone, used for older ages)
        n_keys = int(np.ceil((self._pair_age.max() + 5 * self.sigma_age) / self.age_step)) + 2
        ages = np.arange(n_keys)[:, None] * float(self.age_step)
        self._totals = (self._age_weights(ages, self._pair_age[None, :]) @ self._rows
                        + self._floor.sum(axis=0))
        self._cache: OrderedDict[int, AgeRows] = OrderedDict()
        self.cache_size = 4

    def _age_weights(self, c: np.ndarray | float, age: np.ndarray) -> np.ndarray:
        """N(c; c_i, σ_c²) with peak 1, cut at 5 σ_c (below 4e-6 of its peak)."""
        w = np.exp(-0.5 * ((c - age) / self.sigma_age) ** 2)
        return np.where(np.abs(c - age) <= 5 * self.sigma_age, w, 0.0)

    def _total(self, key: int) -> np.ndarray:
        """Σ_{j<M} J(j, l; c) [G] at age key·``age_step`` (the floor alone past the last)."""
        return self._totals[min(key, len(self._totals) - 1)]

    def _behaviour_row(self, j: int, key: int) -> np.ndarray:
        """J(j, l; c) [G] at age key·``age_step``: j's rows within 5 σ_c, plus the floor."""
        lo, hi = self._bounds[j], self._bounds[j + 1]
        w = self._age_weights(key * float(self.age_step), self._pair_age[lo:hi])
        near = np.flatnonzero(w)
        return w[near] @ self._rows[lo + near] + self._floor[j]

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

    def at(self, cycle: int) -> AgeRows:
        """q(j | l, c) at age ``cycle`` (rounded to the age grid), row by row on demand; the
        last ``cache_size`` ages are kept."""
        key = int(round(max(float(cycle), 0.0) / self.age_step))
        q = self._cache.get(key)
        if q is None:
            q = AgeRows(self, key)
            self._cache[key] = q
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return q

    def behaviour_given_life(self, cycle: int) -> np.ndarray:
        """The full q(j | l, c) [M+1, G] at age ``cycle``."""
        q = self.at(cycle)
        return q[np.arange(len(q))]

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


class AgeRows:
    """q(j | l, c) [M+1, G] of one :class:`StageTable` at one age, computed row by row when
    indexed (``q[rows]`` → [len(rows), G]); rows are kept once computed::

        q(j | l, c) = (J(j, l; c) + 10⁻³⁰⁰) / Σ_k (J(k, l; c) + 10⁻³⁰⁰)
        J(new, l; c) = α/N Σ_{j<M} J(j, l; c)

    (the 10⁻³⁰⁰ keeps q defined where no member has mass: there it is uniform over j)."""

    def __init__(self, table: StageTable, key: int) -> None:
        self._table = table
        self._key = key
        m = table.n_behaviours
        tot = table._total(key)
        share = table.alpha / table._n
        self._norm = tot * (1.0 + share) + (m + 1) * 1e-300
        self._rows: dict[int, np.ndarray] = {m: (tot * share + 1e-300) / self._norm}

    def __len__(self) -> int:
        return self._table.n_behaviours + 1

    def _row(self, j: int) -> np.ndarray:
        r = self._rows.get(j)
        if r is None:
            if not 0 <= j < len(self):
                raise IndexError(f"behaviour {j} out of range")
            r = (self._table._behaviour_row(j, self._key) + 1e-300) / self._norm
            self._rows[j] = r
        return r

    def __getitem__(self, rows: np.ndarray) -> np.ndarray:
        idx = np.atleast_1d(np.asarray(rows, np.int64))
        if len(idx) == 0:
            return np.empty((0, self._table.size))
        return np.stack([self._row(int(j)) for j in idx])

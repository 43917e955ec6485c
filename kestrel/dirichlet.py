"""The Dirichlet-process concentration α: its Gamma prior and its Gibbs update.

Both of kestrel's Dirichlet-process mixtures resample α the same way: the cooling-behaviour
model of thesis §4.1 (eq. 4.6) and DPGP's motion patterns (thesis §3.2, Algorithm 1). The
prior is always stated as **shape and rate**, :math:`\\alpha \\sim \\mathrm{Gamma}(a, b)` with
density :math:`\\propto \\alpha^{a-1} e^{-b\\alpha}` and mean :math:`a / b`.

Given K occupied clusters among n items the posterior is (Antoniak 1974; thesis eq. 4.6)

.. math:: p(\\alpha \\mid K, n) \\propto \\alpha^{K}\\,
          \\frac{\\Gamma(\\alpha)}{\\Gamma(\\alpha + n)}\\; \\mathrm{Gamma}(\\alpha; a, b),

sampled exactly by the auxiliary-variable method of Escobar & West (1995, §6, eqs. 13–14):

.. math:: \\eta \\mid \\alpha \\sim \\mathrm{Beta}(\\alpha + 1, n), \\qquad
          \\frac{\\pi}{1 - \\pi} = \\frac{a + K - 1}{n\\,(b - \\log\\eta)},

.. math:: \\alpha \\mid \\eta \\sim \\pi\\,\\mathrm{Gamma}(a + K,\\; b - \\log\\eta)
          + (1 - \\pi)\\,\\mathrm{Gamma}(a + K - 1,\\; b - \\log\\eta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GammaPrior:
    """Gamma(shape, rate) prior on the concentration α (mean ``shape / rate``)."""

    shape: float = 1.0
    rate: float = 1.0

    def __post_init__(self) -> None:
        if not (self.shape > 0 and self.rate > 0 and math.isfinite(self.shape)
                and math.isfinite(self.rate)):
            raise ValueError(f"Gamma prior on α needs shape > 0 and rate > 0, "
                             f"got ({self.shape}, {self.rate})")

    @classmethod
    def of(cls, value: GammaPrior | tuple[float, float] | list[float]) -> GammaPrior:
        """A prior from itself or from a ``(shape, rate)`` pair."""
        if isinstance(value, GammaPrior):
            return value
        shape, rate = (float(v) for v in value)
        return cls(shape, rate)

    @property
    def mean(self) -> float:
        """E[α] = shape / rate, the usual starting value of a chain."""
        return self.shape / self.rate


def resample_concentration(alpha: float, n_clusters: int, n_items: int, prior: GammaPrior,
                           rng: np.random.Generator, n_steps: int = 1) -> float:
    """``n_steps`` Escobar–West updates of α given ``n_clusters`` among ``n_items``.

    Returns α unchanged when there are no items (the posterior is then the prior's, and a
    chain with no data has nothing to learn from).
    """
    if n_items <= 0:
        return float(alpha)
    a, b = prior.shape, prior.rate
    for _ in range(n_steps):
        # η | α ~ Beta(α + 1, n)
        eta = rng.beta(alpha + 1.0, n_items)
        rate = b - math.log(eta)
        # π / (1 − π) = (a + K − 1) / (n (b − log η))
        odds = (a + n_clusters - 1.0) / (n_items * rate)
        shape = a + n_clusters if rng.random() < odds / (1.0 + odds) else a + n_clusters - 1.0
        alpha = float(rng.gamma(max(shape, 1e-8), 1.0 / rate))
    return max(alpha, 1e-12)

"""Empirical Rademacher complexity of a policy class on per-episode returns (thesis eq. 6.8).

    R̂(G∘Π; D) = E_σ [ sup_{π ∈ Π} (2/Ñ) | Σ_n σ_n ℓ_n(π) |  |  D ]                      (6.8)

with σ_n uniform on {−1, +1} and ℓ_n(π) the n-th stitched episode's return rescaled to a loss
in [0, 1], ℓ = (B − G̃_n)/(B − A) (eqs. 6.2–6.4 map risk to −return; eq. 2.17 needs the loss in
[0, 1]). The expectation over σ is taken by Monte Carlo over K sign draws; for a finite class
the supremum is a maximum over its members (:func:`rademacher_finite`), and for a class
small enough :func:`rademacher_exact` enumerates all 2^Ñ sign vectors (the closed form the
Monte Carlo estimate is tested against). For a parametric class the supremum is searched by
:func:`ground.batch.srm.search.coordinate_search` (see :mod:`ground.batch.srm.srm`).

Eq. 6.9 of the thesis replaces the per-episode returns by their mean (the summand then no
longer depends on n) and is a *lower* bound on R̂, so used as a penalty it is not a valid
bound; it is kept as the documented variant :func:`rademacher_eq69`.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from kestrel.cli import InputError

MAX_EXACT_EPISODES = 20


def normalised_loss(returns: np.ndarray, return_range: tuple[float, float]) -> np.ndarray:
    """ℓ = (B − G)/(B − A) ∈ [0, 1]; a return outside [A, B] means the range is wrong."""
    a, b = float(return_range[0]), float(return_range[1])
    g = np.asarray(returns, dtype=float)
    tol = 1e-9 * (b - a)
    if np.any(g < a - tol) or np.any(g > b + tol):
        raise InputError(
            f"episode returns in [{g.min():.4g}, {g.max():.4g}] fall outside the declared "
            f"return range [{a:.4g}, {b:.4g}]"
        )
    return np.clip((b - g) / (b - a), 0.0, 1.0)


def sign_draws(n_draws: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """K × n Rademacher signs σ ∈ {−1, +1}."""
    if n_draws < 1:
        raise InputError(f"need at least one sign draw, got {n_draws}")
    return rng.choice(np.array([-1.0, 1.0]), size=(n_draws, n))


def sup_per_draw(losses: np.ndarray, signs: np.ndarray) -> np.ndarray:
    """max_p (2/n)|σ_k · ℓ_p| for every draw k; ``losses`` (P, n), ``signs`` (K, n)."""
    losses = np.atleast_2d(losses)
    return (2.0 / losses.shape[1]) * np.abs(signs @ losses.T).max(axis=1)


def rademacher_finite(losses: np.ndarray, signs: np.ndarray) -> float:
    """Eq. 6.8 for a finite class (rows of ``losses``), Monte Carlo over the sign draws."""
    return float(sup_per_draw(losses, signs).mean())


def rademacher_exact(losses: np.ndarray) -> float:
    """Eq. 6.8 in closed form for a finite class: the mean over all 2^n sign vectors."""
    losses = np.atleast_2d(np.asarray(losses, dtype=float))
    n = losses.shape[1]
    if n > MAX_EXACT_EPISODES:
        raise InputError(f"exact enumeration needs n ≤ {MAX_EXACT_EPISODES}, got {n}")
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=n)))
    return rademacher_finite(losses, signs)


def rademacher_eq69(
    values: np.ndarray, dispersions: np.ndarray, signs: np.ndarray, delta: float
) -> float:
    """The thesis's eq. 6.9 (a lower bound on R̂, kept as a variant):

        −2 + E_σ sup_π (2/Ñ) | Σ_n σ_n (V_MFMC(π) − d(π) − 2√(−ln δ / 2Ñ)) |

    with V_MFMC and d rescaled to the thesis's assumed range −1 ≤ Σρ ≤ 0, i.e.
    ``values`` = (V_MFMC − B)/(B − A) and ``dispersions`` = d/(B − A) over the searched
    members of the class. The summand does not depend on n, so the sum is
    (Σ_n σ_n) · (V_MFMC − d − 2√(−ln δ/2Ñ)).
    """
    n = signs.shape[1]
    slack = 2.0 * math.sqrt(-math.log(delta) / (2 * n))
    inner = np.asarray(values) - np.asarray(dispersions) - slack
    per_draw = (2.0 / n) * np.abs(signs.sum(axis=1)) * np.abs(inner).max()
    return float(-2.0 + per_draw.mean())

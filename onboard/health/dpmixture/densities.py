"""Log densities of the model's distribution families and log-space sums (thesis §4.1.2, A.1).

The gamma density is written in the thesis's shape–scale form (eq. A.1,
``f_G(x; a, b) = x^{a−1} e^{−x/b} / (Γ(a) b^a)``), the form in which §4.1.2 states the noise
precisions' priors and conditionals. The concentration α has its own shape–rate prior
(:class:`kestrel.dirichlet.GammaPrior`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import gammaln


def log_gamma_pdf(s: np.ndarray, shape: float, scale: float) -> np.ndarray:
    """Eq. A.1 in logs: log G(s; a, b) = (a−1) log s − s/b − a log b − ln Γ(a)."""
    return (shape - 1.0) * np.log(s) - s / scale - shape * math.log(scale) - gammaln(shape)


def log_normal_pdf(x: np.ndarray, mu: float, prec: float) -> np.ndarray:
    """log N(x; μ, 1/s) = ½ log(s/2π) − s/2 (x − μ)²."""
    return 0.5 * math.log(prec / (2 * math.pi)) - 0.5 * prec * (x - mu) ** 2


def gamma_mode(shape_post: np.ndarray, rate_post: np.ndarray) -> np.ndarray:
    """Mode of G(shape, scale = 1/rate): (shape − 1)/rate, clamped for shape ≤ 1."""
    return np.maximum(shape_post - 1.0, 1e-3) / rate_post


def logsumexp_rows(a: np.ndarray) -> np.ndarray:
    """log Σ exp(a) over the last axis (plain numpy: scipy's is slow for tiny arrays)."""
    mx = np.max(a, axis=-1, keepdims=True)
    mx = np.where(np.isfinite(mx), mx, 0.0)
    with np.errstate(divide="ignore"):
        return np.log(np.sum(np.exp(a - mx), axis=-1)) + mx[..., 0]


def logmeanexp_rows(a: np.ndarray) -> np.ndarray:
    """log mean exp(a) over the last axis (a Monte Carlo average in log space)."""
    return logsumexp_rows(a) - math.log(a.shape[-1])

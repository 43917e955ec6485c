"""A bivariate Gaussian split by a disc: the geometry of the camera's observation (§3.3.1).

The helicopter's camera returns a target's exact position when the target is within
``r_obs`` of the helicopter and nothing otherwise (thesis §3.3.1). For a Gaussian belief
:math:`\\mathcal N(m, P)` over a target's position and a disc :math:`D = \\{x : \\|x-c\\| \\le r\\}`
this module computes

* the branch probability :math:`p_{in} = \\int_D \\mathcal N(x; m, P)\\,dx` (the target is seen),
* the moments of the Gaussian restricted to the disc (the belief on the *seen* branch, averaged
  over where inside the disc it was seen), and
* the moments of the Gaussian restricted to the complement of the disc — the *negative
  information* update of §3.3.2 ("whenever the agent does not see the target, it knows that the
  target is not nearby"), moment-matched back to a Gaussian.

There is no closed form for a non-isotropic Gaussian's mass in an off-centre disc, so the
integrals are computed with a fixed set of quasi-random standard-normal points ``z`` (scrambled
Sobol, seeded): :math:`x_s = m + L z_s` with :math:`P = L L^T`, and e.g.

.. math:: p_{in} \\approx \\frac1S \\sum_s \\mathbb 1[\\|x_s - c\\| \\le r].

Using the same points for every Gaussian (common random numbers) keeps the planner's
comparisons between actions free of sampling noise and makes the results deterministic.
Everything is vectorised over a leading batch axis ``N``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr
from scipy.stats import norm, qmc

#: Covariances are floored at this variance (m²) so that the Cholesky factor exists.
MIN_VAR = 1e-9


def standard_normal_points(n: int, seed: int = 0) -> np.ndarray:
    """(n, 2) scrambled-Sobol points mapped through the normal inverse CDF (deterministic)."""
    if n < 8:
        raise ValueError(f"need at least 8 integration points, got {n}")
    m = int(np.ceil(np.log2(n)))
    u = qmc.Sobol(d=2, scramble=True, seed=seed).random_base2(m)[:n]
    u = np.clip(u, 1e-12, 1 - 1e-12)
    return norm.ppf(u)


def chol2(covs: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of (N, 2, 2) symmetric PSD matrices (closed form, floored).

    .. math:: L = \\begin{pmatrix} \\sqrt{a} & 0 \\\\ b/\\sqrt a & \\sqrt{c - b^2/a} \\end{pmatrix}
    """
    a = np.maximum(covs[..., 0, 0], MIN_VAR)
    b = 0.5 * (covs[..., 0, 1] + covs[..., 1, 0])
    c = np.maximum(covs[..., 1, 1], MIN_VAR)
    l11 = np.sqrt(a)
    l21 = b / l11
    l22 = np.sqrt(np.maximum(c - l21**2, MIN_VAR))
    L = np.zeros(covs.shape[:-2] + (2, 2))
    L[..., 0, 0] = l11
    L[..., 1, 0] = l21
    L[..., 1, 1] = l22
    return L


@dataclass(frozen=True)
class DiscSplit:
    """Result of :func:`split_by_disc` (batch shape ``(N,)``).

    p_in : (N,) mass inside the disc; mean_in / mean_out : (N, 2); cov_in / cov_out : (N, 2, 2).
    Where a part has (numerically) no mass its moments are those of the whole Gaussian.
    """

    p_in: np.ndarray
    mean_in: np.ndarray
    cov_in: np.ndarray
    mean_out: np.ndarray
    cov_out: np.ndarray


def _weighted_moments(x: np.ndarray, w: np.ndarray, fallback_m: np.ndarray,
                      fallback_P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (N,2) and covariance (N,2,2) of samples x (N,S,2) with 0/1 weights w (N,S)."""
    n = w.sum(axis=1)
    ok = n > 0
    safe = np.where(ok, n, 1.0)
    mean = np.einsum("ns,nsd->nd", w, x) / safe[:, None]
    d = x - mean[:, None, :]
    cov = np.einsum("ns,nsd,nse->nde", w, d, d) / safe[:, None, None]
    mean = np.where(ok[:, None], mean, fallback_m)
    cov = np.where(ok[:, None, None], cov, fallback_P)
    # A part holding a single sample has zero spread; keep it a proper Gaussian.
    cov = cov + MIN_VAR * np.eye(2)
    return mean, cov


def split_by_disc(means: np.ndarray, covs: np.ndarray, centers: np.ndarray, radius: float,
                  z: np.ndarray, *, need_moments: bool = True) -> DiscSplit:
    """Split N(means, covs) by discs of ``radius`` around ``centers``.

    Parameters
    ----------
    means : (N, 2); covs : (N, 2, 2); centers : (N, 2) or (2,); radius : metres
    z : (S, 2) standard-normal integration points (:func:`standard_normal_points`)
    need_moments : if False only ``p_in`` is computed (moments are returned as the input).
    """
    means = np.asarray(means, dtype=float).reshape(-1, 2)
    covs = np.asarray(covs, dtype=float).reshape(-1, 2, 2)
    centers = np.broadcast_to(np.asarray(centers, dtype=float), means.shape)
    L = chol2(covs)
    # x_s = m + L z_s  -> (N, S, 2)
    x = means[:, None, :] + np.einsum("nde,se->nsd", L, z)
    d2 = np.sum((x - centers[:, None, :]) ** 2, axis=-1)
    inside = (d2 <= radius * radius).astype(float)
    p_in = inside.mean(axis=1)
    if not need_moments:
        return DiscSplit(p_in, means, covs, means, covs)
    m_in, P_in = _weighted_moments(x, inside, means, covs)
    m_out, P_out = _weighted_moments(x, 1.0 - inside, means, covs)
    return DiscSplit(p_in, m_in, P_in, m_out, P_out)


def mass_in_square(means: np.ndarray, covs: np.ndarray, centers: np.ndarray,
                   half_width: float) -> np.ndarray:
    """(N,) mass of N(means, covs) inside axis-aligned squares (a grid cell, §3.2.3).

    Uses the marginal variances only (the cell-sharing reward of the city scenario):

    .. math:: p = \\prod_{k \\in \\{x,y\\}}
              \\left[\\Phi\\left(\\frac{c_k + h - m_k}{\\sigma_k}\\right)
              - \\Phi\\left(\\frac{c_k - h - m_k}{\\sigma_k}\\right)\\right]

    (exact for diagonal covariances; the correlation is ignored otherwise).
    """
    means = np.asarray(means, dtype=float).reshape(-1, 2)
    sd = np.sqrt(np.maximum(np.diagonal(np.asarray(covs).reshape(-1, 2, 2), axis1=1, axis2=2),
                            MIN_VAR))
    c = np.broadcast_to(np.asarray(centers, dtype=float), means.shape)
    hi = ndtr((c + half_width - means) / sd)      # the standard normal CDF (norm.cdf's)
    lo = ndtr((c - half_width - means) / sd)
    return np.prod(hi - lo, axis=1)

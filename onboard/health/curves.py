"""Per-trajectory curve models of thesis §4.1.2 and their sufficient statistics.

Voltage (eq. 4.2)::

    v_i ~ N(b0 + b1·exp(b2 + b3·t_i), 1/s_v)

Temperature (eq. 4.3)::

    e_i ~ N(d0 + d1·t_i + d2·t_i² + d3·t_i³, 1/s_e)

Identifiability of eq. 4.2: only the product ``c = b1·exp(b2)`` enters the likelihood, so b1
and b2 cannot be learned separately (the posterior has a ridge ``b1·e^{b2} = c`` whose position is
set by the prior alone). kestrel therefore fixes ``b2`` at its prior mean ``μ_{v,2}`` (a point-mass
prior, the limit ``s_{v,2} → ∞``) and works with ``c = b1·exp(μ_{v,2})``; reported ``b2`` is
``μ_{v,2}`` (default 0, so ``c = b1``).

Rate ``b3`` (deviation, documented): b3 takes values on a fixed grid (:data:`DEFAULT_B3_GRID`,
symmetric, log-spaced, in normalised time units), i.e. its Gaussian prior is discretised on that
grid. Given b3 the voltage model is linear in ``(b0, c)``, so every quantity the sampler needs --
likelihoods, MAP parameters, marginal likelihoods -- is a function of per-trajectory sufficient
statistics ``Σ1, Σv, Σv², Σφ_g, Σφ_g², Σvφ_g`` with ``φ_g = exp(b3_g·t)``; these are computed once.
For the cubic the statistics are ``Σt^k (k=0..6), Σe·t^k (k=0..3), Σe²``.

Normalisation (§4.2: "We normalized the time, voltage, and temperature values of all the cycles by
subtracting the mean"): the means of t, v and e over all training samples are subtracted. Deviation:
each is also divided by its training standard deviation so that one set of default priors works
for any charger's units and so that ``exp(b3·t)`` stays well conditioned. The constants are stored
in the model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from onboard.health.data import CoolingCycle

#: b3 grid in normalised-time units: ±geomspace(0.05, 12, 32) (64 values, no zero).
DEFAULT_B3_GRID: np.ndarray = np.concatenate(
    [-np.geomspace(12.0, 0.05, 32), np.geomspace(0.05, 12.0, 32)])

_EXP_CLIP = 300.0  # |b3·t| clip so that φ² never overflows


@dataclass(frozen=True)
class Normalisation:
    """``x_norm = (x − mean) / scale`` for time, voltage and temperature (§4.2, see module doc)."""

    t_mean: float
    t_scale: float
    v_mean: float
    v_scale: float
    e_mean: float
    e_scale: float

    @classmethod
    def from_cycles(cls, cycles: Sequence[CoolingCycle]) -> Normalisation:
        t = np.concatenate([c.t for c in cycles])
        v = np.concatenate([c.v for c in cycles])
        e = np.concatenate([c.e for c in cycles])

        def sc(x: np.ndarray) -> float:
            s = float(np.std(x))
            return s if s > 1e-12 else 1.0

        return cls(float(t.mean()), sc(t), float(v.mean()), sc(v), float(e.mean()), sc(e))

    def apply(self, t: np.ndarray, v: np.ndarray, e: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return ((np.asarray(t, float) - self.t_mean) / self.t_scale,
                (np.asarray(v, float) - self.v_mean) / self.v_scale,
                (np.asarray(e, float) - self.e_mean) / self.e_scale)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass
class TrajectoryStats:
    """Sufficient statistics of N normalised trajectories (shapes in brackets).

    n [N] samples; tpow [N,7] Σt^k; et [N,4] Σe·t^k; ee [N] Σe²; v1 [N] Σv; vv [N] Σv²;
    phi, phi2, vphi [N,G] Σφ_g, Σφ_g², Σv·φ_g with φ_g = exp(b3_g·t).
    """

    n: np.ndarray
    tpow: np.ndarray
    et: np.ndarray
    ee: np.ndarray
    v1: np.ndarray
    vv: np.ndarray
    phi: np.ndarray
    phi2: np.ndarray
    vphi: np.ndarray

    def __len__(self) -> int:
        return len(self.n)

    def take(self, idx: np.ndarray | slice) -> TrajectoryStats:
        return TrajectoryStats(*(getattr(self, f)[idx] for f in _STAT_FIELDS))

    def sum_by(self, labels: np.ndarray, k: int) -> TrajectoryStats:
        """Statistics of the union of trajectories with each label 0..k-1 (stats are additive)."""
        out = []
        for f in _STAT_FIELDS:
            a = getattr(self, f)
            s = np.zeros((k,) + a.shape[1:])
            np.add.at(s, labels, a)
            out.append(s)
        return TrajectoryStats(*out)


_STAT_FIELDS = ("n", "tpow", "et", "ee", "v1", "vv", "phi", "phi2", "vphi")


def compute_stats(
    cycles: Sequence[CoolingCycle], norm: Normalisation, b3_grid: np.ndarray = DEFAULT_B3_GRID,
) -> TrajectoryStats:
    """Sufficient statistics of each cycle after normalisation. Cost O(total samples × G)."""
    lens = np.array([len(c.t) for c in cycles], dtype=np.int64)
    t, v, e = norm.apply(np.concatenate([c.t for c in cycles]),
                         np.concatenate([c.v for c in cycles]),
                         np.concatenate([c.e for c in cycles]))
    return stats_from_arrays(t, v, e, lens, b3_grid)


def stats_from_arrays(t: np.ndarray, v: np.ndarray, e: np.ndarray, lens: np.ndarray,
                      b3_grid: np.ndarray) -> TrajectoryStats:
    """As :func:`compute_stats` for already-normalised concatenated samples (``lens`` per cycle)."""
    lens = np.asarray(lens, dtype=np.int64)
    if np.any(lens < 1):
        raise ValueError("every trajectory needs at least one sample")
    m = len(lens)
    starts = np.concatenate([[0], np.cumsum(lens)[:-1]])

    def ssum(x: np.ndarray) -> np.ndarray:
        return np.add.reduceat(x, starts, axis=0)

    tp = t[:, None] ** np.arange(7)  # [S,7]
    tpow = ssum(tp)
    et = ssum(e[:, None] * tp[:, :4])
    grid = np.asarray(b3_grid, float)
    g = len(grid)
    phi = np.empty((m, g))
    phi2 = np.empty((m, g))
    vphi = np.empty((m, g))
    chunk = max(1, int(4_000_000 // max(1, len(t))))
    for g0 in range(0, g, chunk):
        sl = slice(g0, min(g0 + chunk, g))
        f = np.exp(np.clip(t[:, None] * grid[sl], -_EXP_CLIP, _EXP_CLIP))  # [S,g]
        phi[:, sl] = ssum(f)
        phi2[:, sl] = ssum(f * f)
        vphi[:, sl] = ssum(v[:, None] * f)
    return TrajectoryStats(lens.astype(float), tpow, et, ssum(e * e), ssum(v), ssum(v * v),
                           phi, phi2, vphi)


def hankel4(tpow: np.ndarray) -> np.ndarray:
    """XᵀX of the cubic design X = [1, t, t², t³]: H[..., k, l] = Σ t^(k+l). [...,7] → [...,4,4]."""
    idx = np.add.outer(np.arange(4), np.arange(4))
    return tpow[..., idx]


def cubic_sse(st: TrajectoryStats, d: np.ndarray) -> np.ndarray:
    """Σ(e − Xd)² for every trajectory × every coefficient row of ``d`` [M,4] → [N,M].

    Σ(e − Xd)² = Σe² − 2·dᵀ(Xᵀe) + dᵀ(XᵀX)d, the quadratic form written with the 7 power sums:
    dᵀ(XᵀX)d = Σ_m q_m Σt^m where q_m = Σ_{k+l=m} d_k d_l.
    """
    d = np.atleast_2d(d)
    q = np.zeros((d.shape[0], 7))
    for k in range(4):
        for l in range(4):
            q[:, k + l] += d[:, k] * d[:, l]
    sse = st.ee[:, None] - 2.0 * st.et @ d.T + st.tpow @ q.T
    return np.maximum(sse, 0.0)


def voltage_sse(st: TrajectoryStats, b0: np.ndarray, c: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Σ(v − b0 − c·φ_g)² for every trajectory × behaviour (b0, c, grid index g: [M]) → [N,M]."""
    ph, ph2, vph = st.phi[:, g], st.phi2[:, g], st.vphi[:, g]
    sse = (st.vv[:, None] - 2.0 * b0 * st.v1[:, None] - 2.0 * c * vph
           + st.n[:, None] * b0**2 + 2.0 * b0 * c * ph + c**2 * ph2)
    return np.maximum(sse, 0.0)


def gaussian_loglik(n: np.ndarray, s: np.ndarray, sse: np.ndarray) -> np.ndarray:
    """log Π N(y_i; μ_i, 1/s) = n/2·log(s/2π) − s/2·Σ(y−μ)²  (broadcast [N,1] with [M])."""
    return 0.5 * n * np.log(s / (2.0 * np.pi)) - 0.5 * s * sse


def fit_least_squares(st: TrajectoryStats, b3_grid: np.ndarray = DEFAULT_B3_GRID,
                      ridge: float = 1e-8) -> np.ndarray:
    """Per-trajectory least-squares curve parameters → features [N,7] = (b0, c, b3, d0..d3).

    Exponential: for each grid b3 the best (b0, c) is a 2×2 linear solve; the grid point with the
    smallest residual wins (robust: no local optimiser to diverge). Cubic: 4×4 normal equations.
    A tiny ridge keeps degenerate (e.g. constant) trajectories finite. All vectorised.
    """
    n = st.n[:, None]
    a11, a12, a22 = n + ridge, st.phi, st.phi2 + ridge * (1.0 + st.phi2)
    r1, r2 = st.v1[:, None], st.vphi
    det = a11 * a22 - a12**2
    det = np.where(np.abs(det) < 1e-300, 1e-300, det)
    b0 = (a22 * r1 - a12 * r2) / det
    c = (a11 * r2 - a12 * r1) / det
    sse = (st.vv[:, None] - 2 * b0 * r1 - 2 * c * r2 + n * b0**2 + 2 * b0 * c * a12
           + c**2 * st.phi2)
    sse = np.where(np.isfinite(sse), sse, np.inf)
    gi = np.argmin(sse, axis=1)
    rows = np.arange(len(gi))
    h = hankel4(st.tpow) + ridge * np.eye(4)
    d = np.linalg.solve(h, st.et[..., None])[..., 0]
    return np.column_stack([b0[rows, gi], c[rows, gi], b3_grid[gi], d])

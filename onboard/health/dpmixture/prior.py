"""The base measure H of the cooling-behaviour DP: priors on one behaviour's θ (thesis §4.1.2).

θ^j = (b0, b1, b2, b3, s_v) for the voltage curve (eq. 4.2) and (d0..d3, s_e) for the
temperature cubic (eq. 4.3), with independent priors

    s_v ~ G(a_v, b_v),   b_k ~ N(μ_{v,k}, 1/s_{v,k}),   k = 0..3
    s_e ~ G(a_e, b_e),   d_k ~ N(μ_{e,k}, 1/s_{e,k}),   k = 0..3

where G is the thesis's shape–scale gamma (eq. A.1): the §4.1.2 conditionals
``s | … ~ G(a + (N+1)/2, 1/(½ Σ r² + 1/b))`` use ``b`` as a scale. Everything is in the
normalised units of :mod:`onboard.health.curves`, where ``b2`` is fixed at ``μ_{v,2}`` (only
``c = b1·e^{b2}`` is identifiable) and b3's Gaussian is discretised on a grid.

The thesis gives no numbers for these hyperparameters; kestrel's defaults are vague priors in
the normalised units: noise precisions G(1, 10⁶) (mean 10⁶, i.e. almost flat over the
precisions a normalised curve can have), coefficient precisions 0.01 (standard deviation 10
normalised units), except the voltage rate b3 ~ N(−1, 1/0.1) (a decaying rest voltage) and
s_{v,2} = 1 (unused: b2 is fixed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.special import logsumexp

from onboard.health.curves import DEFAULT_B3_GRID
from onboard.health.dpmixture.densities import log_normal_pdf


def _floats(values: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(x) for x in values)


@dataclass(frozen=True)
class BehaviourPrior:
    """Priors on one behaviour's curve parameters (the DP's base measure H, thesis §4.1.2).

    Parameters
    ----------
    gamma_v, gamma_e : (a, b), gamma **shape and scale** (eq. A.1) of the noise precisions
        s_v of eq. 4.2 and s_e of eq. 4.3.
    mu_v, prec_v : prior means / precisions of (b0, b1, b2, b3); ``prec_v[2]`` is unused (b2
        is fixed at ``mu_v[2]``, see :mod:`onboard.health.curves`); b3's Gaussian is
        discretised on ``b3_grid``.
    mu_e, prec_e : prior means / precisions of (d0, d1, d2, d3).
    b3_grid : the values b3 may take (normalised time units); ``None`` is
        :data:`onboard.health.curves.DEFAULT_B3_GRID`.

    Raises ``ValueError`` naming the field when a value is out of range.
    """

    gamma_v: tuple[float, float] = (1.0, 1e6)
    gamma_e: tuple[float, float] = (1.0, 1e6)
    mu_v: tuple[float, ...] = (0.0, 0.0, 0.0, -1.0)
    prec_v: tuple[float, ...] = (0.01, 0.01, 1.0, 0.1)
    mu_e: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    prec_e: tuple[float, ...] = (0.01, 0.01, 0.01, 0.01)
    b3_grid: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name in ("gamma_v", "gamma_e"):
            pair = _floats(getattr(self, name))
            if len(pair) != 2 or not all(math.isfinite(x) and x > 0 for x in pair):
                raise ValueError(f"{name} must be two positive numbers (shape, scale), "
                                 f"got {getattr(self, name)!r}")
            object.__setattr__(self, name, pair)
        for name in ("mu_v", "prec_v", "mu_e", "prec_e"):
            vals = _floats(getattr(self, name))
            if len(vals) != 4 or not all(math.isfinite(x) for x in vals):
                raise ValueError(f"{name} must be 4 finite numbers, got {getattr(self, name)!r}")
            if name.startswith("prec") and any(x <= 0 for x in vals):
                raise ValueError(f"{name} must be positive")
            object.__setattr__(self, name, vals)
        grid = np.asarray(DEFAULT_B3_GRID if self.b3_grid is None else self.b3_grid, float)
        if grid.ndim != 1 or len(grid) < 2 or not np.all(np.isfinite(grid)):
            raise ValueError("b3_grid must be a 1-D finite array of at least 2 values")
        object.__setattr__(self, "b3_grid", _floats(grid))

    @cached_property
    def grid(self) -> np.ndarray:
        """The b3 grid as a read-only array [G]."""
        g = np.asarray(self.b3_grid, float)
        g.flags.writeable = False
        return g

    @cached_property
    def log_b3_prior(self) -> np.ndarray:
        """b3's Gaussian discretised on the grid: log π_g with Σ_g π_g = 1 [G]."""
        lp = log_normal_pdf(self.grid, self.mu_v[3], self.prec_v[3])
        out = lp - logsumexp(lp)
        out.flags.writeable = False
        return out

    @cached_property
    def c_prior(self) -> tuple[float, float]:
        """Prior of c = b1·e^{b2} with b2 ≡ μ_{v,2}: (mean, precision) of
        N(μ_{v,1} e^{μ_{v,2}}, e^{2μ_{v,2}} / s_{v,1})."""
        e2 = math.exp(self.mu_v[2])
        return self.mu_v[1] * e2, self.prec_v[1] / e2**2

    def to_dict(self) -> dict[str, object]:
        """JSON form: the two gammas as ``{"shape", "scale"}``, the rest as lists."""
        return {"gamma_v": {"shape": self.gamma_v[0], "scale": self.gamma_v[1]},
                "gamma_e": {"shape": self.gamma_e[0], "scale": self.gamma_e[1]},
                "mu_v": list(self.mu_v), "prec_v": list(self.prec_v),
                "mu_e": list(self.mu_e), "prec_e": list(self.prec_e),
                "b3_grid": list(self.b3_grid or ())}

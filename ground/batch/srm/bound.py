"""The bound on return of thesis eq. 6.7, term by term.

For every policy π in a class Π, with probability at least 1 − 3δ (thesis; see below),

    V(π) ≥ V_MFMC(π; D) − d(π; D) − 2(B − A) √(−ln δ / 2Ñ) − Ω(G∘Π, D, δ)        (6.7)

with A ≤ Σ_t ρ(s_t) ≤ B (eq. 6.7's range) and, from eqs. 2.17 and 2.19 on returns rescaled to
a loss in [0, 1] (ℓ = (B − G)/(B − A), the mapping R = −V of eqs. 6.2–6.4),

    Ω = (B − A) [ R̂(ℓ∘Π) + √(−8 ln δ / Ñ) + √(8 ln(2/δ) / Ñ) ].

Choices and corrections (also in ``docs/results/ch6.md``):

* eq. 2.17 prints the confidence term as √(−8 ln(2δ)/N); Bartlett & Mendelson (2002, JMLR 3,
  Theorem 8) state it as √(8 ln(2/δ)/n) for a loss in [0, 1]; we use theirs.
* eq. 2.19's estimation term √(−8 ln δ/N) is kept as printed: by McDiarmid's inequality the
  empirical complexity of a [0, 1] loss moves by at most 2/n when one sample changes, so
  √(2 ln(1/δ)/n) would do; the thesis's constant is conservative.
* "N" in eqs. 6.7, 2.17 and 2.19 is the number of stitched episodes Ñ that the MFMC estimate
  and the Rademacher sum average over (the thesis writes N without saying which); we use Ñ.
* The thesis counts 1 − 3δ for eq. 6.7; with eq. 2.19's estimate of R^N the union bound gives
  1 − 4δ. The experiments report the observed coverage against 1 − 3δ, as the thesis states.
* d(π; D) (eq. 5.8) is taken from the MFMC estimate; it is 0 when no Lipschitz constants are
  given (the experiments' default, since with the domains' true L_m ≥ 1 it grows
  geometrically in T and is vacuous).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from kestrel.cli import InputError


def check_delta(delta: float) -> float:
    """δ must lie in (0, 1)."""
    d = float(delta)
    if not 0.0 < d < 1.0 or math.isnan(d):
        raise InputError(f"confidence delta must lie in (0, 1), got {delta}")
    return d


def check_return_range(return_range: tuple[float, float]) -> tuple[float, float]:
    a, b = (float(x) for x in return_range)
    if not b > a:
        raise InputError(f"return range needs A < B, got {return_range}")
    return a, b


def hoeffding_term(return_range: tuple[float, float], n: int, delta: float) -> float:
    """2(B − A) √(−ln δ / 2n): eq. 5.14's MFMC-to-empirical gap, as used in eq. 6.7."""
    a, b = check_return_range(return_range)
    return 2.0 * (b - a) * math.sqrt(-math.log(check_delta(delta)) / (2 * n))


def estimation_term(n: int, delta: float) -> float:
    """√(−8 ln δ / n): eq. 2.19, the error of the empirical Rademacher estimate (loss units)."""
    return math.sqrt(-8.0 * math.log(check_delta(delta)) / n)


def confidence_term(n: int, delta: float) -> float:
    """√(8 ln(2/δ) / n): eq. 2.17's confidence term (Bartlett & Mendelson 2002, Thm. 8)."""
    return math.sqrt(8.0 * math.log(2.0 / check_delta(delta)) / n)


@dataclass(frozen=True)
class BoundTerms:
    """Every term of eq. 6.7 for one policy of one class, in return units."""

    v_mfmc: float
    dispersion: float
    hoeffding: float
    rademacher: float  # (B − A) · R̂
    estimation: float  # (B − A) · √(−8 ln δ / Ñ)
    confidence: float  # (B − A) · √(8 ln(2/δ) / Ñ)
    rademacher_normalised: float  # R̂ on the [0, 1] loss
    n_episodes: int
    delta: float

    @property
    def omega(self) -> float:
        """Ω(G∘Π, D, δ) = (B − A)[R̂ + eq. 2.19 term + eq. 2.17 term]."""
        return self.rademacher + self.estimation + self.confidence

    @property
    def bound(self) -> float:
        """Eq. 6.7: V_MFMC − d − 2(B − A)√(−ln δ/2Ñ) − Ω."""
        return self.v_mfmc - self.dispersion - self.hoeffding - self.omega

    def as_dict(self) -> dict:
        return {**asdict(self), "omega": self.omega, "bound": self.bound}


def bound_terms(
    v_mfmc: float,
    dispersion: float,
    rademacher_normalised: float,
    n_episodes: int,
    delta: float,
    return_range: tuple[float, float],
) -> BoundTerms:
    """The terms of eq. 6.7 from V_MFMC, d, R̂ (loss units), Ñ, δ and [A, B]."""
    a, b = check_return_range(return_range)
    if n_episodes < 1:
        raise InputError(f"the bound needs at least one stitched episode, got {n_episodes}")
    span = b - a
    return BoundTerms(
        v_mfmc=float(v_mfmc),
        dispersion=float(dispersion),
        hoeffding=hoeffding_term((a, b), n_episodes, delta),
        rademacher=span * float(rademacher_normalised),
        estimation=span * estimation_term(n_episodes, delta),
        confidence=span * confidence_term(n_episodes, delta),
        rademacher_normalised=float(rademacher_normalised),
        n_episodes=int(n_episodes),
        delta=float(delta),
    )

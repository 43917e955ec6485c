"""Choosing a remaining-life filter on validation packs: sharpest among the calibrated ones.

The nested protocol (:mod:`~onboard.health.nested`) scores every candidate filter (one per
HMM persistence λ) on inner packs the outer model never predicts, and must pick one. A proper
score alone (the CRPS) is minimised in expectation by the true distribution, but among
candidates that are all wrong it may prefer one that is sharp and under-dispersed: the CRPS
rewards a narrow distribution around a good median more than it punishes the truths outside
it. Gneiting, Balabdaoui & Raftery (2007, *J. R. Stat. Soc. B* 69:243, abstract and §1) state the
goal of probabilistic forecasting as *maximising the sharpness of the predictive
distributions subject to calibration*; this module makes that a selection rule:

1. a candidate is *calibrated* on the validation packs if the coverage of its central 90 %
   interval lies in the band [0.85, 0.95] both over all validation cycles and over the
   cycles near death (true remaining life < 100; thesis §4.2 names that regime as the one
   that matters most);
2. among calibrated candidates take the one with the lowest mean CRPS (the CRPS is the
   sharpness-and-accuracy term; Gneiting & Raftery 2007, *JASA* 102:359, §4.2);
3. if none is calibrated, take the one closest to nominal: the smallest
   max(|ĉ_all − 0.9|, |ĉ_near − 0.9|), ties broken by the CRPS.

The band is the project's stated target for 90 % intervals (the thesis gives none); it is
recorded in every results JSON. Coverage is counted exactly as the evaluation counts it
(:func:`~onboard.health.calibration.quantiles`, both ends included), pooled over the cycles
of the validation packs. Validation cycles of one pack are strongly correlated, so the
coverage is noisy; the band is not widened for that (the rule would then accept everything
on small inner sets).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

NOMINAL = 0.9
"""Level of the interval whose coverage is constrained."""
BAND = (0.85, 0.95)
"""Accepted coverage of the 90 % interval (kestrel's choice: the target of the results)."""
NEAR_DEATH = 100
"""Remaining life (cycles) below which a cycle counts as near death."""


@dataclass(frozen=True)
class VariantScore:
    """One candidate's validation scores: mean CRPS, 90 % coverage overall and near death
    (NaN when the validation packs have no cycle near death)."""

    name: str
    crps: float
    cov_all: float
    cov_near: float

    def coverages(self) -> list[float]:
        return [c for c in (self.cov_all, self.cov_near) if not math.isnan(c)]

    def calibrated(self, band: tuple[float, float] = BAND) -> bool:
        return all(band[0] <= c <= band[1] for c in self.coverages())

    def gap(self, nominal: float = NOMINAL) -> float:
        """max |ĉ − nominal| over the coverages measured."""
        return max((abs(c - nominal) for c in self.coverages()), default=math.inf)


def choose_calibrated(scores: Sequence[VariantScore], band: tuple[float, float] = BAND,
                      nominal: float = NOMINAL) -> str:
    """Name of the lowest-CRPS calibrated candidate, else of the one closest to nominal
    (module docstring); ties go to the first name in alphabetical order."""
    if not scores:
        raise ValueError("no candidate to choose from")
    ok = [s for s in scores if s.calibrated(band)]
    if ok:
        return min(ok, key=lambda s: (s.crps, s.name)).name
    return min(scores, key=lambda s: (s.gap(nominal), s.crps, s.name)).name

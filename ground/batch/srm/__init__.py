"""Structural Return Maximization (thesis ch. 6): choose the size of a policy class from batch
data by maximising a bound on return.

* :mod:`~ground.batch.srm.policies` — nested RBF / inverse-distance policy classes (eqs.
  6.11–6.13);
* :mod:`~ground.batch.srm.rademacher` — empirical Rademacher complexity on per-episode returns
  (eq. 6.8; eq. 6.9 as a variant);
* :mod:`~ground.batch.srm.bound` — the terms of the bound on return (eqs. 6.7, 2.17, 2.19);
* :mod:`~ground.batch.srm.search` — random restarts + batched coordinate search, shared by
  the fit of π̂_k and the suprema of eq. 6.8;
* :mod:`~ground.batch.srm.batch_mfmc` — MFMC for many policies of a class in one pass (the
  same numbers as one :class:`ground.batch.mfmc.MFMC` call per policy);
* :mod:`~ground.batch.srm.srm` — :class:`SRM` (eqs. 6.14–6.15) and the :class:`MR` baseline.

Returns are estimated off-policy by any estimator with MFMC's ``evaluate(policy,
start_states)`` (:class:`ground.batch.mfmc.MFMC`); nothing here imports a simulator.
"""

from ground.batch.srm.bound import BoundTerms, bound_terms
from ground.batch.srm.policies import (
    InverseDistanceBasis,
    LinearPolicy,
    PolicyClass,
    PolicyStructure,
    RBFBasis,
)
from ground.batch.srm.rademacher import rademacher_eq69, rademacher_exact, rademacher_finite
from ground.batch.srm.search import SearchConfig
from ground.batch.srm.srm import MR, SRM, ClassResult

__all__ = [
    "MR", "SRM", "BoundTerms", "ClassResult", "InverseDistanceBasis", "LinearPolicy",
    "PolicyClass", "PolicyStructure", "RBFBasis", "SearchConfig", "bound_terms",
    "rademacher_eq69", "rademacher_exact", "rademacher_finite",
]

"""Dirichlet-process mixture of cooling behaviours (thesis §4.1.2, Algorithm 3, eqs. 4.1-4.10).

Model (eq. 4.1): each cooling trajectory i belongs to behaviour z_i; given z_i = j its voltage
and temperature are independent, ``v ~ N(b0 + b1·exp(b2 + b3·t), 1/s_v)`` (eq. 4.2) and
``e ~ N(d0 + d1 t + d2 t² + d3 t³, 1/s_e)`` (eq. 4.3). The behaviours' parameters are drawn
from the base measure H (:class:`BehaviourPrior`); the assignments follow a Chinese restaurant
process with concentration α (eqs. 4.4, 4.5) whose Gamma prior is stated as shape and rate
(:class:`kestrel.dirichlet.GammaPrior`, eq. 4.6). Parameters are in normalised units (see
:mod:`onboard.health.curves`; b2 fixed at μ_{v,2} and b3 on a grid, both explained there).

Modules, one job each:

* :mod:`~onboard.health.dpmixture.prior` -- the base measure H;
* :mod:`~onboard.health.dpmixture.densities` -- log densities and log-space sums;
* :mod:`~onboard.health.dpmixture.behaviour` -- likelihood of eqs. 4.2 × 4.3 and θ's MAP;
* :mod:`~onboard.health.dpmixture.marginal` -- the new-behaviour integral of eq. 4.8;
* :mod:`~onboard.health.dpmixture.gibbs` -- the sweep of Algorithm 3 and the α update;
* :mod:`~onboard.health.dpmixture.lifetimes` -- remaining-life distributions, eq. 4.9;
* :mod:`~onboard.health.dpmixture.model` -- :class:`CoolingBehaviourModel`, fit / predict;
* :mod:`~onboard.health.dpmixture.model_io` -- the versioned JSON model file.
"""

from kestrel.dirichlet import GammaPrior
from onboard.health.dpmixture.model import CoolingBehaviourModel
from onboard.health.dpmixture.model_io import FORMAT_NAME, FORMAT_VERSION
from onboard.health.dpmixture.prior import BehaviourPrior

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "BehaviourPrior", "CoolingBehaviourModel",
           "GammaPrior"]

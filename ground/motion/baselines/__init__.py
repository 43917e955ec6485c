"""Baseline motion models of thesis §3.2.3 / §3.3.3, with the :class:`MotionModel` API.

- :class:`Pursuit` — the target stays where it was last seen.
- :class:`ConstantVelocity` — last velocity estimate extrapolated; covariance from residuals.
- :class:`MarkovModel` — positions and velocities discretised to a grid, transition counts
  with a self-transition prior (§3.2.3, §3.3.3).
- :class:`KNNFlow` — k-nearest-neighbour flow field (§3.2.3, footnote 10).
- :class:`KNNVelocityFlow` — k-NN keyed on position *and* current velocity.
- :class:`SingleTrajectoryGP` — one GP fitted only to the current trajectory (§3.2.3).
"""

from ground.motion.baselines.kinematic import ConstantVelocity, Pursuit
from ground.motion.baselines.knn import KNNFlow, KNNVelocityFlow
from ground.motion.baselines.markov import MarkovModel
from ground.motion.baselines.single_gp import SingleTrajectoryGP

__all__ = ["ConstantVelocity", "KNNFlow", "KNNVelocityFlow", "MarkovModel", "Pursuit",
           "SingleTrajectoryGP"]

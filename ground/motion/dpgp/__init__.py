"""DPGP: a Dirichlet-process mixture of Gaussian-process motion patterns (thesis §3.1–3.2).

Model (§3.1.1). Each trajectory ``tⁱ`` belongs to one motion pattern ``z_i``; a pattern is a
GP flow field (:mod:`ground.motion.gp`, eqs. 3.4–3.5) from positions to trajectory
derivatives; the patterns' prior weights come from a Dirichlet process with concentration α
(eqs. 3.2, 3.6–3.7), so the number of patterns is inferred. Units: positions in metres, time
in seconds (any consistent units work: every default is scaled to the data).

The package is split by job:

- :mod:`~ground.motion.dpgp.tuples` — a track's flow tuples (§3.1.1) and descriptors;
- :mod:`~ground.motion.dpgp.likelihoods` — eq. 3.3 under a pattern, eq. 3.9 under a new one;
- :mod:`~ground.motion.dpgp.sampler` — Algorithm 1: Gibbs sweeps, split–merge, α;
- :mod:`~ground.motion.dpgp.mh` and :mod:`~ground.motion.dpgp.proposal` — the
  Metropolis–Hastings assignment step of a sweep and its cheap approximate proposal;
- :mod:`~ground.motion.dpgp.moves` — creating a pattern, moving a trajectory;
- :mod:`~ground.motion.dpgp.hyperparameters` — ML-II of each pattern, pooled σ_n (§3.2.3);
- :mod:`~ground.motion.dpgp.prediction` — classification and prediction (§3.2.2);
- :mod:`~ground.motion.dpgp.state` — the learned state, one dataclass;
- :mod:`~ground.motion.dpgp.options` and :mod:`~ground.motion.dpgp.presets` — grouped
  settings and named configurations;
- :mod:`~ground.motion.dpgp.estimator` — the facade :class:`DPGP`.

Partially observed tracks (Algorithm 2) are :mod:`ground.motion.partial`; the model file is
:mod:`ground.motion.model_io`.
"""

from ground.motion.dpgp.estimator import DPGP
from ground.motion.dpgp.options import (
    ApproximationOptions,
    KernelOptions,
    PredictionOptions,
    SamplerOptions,
)
from ground.motion.dpgp.presets import PRESETS, Preset
from ground.motion.dpgp.state import DPGPState

__all__ = ["DPGP", "PRESETS", "ApproximationOptions", "DPGPState", "KernelOptions",
           "PredictionOptions", "Preset", "SamplerOptions"]

"""Motion-pattern models of thesis chapter 3 and how they are scored.

- :mod:`~ground.motion.dpgp` — DPGP, the Dirichlet-process mixture of Gaussian-process flow
  fields (§3.1–3.2, Algorithm 1); :mod:`~ground.motion.partial` — partially observed tracks
  (§3.3.2, Algorithm 2); :mod:`~ground.motion.model_io` — its versioned model file;
  :mod:`~ground.motion.chains` — averaging independent Gibbs chains.
- :mod:`~ground.motion.gp` and :mod:`~ground.motion.moment_matching` — the GP flow field
  (eqs. 3.4–3.5) and its moment-matched propagation (§3.1.1).
- :mod:`~ground.motion.baselines` — the Markov model, pursuit, k-NN and others (§3.2.3).
- :mod:`~ground.motion.evaluate`, :mod:`~ground.motion.clusters`,
  :mod:`~ground.motion.calibration` and :mod:`~ground.motion.cli` — the ``ground train``,
  ``predict-eval`` and ``clusters`` commands.
"""

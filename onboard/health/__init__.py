"""Battery-health model of thesis ch. 4 (Joseph 2014): cooling behaviours → remaining life.

* :mod:`~onboard.health.data` -- the test-stand file readers;
* :mod:`~onboard.health.curves` -- the curves of eqs. 4.2/4.3, normalisation, sufficient
  statistics and least-squares features;
* :mod:`~onboard.health.dpmixture` -- the DP mixture of cooling behaviours (Algorithm 3,
  eqs. 4.4-4.10);
* :mod:`~onboard.health.life` -- the running remaining-life distribution of one pack;
* :mod:`~onboard.health.baselines` -- the four baselines of §4.2;
* :mod:`~onboard.health.evaluate`, :mod:`~onboard.health.plots` -- leave-one-pack-out
  evaluation and Figs. 4-5..4-7;
* :mod:`~onboard.health.synthetic` -- draws from the generative model (tests, benchmarks);
* :mod:`~onboard.health.cli` -- ``onboard train`` and ``onboard evaluate``.
"""

"""Battery-health model of thesis ch. 4 (Joseph 2014).

Modules: :mod:`~onboard.health.data` (test-stand file readers), :mod:`~onboard.health.curves`
(eqs. 4.2/4.3 curves, normalisation, sufficient statistics, least-squares features),
:mod:`~onboard.health.dpmixture` (DP mixture of cooling behaviours, Algorithm 3, eqs. 4.4-4.10),
:mod:`~onboard.health.life` (running remaining-life distribution), :mod:`~onboard.health.baselines`
(§4.2 baselines), :mod:`~onboard.health.evaluate` / :mod:`~onboard.health.plots` (leave-one-pack-
out evaluation, Figs. 4-5..4-7), :mod:`~onboard.health.synthetic` (draws from the generative model
for tests), :mod:`~onboard.health.cli` (``onboard train`` / ``onboard evaluate``).
"""

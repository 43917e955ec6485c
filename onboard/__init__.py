"""``onboard``: the battery-health software that runs next to the charger (thesis ch. 4).

* :mod:`onboard.health` -- the Dirichlet-process model of cooling behaviours (§4.1.2), the
  running remaining-life distribution, the §4.2 baselines and the leave-one-pack-out
  evaluation (``onboard train``, ``onboard evaluate``);
* :mod:`onboard.monitor` -- the runtime that turns CAN traffic into health frames and
  replacement alerts (``onboard monitor``).

It speaks to the simulated stand only through the CAN contract in :mod:`kestrel.can` and the
data-set files, and imports no other kestrel program.
"""

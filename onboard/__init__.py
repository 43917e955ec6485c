"""Embedded-style software that runs next to the charger test stand.

Sub-packages: ``kestrel.can`` (bus factory, DBC codec with end-to-end protection, recording
and replay; shared with the simulator, which speaks the same protocol), ``onboard.health``
(the Dirichlet-process cooling-behaviour model of thesis ch. 4, its baselines and evaluation)
and ``onboard.monitor`` (the runtime that turns bus traffic into health frames and alerts).
"""

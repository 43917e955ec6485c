"""The test harness: code that wires simulated hardware to the software under test in one process.

``firmware_sim``, ``onboard`` and ``ground`` never import each other; everything that needs a
simulator and a learner side by side (the demo, lockstep missions, the thesis's experiments
on simulated rigs) lives here, and only here, behind the ``kestrel-lab`` command.

- :mod:`harness.cli` — ``kestrel-lab``; each module in :data:`harness.cli.MODULES` adds its
  sub-commands.
- :mod:`harness.missions` — ``kestrel-lab mission``: the ground station's planners on the
  simulator's lockstep world (thesis §3.2.3, §3.3.3).
- :mod:`harness.experiments` — the chapter 5 and 6 experiments on simulated rigs.
- :mod:`harness.demo` — ``make demo`` (``python -m harness.demo``): every program as its own
  process on loopback transports (CAN, MAVLink), one full run into ``logs/<run>/``.
"""

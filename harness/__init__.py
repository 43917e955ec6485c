"""The test harness: code that wires simulated hardware to the software under test in one process.

``firmware_sim``, ``onboard`` and ``ground`` never import each other; everything that needs a
simulator and a learner side by side (the demo, lockstep missions, the thesis's experiments
on simulated rigs) lives here, and only here, behind the ``kestrel-lab`` command.
"""

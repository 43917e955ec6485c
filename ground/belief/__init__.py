"""Target beliefs for the ground station's planner (thesis §3.2.3, §3.3).

Each target is tracked as a Gaussian belief: :mod:`~ground.belief.predictor` moves it forward
with a motion model (DPGP's moment-matched flow, a baseline's forecast, or a stationary
target for pursuit), :mod:`~ground.belief.estimator` fuses it with the helicopter's
observations, including the negative information of not seeing a target, and
:mod:`~ground.belief.disc` holds the geometry of the observation and interception discs.
"""

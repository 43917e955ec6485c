"""The simulated world of the helicopter missions (thesis ch. 3): the targets and their paths.

- :mod:`firmware_sim.world.scenarios` — seeded target generators of CORRIDOR, BLOCKS and the
  city, with true pattern labels.
- :mod:`firmware_sim.world.replay` — real tracks replayed as the targets' true paths.
- :mod:`firmware_sim.world.episodes` — :func:`load_mission`: a scenario's mission definition
  (:mod:`kestrel.mission`) and its source of episodes.
- :mod:`firmware_sim.world.world` — :class:`World` (true positions on the step grid),
  :class:`Camera` (§3.3.1), :class:`Helicopter` (kinematics).
- :mod:`firmware_sim.world.mission_env` — :class:`MissionEnv`, the lockstep environment.
- :mod:`firmware_sim.world.cli` — ``firmware-sim tracks``.
"""

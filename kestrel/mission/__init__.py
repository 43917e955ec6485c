"""The mission contract: what the vehicle and the ground station both read (thesis §3.2–§3.3).

- :mod:`kestrel.mission.definition` — :class:`MissionConfig`, the mission definition (region,
  grid cell, r_int, r_obs, number of targets, observability, rewards, step length) and
  :func:`mission_config`, the definition of a named scenario.
- :mod:`kestrel.mission.replay` — the definition of a mission over replayed tracks
  (``tracks:FILE``) and the reader of that file.
- :mod:`kestrel.mission.catalog` — :func:`mission_for`: resolve a scenario name or
  ``tracks:FILE`` into its definition (what the ground station calls).
- :mod:`kestrel.mission.actions` — :class:`GridAction`, :class:`PositionTarget`,
  :func:`grid_actions` and :class:`Moves`, the helicopter's known, deterministic
  transition (§3.2.1).
- :mod:`kestrel.mission.rewards` — the :class:`RewardModel` protocol and the two reward
  models, :class:`InterceptTrackReward` and :class:`GridShareReward` (§3.2.3, §3.3.3).
- :mod:`kestrel.mission.observations` — :class:`Observation` (what the helicopter knows
  after a step, §3.3.1) and :class:`Alert` (the ground alert network, §3.3.3).
- :mod:`kestrel.mission.roster` — :class:`EpisodeRoster`: which targets an episode has and
  when each is in the world, as the vehicle announces it at the episode's start.

Nothing here simulates targets: the target generators live with the simulator.
"""

"""The ground station's MAVLink side.

- :mod:`ground.link.link` — :class:`MavLink`: a pymavlink ``mavutil`` link (MAVLink 2,
  ``common`` dialect) that tracks the vehicle's state, heartbeats as a GCS at 1 Hz, issues
  commands with retries until COMMAND_ACK, survives loss/corruption/link drops, signs.
- :mod:`ground.link.state` — :class:`VehicleState`, what the link knows of the vehicle.
- :mod:`ground.link.remote_env` — :class:`MavlinkMissionEnv`, the lockstep
  :class:`~firmware_sim.world.mission_env.MissionEnv` interface over a real-time vehicle.
- :mod:`ground.link.progress` — :class:`MissionProgress`, atomically persisted mission
  progress so a restarted ground station resumes.
- :mod:`ground.link.cli` — ``ground status`` (``ground mission --mavlink`` is
  :func:`ground.missions.runner.run_mavlink` on :class:`MavlinkMissionEnv`).
"""

"""The ground station's MAVLink side, on the shared MAVLink core (:mod:`kestrel.mavlink`).

The link, split by job:

- :mod:`ground.link.link` — :class:`MavLink`: the link a program opens; heartbeats as a GCS
  at 1 Hz, survives loss, corruption and link drops, signs; one dispatch table routes what
  the vehicle sends to the parts below.
- :mod:`ground.link.transport` — the connection: open, thread-safe send, reopen.
- :mod:`ground.link.commands` — commands re-sent until COMMAND_ACK, mode changes, setpoints
  (:class:`CommandError`, :class:`LinkError`).
- :mod:`ground.link.state` — :class:`VehicleState`, what the link knows of the vehicle, and
  the telemetry handlers that keep it current.
- :mod:`ground.link.steps` — the vehicle's world steps (:class:`StepFrame`) and STATUSTEXT
  events (:class:`TextEvent`).

Missions over the link:

- :mod:`ground.link.remote_env` — :class:`MavlinkMissionEnv`, the mission-environment
  interface over a real-time vehicle (with :mod:`ground.link.mission_sync` and
  :mod:`ground.link.mission_state`).
- :mod:`ground.link.progress` — :class:`MissionProgress`, atomically persisted mission
  progress so a restarted ground station resumes.
- :mod:`ground.link.cli` — ``ground status`` (``ground mission --mavlink`` is
  :func:`ground.missions.runner.run_mavlink` on :class:`MavlinkMissionEnv`).
"""

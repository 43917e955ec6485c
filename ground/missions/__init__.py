"""The ground station's missions (thesis §3.2.3, §3.3.3): a planner flies interception and
tracking episodes on a running vehicle and learns the targets' motion online.

- :mod:`ground.missions.runner` — :func:`fly_episode` (the one planner loop, whatever the
  transport), :class:`MissionSettings`, :func:`run_mavlink` (``ground mission --mavlink``).
- :mod:`ground.missions.results` — the results JSON and the sliding-window plot.
- :mod:`ground.missions.compare` — ``ground mission-compare``: planners side by side.
- :mod:`ground.missions.model_state` — the learned model saved and reloaded with a mission's
  progress.
- :mod:`ground.missions.rrd` — one rerun recording per run.
- :mod:`ground.missions.cli` — ``ground mission`` and ``ground mission-compare``.
"""

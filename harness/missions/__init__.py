"""Lockstep missions: the ground station's planners flying the simulator's world in one
process (``kestrel-lab mission``) — the fast path of the thesis's mission experiments
(§3.2.3, §3.3.3). The same planners fly a real-time vehicle with ``ground mission --mavlink``.

- :mod:`harness.missions.lockstep` — :func:`run_lockstep`: runs × episodes on
  :class:`firmware_sim.world.mission_env.MissionEnv`.
- :mod:`harness.missions.cli` — ``kestrel-lab mission``.
"""

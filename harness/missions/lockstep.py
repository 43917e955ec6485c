"""Runs × episodes of a planner on the lockstep :class:`MissionEnv`, in one process.

The loop of each episode is the ground station's own :func:`ground.missions.runner.fly_episode`
(the one a MAVLink mission uses); only the transport differs: the simulator's world steps
when the planner has decided, with no sockets in between.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from firmware_sim.world.mission_env import MissionEnv
from ground.missions.runner import EpisodeResult, MissionSettings, fly_episode
from ground.planner.policies import PredictorOptions, geometry_from_config, make_planner


def run_lockstep(settings: MissionSettings,
                 make_recorder: Callable[[int, int, Any], Any] | None = None,
                 progress: Callable[[range], Any] | None = None) -> list[list[EpisodeResult]]:
    """Runs × episodes in-process. Run ``r`` uses world seed ``seed + r`` and planner seed
    ``seed + r`` (a fresh model per run, learning online across its episodes).

    ``make_recorder(run, episode, env)`` may return a context manager whose value is an
    ``on_step`` callable (rerun logging); ``progress`` wraps the range of episodes."""
    out: list[list[EpisodeResult]] = []
    for r in range(settings.runs):
        env = MissionEnv(settings.scenario, seed=settings.seed + r, **settings.env_kwargs)
        planner = make_planner(settings.planner, geometry_from_config(env.config),
                               depth=settings.depth, budget_ms=settings.budget_ms,
                               max_branches=settings.max_branches, seed=settings.seed + r,
                               predictor=PredictorOptions(**settings.planner_kwargs))
        eps = range(settings.episodes)
        results = []
        for e in (progress(eps) if progress else eps):
            if make_recorder is None:
                results.append(fly_episode(env, planner, e))
            else:
                with make_recorder(r, e, env) as on_step:
                    results.append(fly_episode(env, planner, e, on_step))
        out.append(results)
    return out

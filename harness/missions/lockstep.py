"""Runs × episodes of a planner on the lockstep :class:`MissionEnv`, in one process per run.

The loop of each episode is the ground station's own :func:`ground.missions.runner.fly_episode`
(the one a MAVLink mission uses); only the transport differs: the simulator's world steps
when the planner has decided, with no sockets in between. Runs are independent (run ``r``:
world and planner seed ``seed + r``), so with an executor (:mod:`kestrel.executor`: local
processes or a Ray cluster) each run is one task, keyed ``"run r (seed s)"``.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

from firmware_sim.world.mission_env import MissionEnv
from ground.missions.runner import EpisodeResult, MissionSettings, fly_episode
from ground.planner.policies import PredictorOptions, geometry_from_config, make_planner
from kestrel.executor import Executor
from kestrel.executor.local import LocalExecutor


def fly_run(settings: MissionSettings, r: int,
            make_recorder: Callable[[int, int, Any], Any] | None = None,
            progress: Callable[[range], Any] | None = None) -> list[EpisodeResult]:
    """Run ``r``: ``settings.episodes`` episodes on world seed ``seed + r`` with a fresh
    planner of seed ``seed + r`` that learns online across them."""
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
    return results


def run_lockstep(settings: MissionSettings,
                 make_recorder: Callable[[int, int, Any], Any] | None = None,
                 progress: Callable[..., Any] | None = None,
                 executor: Executor | None = None) -> list[list[EpisodeResult]]:
    """Runs × episodes (:func:`fly_run` for each run).

    ``make_recorder(run, episode, env)`` may return a context manager whose value is an
    ``on_step`` callable (rerun logging); ``progress`` wraps the range of episodes. With an
    ``executor`` that runs tasks elsewhere (not a one-process :class:`LocalExecutor`) and no
    recorder, every run is one task and ``progress(keys, total=n)`` wraps the finished runs;
    a recorder writes in this process, so runs with one are flown here, one after another."""
    here = (executor is None or make_recorder is not None or settings.runs == 1
            or (isinstance(executor, LocalExecutor) and executor.jobs == 1))
    if here:
        return [fly_run(settings, r, make_recorder, progress) for r in range(settings.runs)]
    tasks = {f"run {r} (seed {settings.seed + r})": r for r in range(settings.runs)}
    return executor.map(partial(fly_run, settings), tasks, progress=progress).values()

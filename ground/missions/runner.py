"""Episode runner: one planner loop for lockstep (in-process) and MAVLink missions.

The loop (thesis §3.3.1) per step: the planner's beliefs take the observation (seen targets'
exact positions; negative information for the others), the forward search picks a move, the
transport applies it and returns the next observation and the step's reward. After each
episode the observed parts of the targets' tracks are added to the motion model (online
learning, §3.2.3/§3.3.3; Algorithm 2 for the gaps).

A *transport* is anything with the :class:`~firmware_sim.world.mission_env.MissionEnv`
interface — ``config``, ``reset(episode) -> Observation``, ``alerts()``, ``actions()``,
``step(action) -> (Observation, reward, done, info)`` — the lockstep environment itself, or
:class:`ground.missions.mavlink_transport.MavlinkTransport` flying a real-time vehicle.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ground.planner.policies import SearchPlanner, geometry_from_config, make_planner


@dataclass
class StepRecord:
    """What one step looked like (for the rerun recording)."""

    step: int
    t_s: float
    heli_xy: np.ndarray
    truth: np.ndarray | None
    seen: dict[str, np.ndarray]
    intercepted: dict[str, bool]
    beliefs: dict[str, tuple[np.ndarray, np.ndarray]]
    forecasts: dict[str, tuple[np.ndarray, np.ndarray]]
    reward: float
    cumulative: float
    n_patterns: int | None
    decision_ms: float


@dataclass
class EpisodeResult:
    episode: int
    total: float
    rewards: list[float] = field(default_factory=list)
    decision_ms: list[float] = field(default_factory=list)
    n_patterns: int | None = None
    steps: int = 0
    wall_s: float = 0.0


def action_vectors(transport: Any, actions: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    """(A, 2) displacements and (A,) rewards of the transport's actions (grid moves:
    (di, dj)·cell; position targets: target − heli)."""
    cfg = transport.config
    disp = np.zeros((len(actions), 2))
    cells = np.zeros(len(actions), dtype=int)
    heli = np.asarray(getattr(transport, "heli_xy", np.zeros(2)), float)
    for k, a in enumerate(actions):
        if hasattr(a, "di"):
            disp[k] = (a.di * cfg.cell_m, a.dj * cfg.cell_m)
            cells[k] = max(abs(a.di), abs(a.dj))
        else:
            disp[k] = np.array([a.x, a.y]) - heli
            cells[k] = min(2, int(round(float(np.hypot(*disp[k])) / cfg.cell_m)))
    rm = cfg.reward
    costs = (np.asarray(rm.move_cost(cells), float) if hasattr(rm, "move_cost")
             else np.zeros(len(actions)))
    return disp, costs


def _seen(obs: Any) -> dict[str, np.ndarray]:
    return {tid: np.asarray(p, float) for tid, p in zip(obs.track_ids, obs.targets, strict=True)
            if p is not None}


def fly_episode(transport: Any, planner: SearchPlanner, episode: int,
                on_step: Callable[[StepRecord], None] | None = None) -> EpisodeResult:
    """Fly one episode with ``planner`` through ``transport``; learn from it afterwards."""
    t_wall = time.perf_counter()
    obs = transport.reset(episode)
    alerts = {a.track_id: (np.asarray(a.xy, float), np.asarray(a.v_xy, float))
              for a in transport.alerts()}
    ids = list(obs.track_ids)
    planner.begin_episode(obs.t_s, obs.heli_xy, ids, _seen(obs), alerts)
    planner.active = {tid: bool(a) for tid, a in zip(ids, obs.active, strict=True)}
    res = EpisodeResult(episode, 0.0)
    n_dec0 = len(planner.decision_ms)
    done = False
    while not done:
        acts = transport.actions()
        disp, costs = action_vectors(transport, acts)
        k = planner.decide(np.asarray(obs.heli_xy, float), disp, costs)
        forecasts = dict(planner.last_forecast)
        obs, reward, done, info = transport.step(acts[k])
        seen = _seen(obs)
        inter = {tid for tid, f in zip(obs.track_ids, obs.intercepted, strict=True) if f}
        active = {tid: bool(a) for tid, a in zip(obs.track_ids, obs.active, strict=True)}
        planner.observe(obs.t_s, np.asarray(obs.heli_xy, float), seen, inter, active)
        res.rewards.append(float(reward))
        res.total += float(reward)
        if on_step is not None:
            on_step(StepRecord(
                step=int(obs.step), t_s=float(obs.t_s), heli_xy=np.asarray(obs.heli_xy, float),
                truth=None if info.get("truth") is None else np.asarray(info["truth"], float),
                seen=seen, intercepted=dict.fromkeys(inter, True) | {
                    t: False for t in obs.track_ids if t not in inter},
                beliefs={tid: (b.mean, b.cov) for tid, b in planner.tracker.beliefs.items()},
                forecasts=forecasts, reward=float(reward), cumulative=res.total,
                n_patterns=planner.n_patterns, decision_ms=planner.decision_ms[-1]))
    planner.end_episode()
    res.decision_ms = planner.decision_ms[n_dec0:]
    res.n_patterns = planner.n_patterns
    res.steps = len(res.rewards)
    res.wall_s = time.perf_counter() - t_wall
    return res


@dataclass
class MissionSettings:
    """Run settings shared by the CLI, the benchmark and tests."""

    scenario: str
    planner: str
    episodes: int
    runs: int = 1
    seed: int = 0
    depth: int = 3
    budget_ms: float | None = 80.0
    max_branches: int = 3
    env_kwargs: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.runs < 1:
            raise ValueError("episodes and runs must be >= 1")
        if self.depth < 1:
            raise ValueError("depth must be >= 1")


def run_lockstep(settings: MissionSettings,
                 make_recorder: Callable[[int, int, Any], Any] | None = None,
                 progress: Callable[[range], Any] | None = None) -> list[list[EpisodeResult]]:
    """Runs × episodes in-process. Run ``r`` uses world seed ``seed + r`` and planner seed
    ``seed + r`` (a fresh model per run, learning online across its episodes).

    ``make_recorder(run, episode, env)`` may return a context manager whose value is an
    ``on_step`` callable (rerun logging)."""
    from firmware_sim.world.mission_env import MissionEnv

    out: list[list[EpisodeResult]] = []
    for r in range(settings.runs):
        env = MissionEnv(settings.scenario, seed=settings.seed + r, **settings.env_kwargs)
        geo = geometry_from_config(env.config)
        planner = make_planner(settings.planner, geo, depth=settings.depth,
                               budget_ms=settings.budget_ms, max_branches=settings.max_branches,
                               seed=settings.seed + r)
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

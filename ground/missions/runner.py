"""Episode runner: one planner loop for lockstep (in-process) and MAVLink missions.

The loop (thesis §3.3.1) per step: the planner's beliefs take the observation (seen targets'
exact positions; negative information for the others), the forward search picks a move, the
transport applies it and returns the next observation and the step's reward. After each
episode the observed parts of the targets' tracks are added to the motion model (online
learning, §3.2.3/§3.3.3; Algorithm 2 for the gaps), and a DPGP model's split-conformal
covariance scale is refitted on its held-out scores of those tracks
(:mod:`ground.missions.calibration`).

A *transport* is anything with the mission-environment interface — ``config`` (a
:class:`kestrel.mission.definition.MissionConfig`), ``reset(episode) -> Observation``,
``alerts()``, ``actions()``, ``step(action) -> (Observation, reward, done, info)`` —
:class:`ground.link.remote_env.MavlinkMissionEnv` flying a real-time ``firmware-sim heli``
(:func:`run_mavlink`), or the simulator's lockstep environment in one process
(:func:`harness.missions.lockstep.run_lockstep`). Both call :func:`fly_episode` and learn
online after each episode (``SearchPlanner.end_episode``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ground.missions.calibration import episode_scores, scale_record, store_scale
from ground.planner.policies import (
    PredictorOptions,
    SearchPlanner,
    geometry_from_config,
    make_planner,
    warm_up_kernels,
)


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
    calibration: dict[str, list[float]] | None = None   # the DPGP's scale after learning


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
    # held-out scores of the model before it learns the episode, the scale after
    step = float(planner.geometry.dt_s)
    scores = episode_scores(planner, step)
    planner.end_episode()
    if scores and store_scale(planner, scores, step):
        res.calibration = scale_record(planner)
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
    planner_kwargs: dict = field(default_factory=dict)   # extra make_planner arguments

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.runs < 1:
            raise ValueError("episodes and runs must be >= 1")
        if self.depth < 1:
            raise ValueError("depth must be >= 1")


@dataclass
class MavlinkOutcome:
    """What :func:`run_mavlink` flew besides the episode results (for the JSON summary).

    vehicle_rewards : the vehicle's own total per completed episode (None when its
    STATUSTEXT was lost); ground_rewards : the ground's reckoning of the same episodes (the
    steps it flew, plus those restored on resume); joined_at : the step at which the ground
    joined each episode (0 = from its start); reward_source : per episode, which of the two
    the results use — the vehicle's total (computed on the true world) when it arrived,
    else the ground's; missed_episodes : episodes the vehicle flew while no ground
    station listened (not in the results); resumed_episodes : episodes already complete in
    the progress file at start; model_loaded : the learned model reloaded from it;
    model_path : the model file written after the last episode (None: nothing learned);
    env_stats / link_stats : counters of the environment and the link.
    """

    vehicle_rewards: list[float | None] = field(default_factory=list)
    ground_rewards: list[float] = field(default_factory=list)
    joined_at: list[int | None] = field(default_factory=list)
    reward_source: list[str] = field(default_factory=list)
    missed_episodes: list[int] = field(default_factory=list)
    resumed_episodes: int = 0
    model_loaded: bool = False
    model_path: str | None = None
    env_stats: dict[str, int] = field(default_factory=dict)
    link_stats: dict[str, int] = field(default_factory=dict)

    def record(self, ground: float, vehicle: float | None, joined_at: int | None) -> None:
        self.ground_rewards.append(float(ground))
        self.vehicle_rewards.append(None if vehicle is None else float(vehicle))
        self.joined_at.append(joined_at)
        self.reward_source.append("ground" if vehicle is None else "vehicle")

    def total(self, i: int) -> float:
        v = self.vehicle_rewards[i]
        return self.ground_rewards[i] if v is None else v


def run_mavlink(settings: MissionSettings, url: str, *, signing_key: bytes | None = None,
                state_dir: str | Path | None = None, vehicle_timeout_s: float = 20.0,
                make_recorder: Callable[[int, int, Any], Any] | None = None,
                on_episode: Callable[[EpisodeResult], None] | None = None,
                allow_non_loopback: bool = False
                ) -> tuple[list[list[EpisodeResult]], MavlinkOutcome]:
    """Fly ``settings.episodes`` episodes (one run) on the ``firmware-sim heli`` at ``url``
    with the same planner loop as the lockstep runner (world seed = planner seed =
    ``settings.seed``; the vehicle must fly the same scenario and seed).

    With ``state_dir`` the mission progress (:class:`~ground.link.progress.MissionProgress`,
    ``state_dir/mission_state.json``) is updated after every step and the learned model
    (:mod:`ground.missions.model_state`) after every episode, both atomically; a restarted
    ground station with the same ``state_dir`` keeps the completed episodes, reloads the
    model, and re-joins the episode in flight with the rewards it had.

    ``allow_non_loopback``: accept a ``url`` off the loopback interface
    (``--allow-non-loopback``; :func:`kestrel.mavlink.connection.check_url`).

    Raises :class:`ground.link.link.LinkError` when the vehicle is silent for
    ``vehicle_timeout_s``, :class:`ground.link.link.CommandError` when it refuses GUIDED
    (e.g. an unsigned ground station and a signing vehicle)."""
    if settings.runs != 1:
        raise ValueError("a MAVLink mission flies one run (--runs 1)")
    from ground.link.remote_env import LinkTiming, make_remote_env
    from ground.missions.model_state import load_planner_model, persist_learning

    warm_up_kernels(settings.planner)   # compile before the link exists: the vehicle
    # does not wait for it
    env = make_remote_env(url, settings.scenario, settings.seed, signing_key,
                          state_dir=None if state_dir is None else str(state_dir),
                          timing=LinkTiming(vehicle_timeout_s=vehicle_timeout_s),
                          allow_non_loopback=allow_non_loopback, **settings.env_kwargs)
    out = MavlinkOutcome()
    results: list[EpisodeResult] = []
    try:
        planner = make_planner(settings.planner, geometry_from_config(env.config),
                               depth=settings.depth, budget_ms=settings.budget_ms,
                               max_branches=settings.max_branches, seed=settings.seed,
                               predictor=PredictorOptions(**settings.planner_kwargs))
        prog = env.progress
        e = 0
        if prog is not None:
            if prog.model_path is not None:
                load_planner_model(planner, Path(str(state_dir)) / prog.model_path,
                                   int(prog.extra.get("model_n_learned", 1)))
                out.model_loaded = True
            for k, total in enumerate(prog.totals):
                if total != total:  # NaN: flown by the vehicle while nobody listened
                    out.missed_episodes.append(k)
                    continue
                vt = prog.vehicle_totals.get(str(k))
                out.record(float(total), vt, None)
                results.append(EpisodeResult(k, out.total(-1)))
            out.resumed_episodes = len(results)
            e = prog.next_episode
        while e < settings.episodes:
            if make_recorder is None:
                res = fly_episode(env, planner, e)
            else:
                with make_recorder(0, e, env) as on_step:
                    res = fly_episode(env, planner, e, on_step)
            flown = env.episode  # the vehicle may have been past ``e`` already
            out.missed_episodes.extend(range(e, flown))
            res.episode = flown
            # the ground's reckoning includes the steps restored on resume; the vehicle's
            # own total (true world) is preferred when its STATUSTEXT arrived
            out.record(env.episode_reward, env.vehicle_reward(flown), env.joined_at)
            res.total = out.total(-1)
            results.append(res)
            if prog is not None:
                path = persist_learning(planner, prog, str(state_dir), flown + 1)
                if path is not None:
                    out.model_path = str(path)
            if on_episode is not None:
                on_episode(res)
            e = flown + 1
        # an episode-end STATUSTEXT lost or late at the time may have arrived since
        env.link.pump(0.3)
        for i, res in enumerate(results[out.resumed_episodes:], start=out.resumed_episodes):
            if out.vehicle_rewards[i] is None:
                vt = env.vehicle_reward(res.episode)
                if vt is not None:
                    out.vehicle_rewards[i] = vt
                    out.reward_source[i] = "vehicle"
                    res.total = vt
    finally:
        out.env_stats = dict(env.stats)
        out.link_stats = dict(env.link.stats)
        env.close()
    return [results], out

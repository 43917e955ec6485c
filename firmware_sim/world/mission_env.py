"""Lockstep, in-process interception-and-tracking environment (thesis §3.2.1, §3.3.1, §3.3.3).

A planner drives :class:`MissionEnv` directly (no sockets) for speed; the same world, camera
and rewards run inside the MAVLink helicopter (:mod:`firmware_sim.heli`). The mission itself —
definition, actions and the agent's transition, reward models, observations — is the
contract of :mod:`kestrel.mission` that the ground station reads too; this module adds the
targets' true paths (:mod:`firmware_sim.world.episodes`) and steps them.

Deviation, stated: the helicopter flies over obstacles (it is a helicopter; the obstacles
constrain the targets).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from firmware_sim.world.episodes import load_mission
from firmware_sim.world.world import Camera, World
from kestrel.mission.actions import Moves
from kestrel.mission.definition import MissionConfig
from kestrel.mission.observations import Alert, Observation


@dataclass
class EpisodeLog:
    """Per-episode record: rewards per step and (for plots/rerun) the true paths."""

    episode: int
    rewards: list[float] = field(default_factory=list)
    heli: list[np.ndarray] = field(default_factory=list)
    seen: list[np.ndarray] = field(default_factory=list)
    total: float = 0.0


class MissionEnv:
    """Lockstep interception/tracking environment.

    Parameters
    ----------
    scenario : "corridor" | "blocks" | "city" | "tracks:FILE" | ScenarioSpec
    seed : int — episode e's targets come from ``default_rng([seed, e])``.
    info : "full" | "partial" | None — None = the scenario's default (the table of
        :mod:`kestrel.mission.definition`).
    action_space : "grid" (default) | "continuous".
    directions : 8 (default) or 4 compass directions for grid moves.
    n_targets : targets per episode (None = scenario default).
    config, source : give both to bypass scenario resolution (tests, custom worlds).
    **overrides : MissionConfig fields (e.g. ``r_obs_m=300``, ``max_steps=40``;
        ``alert_network=True`` exposes :meth:`alerts` — by default city-partial and replayed
        tracks have it, as §3.3.3).

    Step order: the helicopter moves (deterministically), the targets advance one ``dt_s``,
    then the camera observes and the reward model scores the new state.
    """

    def __init__(self, scenario: str | Any = "blocks", seed: int = 0, *,
                 info: str | None = None, action_space: str = "grid", directions: int = 8,
                 n_targets: int | None = None, config: MissionConfig | None = None,
                 source: Any = None, **overrides: Any) -> None:
        if config is not None and source is not None:
            self.config = replace(config, **overrides) if overrides else config
            self.source = source
        else:
            self.config, self.source = load_mission(scenario, seed, info, n_targets,
                                                    **overrides)
        self.seed = int(seed)
        self.action_space = action_space
        self.reward_model = self.config.reward
        self.camera = Camera(self.config.r_obs_m)
        self.moves = Moves(self.config, action_space, directions)
        self.episode = -1
        self.world: World | None = None
        self.log: EpisodeLog | None = None

    # -- episode ---------------------------------------------------------------------------
    def reset(self, episode: int | None = None) -> Observation:
        """Start episode ``episode`` (default: the next one); helicopter at the start cell."""
        self.episode = self.episode + 1 if episode is None else int(episode)
        cfg = self.config
        tracks = self.source.tracks(self.episode)
        t_end = max(float(tr.t[-1]) for tr in tracks)
        n_steps = int(min(cfg.max_steps, math.ceil(t_end / cfg.dt_s - 1e-9)))
        self.world = World(tracks, cfg.dt_s, max(n_steps, 1))
        self.n_steps = max(n_steps, 1)
        # _active_later[k, i] = target i active at some step >= k (reverse cumulative OR)
        self._active_later = np.logical_or.accumulate(self.world.active[::-1], axis=0)[::-1]
        self.k = 0
        self.heli_xy = cfg.start_xy
        self.cell = cfg.cell_of(self.heli_xy)
        self.intercepted = np.zeros(self.world.n_targets, dtype=bool)
        self.done = False
        self.log = EpisodeLog(self.episode, heli=[self.heli_xy.copy()])
        obs = self._observe()
        return obs

    def labels(self) -> list[Any]:
        """True pattern labels of this episode's targets (evaluation only, never planning)."""
        return list(self.source.labels(self.episode))

    def alerts(self) -> list[Alert]:
        """Initial positions and velocities of this episode's targets (§3.3.3), or [] when the
        scenario has no alert network. Velocity: first finite difference of the true path."""
        if not self.config.alert_network or self.world is None:
            return []
        out = []
        for tr in self.world.tracks:
            v = (tr.xy[1] - tr.xy[0]) / (tr.t[1] - tr.t[0]) if len(tr) > 1 else np.zeros(2)
            out.append(Alert(tr.track_id, float(tr.t[0]), tr.xy[0].copy(), v))
        return out

    # -- actions ---------------------------------------------------------------------------
    def actions(self) -> list[Any]:
        """Available actions now: legal grid moves (never leaving the region); for the
        continuous space the same moves as :class:`PositionTarget` (a finite candidate set
        for the planner — any other target is also accepted by :meth:`step`)."""
        return self.actions_at(self.heli_xy)

    def actions_at(self, heli_xy: np.ndarray) -> list[Any]:
        """The actions available at a (hypothetical) helicopter position — for planners
        expanding a search tree with :meth:`next_heli_xy` (:meth:`Moves.actions_at`)."""
        return self.moves.actions_at(heli_xy)

    def next_heli_xy(self, heli_xy: np.ndarray, action: Any) -> tuple[np.ndarray, int]:
        """Deterministic agent transition (§3.2.1): next position and cells moved
        (:meth:`Moves.next_heli_xy`)."""
        return self.moves.next_heli_xy(heli_xy, action)

    # -- step ------------------------------------------------------------------------------
    def step(self, action: Any) -> tuple[Observation, float, bool, dict[str, Any]]:
        """Apply ``action`` for one step. Returns (observation, reward, done, info).

        info: ``seen`` (n,) bool, ``newly_intercepted`` (n,) bool, ``move_cells``, and
        ``truth`` (n, 2) true positions — for logging and evaluation only; a planner that
        reads ``truth`` cheats."""
        if self.world is None:
            raise RuntimeError("call reset() first")
        if self.done:
            raise RuntimeError("episode is over; call reset()")
        self.moves.check(action)
        self.heli_xy, moved = self.next_heli_xy(self.heli_xy, action)
        self.cell = self.config.cell_of(self.heli_xy)
        self.k += 1
        w = self.world
        xy, act = w.positions[self.k], w.active[self.k]
        r, after = self.reward_model.evaluate(self.heli_xy, xy, self.intercepted, act, moved)
        newly = after & ~self.intercepted
        self.intercepted = after
        reward = float(r)
        obs = self._observe()
        later = self._active_later[self.k]  # (n,) target still in the world at some step >= k
        self.done = (self.k >= self.n_steps or not later.any()
                     or (self.reward_model.ends_when_all_intercepted
                         and bool(np.all(self.intercepted | ~later))))
        self.log.rewards.append(reward)
        self.log.total += reward
        self.log.heli.append(self.heli_xy)
        info = {"seen": self._seen, "newly_intercepted": newly, "move_cells": moved,
                "truth": xy.copy(), "episode_reward": self.log.total}
        return obs, reward, self.done, info

    def _observe(self) -> Observation:
        w = self.world
        xy, act = w.positions[self.k], w.active[self.k]
        seen = self.camera.seen_mask(self.heli_xy, xy, act)
        self._seen = seen
        self.log.seen.append(seen)
        return Observation(
            step=self.k, t_s=self.k * self.config.dt_s, heli_xy=self.heli_xy.copy(),
            targets=tuple(xy[i].copy() if s else None for i, s in enumerate(seen)),
            intercepted=tuple(bool(v) for v in self.intercepted),
            active=tuple(bool(v) for v in act), track_ids=w.track_ids)

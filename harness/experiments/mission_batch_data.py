"""Lockstep CORRIDOR episodes as batch data (thesis §5.1.1's D, §3.2.3's mission).

In lockstep the whole world state is known, so a mission step is a batch transition
(s, a, r, s', terminal) with the state

    s = (h_x, h_y, x, y, v_x, v_y)

— the helicopter's cell centre h, the target's true position (x, y) and its displacement over
the last step v (0 at the first step), all in metres. CORRIDOR has one target and ends when it
is intercepted, so no "intercepted" flag is needed: such states are terminal. Grid moves are
logged as their displacement (di, dj) in cells (17 moves: stay, one- and two-cell moves in 8
directions, :func:`kestrel.mission.actions.grid_actions`), so MFMC treats actions as
continuous (a planner's move is matched to the nearest logged (state, move), not only to
logged uses of the same move, which a few dozen episodes cover too thinly); a continuous
action (the position-target policies of the chapter-6 experiment) is flown as the nearest
legal grid move.

MFMC's distance (eq. 5.5, range-normalised as in §5.3) over this state is

    Δ(s, s') = |Δh_x|/W + |Δh_y|/H + |Δx|/W + |Δy|/H + |Δv_x|/V + |Δv_y|/V

    [+ |Δa_i|/w + |Δa_j|/w]

with W × H the mission region (1100 m × 400 m), V = 2·(2√2 cells = 141 m) the width of the
displacement box per axis, and w the action width in cells: w = 4, the width of the action
box [−2, 2] (range normalisation as §5.3), or smaller to weigh an action mismatch more
(choices: the thesis has no mission state; fixed ranges keep Δ the same for every data
size). :func:`mfmc_ranges` returns the state ranges, :func:`action_box` the action's.

The relative state (x − h_x, y − h_y, v_x, v_y) (:func:`relative`, ranges
:func:`relative_ranges`: ±W, ±H, ±V/2) drops the helicopter's absolute cell: CORRIDOR's
target motion and the interception reward are nearly invariant to a common translation, the
region's edges (the helicopter's moves are clipped there, the target's episode ends there)
are what it ignores.

:class:`PlannerPolicy` turns a mission planner (belief tracking + forward search) into a
batch policy state → action: the planner's belief starts at the state's target position with
the previous position (x − v) as its one-step history, then it decides. Deviation, stated: in a
flight the motion model conditions on the target's whole observed history; from a stitched
state only the last step is known.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from typing import Any

import numpy as np

from firmware_sim.world.mission_env import MissionEnv
from ground.batch.transitions import Episode, Transitions
from ground.missions.runner import action_vectors
from ground.planner.policies import SearchPlanner
from kestrel.cli import InputError
from kestrel.tracks.trajectory import Trajectory

ACTION_LOW = np.array([-2.0, -2.0])
ACTION_HIGH = np.array([2.0, 2.0])
TRACK_ID = "target"

#: a map of batch states (m, 6) to another state representation (m, d)
StateMap = Callable[[np.ndarray], np.ndarray]
#: behaviour policy: (state, legal moves, rng) -> index into the legal moves, and the logged
#: action (its label, or the continuous displacement in cells)
Behaviour = Callable[[np.ndarray, list, np.random.Generator], tuple[int, Any]]


@dataclass(frozen=True)
class MissionSetup:
    """The lockstep mission the experiments fly (recorded in every results JSON)."""

    scenario: str = "corridor"
    n_targets: int = 1

    def env(self, seed: int) -> MissionEnv:
        return MissionEnv(self.scenario, seed=seed, info="full", n_targets=self.n_targets)

    def as_dict(self) -> dict:
        return {"scenario": self.scenario, "n_targets": self.n_targets, "info": "full"}


def state_of(env: MissionEnv) -> np.ndarray:
    """s = (h, target position, last displacement) of the world now (module docstring)."""
    k = env.k
    pos = env.world.positions
    v = pos[k, 0] - pos[k - 1, 0] if k > 0 else np.zeros(2)
    return np.concatenate([env.heli_xy, pos[k, 0], v])


def mfmc_ranges(env: MissionEnv) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of Δ's normalisation (module docstring): region for positions, ±2√2 cells
    per step for the displacement."""
    x0, y0, x1, y1 = env.config.bounds
    vmax = 2.0 * np.sqrt(2.0) * env.config.cell_m
    low = np.array([x0, y0, x0, y0, -vmax, -vmax])
    high = np.array([x1, y1, x1, y1, vmax, vmax])
    return low, high


def relative(states: np.ndarray) -> np.ndarray:
    """The relative state (x − h_x, y − h_y, v_x, v_y) of states (m, 6) (module docstring)."""
    s = np.atleast_2d(np.asarray(states, float))
    return np.column_stack([s[:, 2:4] - s[:, 0:2], s[:, 4:6]])


def relative_ranges(env: MissionEnv) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of Δ over the relative state: ±(W, H) for the offset, ±2√2 cells per step
    for the displacement."""
    x0, y0, x1, y1 = env.config.bounds
    vmax = 2.0 * np.sqrt(2.0) * env.config.cell_m
    high = np.array([x1 - x0, y1 - y0, vmax, vmax])
    return -high, high


def action_box(width: float) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) whose width normalises MFMC's action term: ``width`` cells per axis (4 =
    the action box [−2, 2]; smaller weighs a mismatch of the action more against one of the
    state)."""
    if not width > 0:
        raise InputError(f"the action width must be > 0 cells, got {width}")
    return np.full(2, -0.5 * width), np.full(2, 0.5 * width)


def pursuit_index(state: np.ndarray, acts: list, cell_m: float) -> int:
    """Greedy pursuit from the state alone: the legal move that ends closest to where the
    target will be if it keeps its last displacement (ties: the earlier move)."""
    aim = state[2:4] + state[4:6]
    d = np.array([np.hypot(*(state[:2] + cell_m * np.array([a.di, a.dj]) - aim)) for a in acts])
    return int(np.argmin(np.round(d, 6)))


def nearest_move(acts: list, cells: np.ndarray) -> int:
    """Index of the legal grid move nearest to a continuous displacement ``cells`` (2,)."""
    d = [np.hypot(a.di - cells[0], a.dj - cells[1]) for a in acts]
    return int(np.argmin(np.round(d, 9)))


def epsilon_pursuit(epsilon: float, cell_m: float, uniform_box: bool = False) -> Behaviour:
    """Behaviour policy: with probability ``epsilon`` a random action, else
    :func:`pursuit_index`. The random action is a uniformly drawn legal move, or with
    ``uniform_box`` a displacement uniform in [-2, 2]² cells (logged as drawn, flown as the
    nearest legal move). Logged actions are displacements in cells."""

    def act(state: np.ndarray, acts: list, rng: np.random.Generator) -> tuple[int, Any]:
        if rng.random() < epsilon:
            if uniform_box:
                a = rng.uniform(ACTION_LOW, ACTION_HIGH)
                return nearest_move(acts, a), a
            i = int(rng.integers(len(acts)))
        else:
            i = pursuit_index(state, acts, cell_m)
        return i, np.array([acts[i].di, acts[i].dj], float)

    return act


@dataclass
class Logged:
    """Logged episodes (batch data) and the targets' true tracks (for the motion model)."""

    episodes: list[Episode] = field(default_factory=list)
    tracks: list[Trajectory] = field(default_factory=list)

    def transitions(self, transform: StateMap | None = None) -> Transitions:
        """The logged steps as one-step transitions (continuous actions, module docstring),
        states mapped by ``transform`` (e.g. :func:`relative`) when given."""
        eps = self.episodes if transform is None else [
            replace(ep, observations=transform(ep.observations)) for ep in self.episodes]
        return Transitions.from_episodes(eps, discrete=False)

    def start_states(self, transform: StateMap | None = None) -> np.ndarray:
        s = np.array([ep.observations[0] for ep in self.episodes])
        return s if transform is None else transform(s)

    def returns(self) -> np.ndarray:
        return np.array([float(ep.rewards.sum()) for ep in self.episodes])


def true_track(env: MissionEnv) -> Trajectory:
    """The target's true path over the episode's steps (fully observed)."""
    w = env.world
    ks = np.flatnonzero(w.active[:, 0])
    return Trajectory(TRACK_ID, ks * env.config.dt_s, w.positions[ks, 0].copy())


def log_episodes(setup: MissionSetup, episodes: range, seed: int, behaviour: Behaviour
                 ) -> Logged:
    """Fly ``behaviour`` on world seed ``seed`` for ``episodes``; behaviour randomness from
    ``default_rng([seed, episode])``."""
    env = setup.env(seed)
    out = Logged()
    for e in episodes:
        rng = np.random.default_rng([seed, e])
        env.reset(e)
        obs, acts_log, rews = [state_of(env)], [], []
        done = False
        while not done:
            acts = env.actions()
            i, logged = behaviour(obs[-1], acts, rng)
            _, r, done, _ = env.step(acts[i])
            obs.append(state_of(env))
            acts_log.append(logged)
            rews.append(r)
        terminated = bool(env.intercepted.all())
        out.episodes.append(Episode(np.array(obs), np.array(acts_log), np.array(rews),
                                    terminated, not terminated, e))
        out.tracks.append(true_track(env))
    return out


def rollout_returns(setup: MissionSetup, policy: Callable[[np.ndarray], np.ndarray],
                    episodes: range, seed: int, transform: StateMap | None = None
                    ) -> np.ndarray:
    """Real lockstep returns of a batch policy (states, mapped by ``transform`` when given →
    displacements in cells, flown as the nearest legal grid move)."""
    env = setup.env(seed)
    out = []
    for e in episodes:
        env.reset(e)
        done, total = False, 0.0
        while not done:
            s = state_of(env)
            acts = env.actions()
            x = s[None] if transform is None else transform(s[None])
            i = nearest_move(acts, np.asarray(policy(x), float).reshape(2))
            _, r, done, _ = env.step(acts[i])
            total += r
        out.append(total)
    return np.array(out)


class PlannerPolicy:
    """A mission planner as a batch policy over :func:`state_of` states (module docstring):
    states (m, 6) → its grid moves as displacements (m, 2) in cells.

    ``env`` supplies the legal moves at a helicopter position and the mission config; the
    planner's beliefs are reset for every state, its learned motion model is kept."""

    def __init__(self, planner: SearchPlanner, env: MissionEnv) -> None:
        self.planner = planner
        self.env = env

    def __call__(self, states: np.ndarray) -> np.ndarray:
        states = np.atleast_2d(np.asarray(states, float))
        dt = self.env.config.dt_s
        out = np.empty((len(states), 2))
        p = self.planner
        for n, s in enumerate(states):
            heli = s[:2].copy()
            p.begin_episode(0.0, heli, [TRACK_ID], {TRACK_ID: s[2:4] - s[4:6]})
            p.observe(dt, heli, {TRACK_ID: s[2:4].copy()}, set(), {TRACK_ID: True})
            acts = self.env.actions_at(heli)
            disp, costs = action_vectors(SimpleNamespace(config=self.env.config,
                                                         heli_xy=heli), acts)
            k = p.decide(heli, disp, costs)
            out[n] = (acts[k].di, acts[k].dj)
        return out

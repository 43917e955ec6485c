"""Lockstep, in-process interception-and-tracking environment (thesis §3.2.1, §3.3.1, §3.3.3).

The ground station's planner drives :class:`MissionEnv` directly (no sockets) for speed; the
same world, camera and rewards run inside the MAVLink helicopter (:mod:`firmware_sim.heli`).
Rewards are defined once, here, by a *reward model* the planner can also evaluate on
hypothetical states (:attr:`MissionEnv.reward_model`).

Scenarios (geometry from :mod:`firmware_sim.world.scenarios`; mission parameters here):

============  ======  =========  ===========  =========  ======  =====================
scenario      cell    r_int      r_obs        targets    info    rewards
============  ======  =========  ===========  =========  ======  =====================
corridor      50 m    50 m       ∞            1          full    −10/step, +100 (§3.2.3)
blocks        50 m    50 m       250 m        3          partial −10, +100, +1 (§3.3.3)
city          254 m   (cell)     ∞            1          full    0/−1/−2, +10 (§3.2.3)
city partial  254 m   0.25 mi    1.5 mi       3          partial −10, +100, +1 (§3.3.3)
tracks:FILE   side/20 side/12.7  side·0.47    3          partial −10, +100, +1 (as city)
============  ======  =========  ===========  =========  ======  =====================

One step lasts the scenario's sampling period ``dt_s`` (corridor/blocks 10 s, city 30 s). The
helicopter's grid actions (§3.2.3) are *stay*, *move one cell* or *move two cells* in one of
``directions`` (8 or 4) compass directions; it sits at cell centres; moves leaving the region
are not offered. Continuous actions (``action_space="continuous"``) are position targets
flown at the speed limit ``2·√2·cell/dt`` (so every grid move is reachable in one step).

Deviations, stated: the thesis gives the CORRIDOR/BLOCKS rewards for one target; with several
targets each not-yet-intercepted *active* target costs −10 per step and pays +100 once when
intercepted, and every active target within ``r_obs`` pays +1 per step (the sum over targets,
which reduces to the thesis's reward for one target). The helicopter flies over obstacles
(it is a helicopter; the obstacles constrain the targets). The grid cell size of CORRIDOR and
BLOCKS is not given in the thesis; 50 m cells keep the targets (40–60 m per step) slower than
the helicopter (≤ 2 cells = 100 m per step).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from firmware_sim.world.replay import ReplayTracks, read_tracks_csv
from firmware_sim.world.world import Camera, World
from kestrel.cli import InputError
from kestrel.tracks.trajectory import Trajectory

MILE_M = 1609.344


# ---------------------------------------------------------------------------------------------
# actions
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class GridAction:
    """Move ``(di, dj)`` cells (i along x/east, j along y/north); ``cells`` = 0, 1 or 2."""

    di: int
    dj: int

    @property
    def cells(self) -> int:
        return max(abs(self.di), abs(self.dj))

    @property
    def name(self) -> str:
        if self.cells == 0:
            return "stay"
        d = {(0, 1): "N", (1, 1): "NE", (1, 0): "E", (1, -1): "SE", (0, -1): "S",
             (-1, -1): "SW", (-1, 0): "W", (-1, 1): "NW"}
        c = self.cells
        return f"{d[(self.di // c, self.dj // c)]}{c}"


@dataclass(frozen=True, slots=True)
class PositionTarget:
    """Continuous action: fly towards ``(x, y)`` metres for one step at the speed limit."""

    x: float
    y: float


def grid_actions(directions: int = 8) -> tuple[GridAction, ...]:
    """Stay plus one- and two-cell moves in ``directions`` (4 or 8) compass directions."""
    if directions not in (4, 8):
        raise ValueError(f"directions must be 4 or 8, got {directions}")
    dirs = [(0, 1), (1, 0), (0, -1), (-1, 0)]
    if directions == 8:
        dirs += [(1, 1), (1, -1), (-1, -1), (-1, 1)]
    acts = [GridAction(0, 0)]
    for c in (1, 2):
        acts += [GridAction(c * a, c * b) for a, b in dirs]
    return tuple(acts)


# ---------------------------------------------------------------------------------------------
# rewards
# ---------------------------------------------------------------------------------------------
_STD_NORMAL = np.random.default_rng(0).standard_normal((256, 2))  # common random numbers


class RewardModel(Protocol):
    """What the planner may evaluate. Shapes broadcast over leading batch dims ``...``."""

    ends_when_all_intercepted: bool

    def evaluate(self, heli_xy: np.ndarray, targets_xy: np.ndarray, intercepted: np.ndarray,
                 active: np.ndarray, move_cells: np.ndarray | int
                 ) -> tuple[np.ndarray, np.ndarray]: ...

    def expected(self, heli_xy: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                 p_intercepted: np.ndarray, active: np.ndarray, move_cells: int,
                 n_samples: int = 64) -> tuple[float, np.ndarray]: ...


def _gaussian_points(mean: np.ndarray, cov: np.ndarray, n_samples: int) -> np.ndarray:
    """Fixed-sample (common random numbers) points of N(mean_i, cov_i): (n, S, 2).

    x = μ + L z with L L^T = Σ (Cholesky, jittered for singular Σ), z the first S rows of a
    fixed standard-normal table — deterministic, so planners comparing actions see the same
    noise (variance reduction)."""
    mean = np.asarray(mean, dtype=float).reshape(-1, 2)
    cov = np.asarray(cov, dtype=float).reshape(-1, 2, 2)
    L = np.linalg.cholesky(cov + 1e-9 * np.eye(2))
    z = _STD_NORMAL[:n_samples]
    return mean[:, None, :] + np.einsum("nij,sj->nsi", L, z)


@dataclass(frozen=True)
class InterceptTrackReward:
    """CORRIDOR / BLOCKS / partial city rewards (§3.2.3, §3.3.3), summed over targets.

    For each *active* target i after the step, with d_i = ‖x_i − x^a‖:

    .. math::
        r_i = \\begin{cases} +B_{int} & \\text{not intercepted before and } d_i \\le r_{int}\\\\
                             c_{step} & \\text{not intercepted and } d_i > r_{int}\\\\
                             0 & \\text{intercepted before}\\end{cases}
              + B_{trk}\\,[d_i \\le r_{obs}]

    with c_step = −10, B_int = +100, B_trk = +1 (BLOCKS) or 0 (CORRIDOR).
    """

    r_int_m: float
    r_obs_m: float
    step_penalty: float = -10.0
    intercept_bonus: float = 100.0
    track_bonus: float = 1.0

    @property
    def ends_when_all_intercepted(self) -> bool:
        """Nothing left to earn once all are intercepted when tracking pays nothing."""
        return self.track_bonus == 0.0

    def evaluate(self, heli_xy: np.ndarray, targets_xy: np.ndarray, intercepted: np.ndarray,
                 active: np.ndarray, move_cells: np.ndarray | int = 0
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Reward (...) of arriving in the state; intercepted flags (..., n) afterwards.

        heli_xy (..., 2); targets_xy (..., n, 2); intercepted, active (..., n) bool."""
        h = np.asarray(heli_xy, dtype=float)[..., None, :]
        d2 = np.sum((np.asarray(targets_xy, dtype=float) - h) ** 2, axis=-1)
        act = np.asarray(active, dtype=bool)
        was = np.asarray(intercepted, dtype=bool)
        hit = (d2 <= self.r_int_m ** 2) & act & ~was
        pending = act & ~was & ~hit
        r = (self.intercept_bonus * hit.sum(-1) + self.step_penalty * pending.sum(-1))
        if self.track_bonus:
            r = r + self.track_bonus * ((d2 <= self.r_obs_m ** 2) & act).sum(-1)
        return r.astype(float), was | hit

    def expected(self, heli_xy: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                 p_intercepted: np.ndarray, active: np.ndarray, move_cells: int = 0,
                 n_samples: int = 64) -> tuple[float, np.ndarray]:
        """Expected reward under independent Gaussian beliefs N(mean_i, cov_i) (n, 2)/(n,2,2)
        and P(intercepted before) ``p_intercepted`` (n,); returns (E[r], P(intercepted after)).

        E[r_i] = p̄_i (P_int,i B_int + (1 − P_int,i) c_step) + B_trk P_obs,i with p̄_i = 1 − p_i
        and P_int,i = P(d_i ≤ r_int), P_obs,i = P(d_i ≤ r_obs) by fixed-sample Monte Carlo."""
        pts = _gaussian_points(mean, cov, n_samples)
        d2 = np.sum((pts - np.asarray(heli_xy, dtype=float)) ** 2, axis=-1)
        p_int = np.mean(d2 <= self.r_int_m ** 2, axis=1)
        act = np.asarray(active, dtype=bool)
        p_before = np.asarray(p_intercepted, dtype=float)
        not_yet = (1.0 - p_before) * act
        r = not_yet * (p_int * self.intercept_bonus + (1 - p_int) * self.step_penalty)
        if self.track_bonus:
            r = r + self.track_bonus * np.mean(d2 <= self.r_obs_m ** 2, axis=1) * act
        return float(r.sum()), p_before + not_yet * p_int


@dataclass(frozen=True)
class GridShareReward:
    """Full-information city rewards (§3.2.3): moves 0/−1/−2, +10 per step per target sharing
    the helicopter's grid cell.

    .. math:: r = c_{move}(k) + B_{share} \\sum_i [\\mathrm{cell}(x_i) = \\mathrm{cell}(x^a)]

    ``intercepted`` is bookkeeping only (set once a target has shared the cell)."""

    cell_m: float
    origin: tuple[float, float]
    move_costs: tuple[float, float, float] = (0.0, -1.0, -2.0)
    share_bonus: float = 10.0
    ends_when_all_intercepted: bool = False

    def cells(self, xy: np.ndarray) -> np.ndarray:
        """Integer grid cell (..., 2) of points (..., 2)."""
        return np.floor((np.asarray(xy, dtype=float) - self.origin) / self.cell_m).astype(int)

    def move_cost(self, move_cells: np.ndarray | int) -> np.ndarray:
        k = np.clip(np.asarray(move_cells, dtype=int), 0, len(self.move_costs) - 1)
        return np.asarray(self.move_costs, dtype=float)[k]

    def evaluate(self, heli_xy: np.ndarray, targets_xy: np.ndarray, intercepted: np.ndarray,
                 active: np.ndarray, move_cells: np.ndarray | int = 0
                 ) -> tuple[np.ndarray, np.ndarray]:
        hc = self.cells(heli_xy)[..., None, :]
        share = np.all(self.cells(targets_xy) == hc, axis=-1) & np.asarray(active, dtype=bool)
        r = self.move_cost(move_cells) + self.share_bonus * share.sum(-1)
        return np.asarray(r, dtype=float), np.asarray(intercepted, dtype=bool) | share

    def expected(self, heli_xy: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                 p_intercepted: np.ndarray, active: np.ndarray, move_cells: int = 0,
                 n_samples: int = 64) -> tuple[float, np.ndarray]:
        pts = _gaussian_points(mean, cov, n_samples)
        share = np.all(self.cells(pts) == self.cells(heli_xy), axis=-1).mean(axis=1)
        act = np.asarray(active, dtype=bool)
        r = float(self.move_cost(move_cells)) + self.share_bonus * float((share * act).sum())
        p = np.asarray(p_intercepted, dtype=float)
        return r, p + (1 - p) * share * act


# ---------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MissionConfig:
    """Everything that defines a mission besides the targets' paths (validated here).

    bounds: (xmin, ymin, xmax, ymax) metres; agent_start: (x, y) snapped to a cell centre;
    info: "full" (camera sees everything: r_obs = ∞, §3.2) or "partial" (§3.3).
    """

    name: str
    bounds: tuple[float, float, float, float]
    cell_m: float
    dt_s: float
    r_int_m: float
    r_obs_m: float
    n_targets: int
    info: str
    reward: Any
    agent_start: tuple[float, float]
    max_steps: int = 200
    alert_network: bool = False
    obstacles: tuple[tuple[float, float, float, float], ...] = ()
    altitude_m: float = 50.0

    def __post_init__(self) -> None:
        x0, y0, x1, y1 = self.bounds
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"{self.name}: empty bounds {self.bounds}")
        for k in ("cell_m", "dt_s", "r_int_m", "r_obs_m"):
            if not getattr(self, k) > 0:
                raise ValueError(f"{self.name}: {k} must be > 0")
        if self.info not in ("full", "partial"):
            raise ValueError(f"{self.name}: info must be 'full' or 'partial'")
        if self.n_targets < 1 or self.max_steps < 1:
            raise ValueError(f"{self.name}: n_targets and max_steps must be >= 1")

    @cached_property
    def grid_shape(self) -> tuple[int, int]:
        """(nx, ny) cells covering the bounds."""
        x0, y0, x1, y1 = self.bounds
        return (max(1, math.ceil((x1 - x0) / self.cell_m - 1e-9)),
                max(1, math.ceil((y1 - y0) / self.cell_m - 1e-9)))

    @property
    def speed_limit_ms(self) -> float:
        """Continuous-action speed limit: two diagonal cells per step."""
        return 2.0 * math.sqrt(2.0) * self.cell_m / self.dt_s

    def cell_of(self, xy: Sequence[float]) -> tuple[int, int]:
        """Grid cell (i, j) containing ``xy`` (clipped to the grid)."""
        nx, ny = self.grid_shape
        i = math.floor((float(xy[0]) - self.bounds[0]) / self.cell_m)
        j = math.floor((float(xy[1]) - self.bounds[1]) / self.cell_m)
        return min(max(i, 0), nx - 1), min(max(j, 0), ny - 1)

    def cell_centre(self, ij: tuple[int, int]) -> np.ndarray:
        return np.array([self.bounds[0] + (ij[0] + 0.5) * self.cell_m,
                         self.bounds[1] + (ij[1] + 0.5) * self.cell_m])


def _rect(r: Any) -> tuple[float, float, float, float]:
    return (float(r.x0), float(r.y0), float(r.x1), float(r.y1))


def mission_config(name: str, spec: Any = None, info: str | None = None,
                   n_targets: int | None = None, **overrides: Any) -> MissionConfig:
    """The mission parameters of scenario ``name`` (table in the module docstring).

    ``spec`` is the scenario's :class:`~firmware_sim.world.scenarios.ScenarioSpec` (geometry);
    ``info`` overrides full/partial (``city`` with ``info="partial"`` is §3.3.3's city);
    ``overrides`` replace any :class:`MissionConfig` field.
    """
    if name == "corridor":
        b = _rect(spec.bounds)
        cell = 50.0
        info = info or "full"
        r_int = cell
        r_obs = math.inf if info == "full" else 5 * cell
        reward = InterceptTrackReward(r_int, r_obs, track_bonus=0.0)
        start = (0.5 * (b[0] + b[2]), b[3] - cell)  # beside the corridor, half-way along
        cfg = MissionConfig(name, b, cell, float(spec.dt_s), r_int, r_obs, n_targets or 1,
                            info, reward, start, max_steps=60)
    elif name == "blocks":
        b = _rect(spec.bounds)
        cell = 50.0
        info = info or "partial"
        r_int, r_obs = cell, (5 * cell if info == "partial" else math.inf)
        reward = InterceptTrackReward(r_int, r_obs)
        # near the right opening, the targets' start in view but outside r_int
        sx, sy = spec.starts[0]
        start = (min(sx, b[2] - cell), sy + 3.5 * cell)
        cfg = MissionConfig(name, b, cell, float(spec.dt_s), r_int, r_obs, n_targets or 3,
                            info, reward, start, max_steps=60,
                            obstacles=tuple(_rect(o) for o in spec.obstacles))
    elif name == "city":
        b = _rect(spec.bounds)
        grid_n = int(getattr(spec, "grid_n", 20))
        cell = (b[2] - b[0]) / grid_n
        info = info or "full"
        centre = (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]))
        if info == "full":
            reward: Any = GridShareReward(cell, (b[0], b[1]))
            cfg = MissionConfig(name, b, cell, float(spec.dt_s), cell / 2, math.inf,
                                n_targets or 1, info, reward, centre, max_steps=80,
                                altitude_m=150.0)
        else:
            r_int, r_obs = 0.25 * MILE_M, 1.5 * MILE_M
            cfg = MissionConfig(name, b, cell, float(spec.dt_s), r_int, r_obs, n_targets or 3,
                                info, InterceptTrackReward(r_int, r_obs), centre,
                                max_steps=80, alert_network=True, altitude_m=150.0)
    else:
        raise ValueError(f"no mission parameters for scenario {name!r}")
    return replace(cfg, **overrides) if overrides else cfg


def replay_config(source: ReplayTracks, name: str, info: str | None = None,
                  n_targets: int | None = None, **overrides: Any) -> MissionConfig:
    """Mission parameters for replayed tracks: the city's proportions (§3.3.3) scaled to the
    data's extent (20 cells along the longer side, r_obs ≈ 1.5/3.16 and r_int ≈ 0.25/3.16 of
    that side), one step = the tracks' median sampling period."""
    x0, y0, x1, y1 = source.extent()
    side = max(x1 - x0, y1 - y0, 1.0)
    pad = 0.05 * side
    b = (x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    side = max(b[2] - b[0], b[3] - b[1])
    cell = side / 20
    city_side = math.sqrt(10.0) * MILE_M
    info = info or "partial"
    r_int = side * 0.25 * MILE_M / city_side
    r_obs = side * 1.5 * MILE_M / city_side if info == "partial" else math.inf
    dt = source.median_dt()
    durations = [tr.t[-1] - tr.t[0] for tr in source.all_tracks]
    max_steps = int(min(2000, math.ceil(max(durations) / dt) + 1))
    cfg = MissionConfig(name, b, cell, dt, r_int, r_obs,
                        n_targets or source.targets_per_episode, info,
                        InterceptTrackReward(r_int, r_obs),
                        (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])), max_steps=max_steps,
                        alert_network=True)
    return replace(cfg, **overrides) if overrides else cfg


class SpecTracks:
    """Episodes drawn from a scenario spec: episode ``e`` uses ``default_rng([seed, e])``, so
    episodes are reproducible and independent of how many were run before."""

    def __init__(self, spec: Any, n_targets: int, seed: int) -> None:
        self.spec, self.n_targets, self.seed = spec, int(n_targets), int(seed)
        self._labels: dict[int, list[str]] = {}

    def tracks(self, episode: int) -> list[Trajectory]:
        rng = np.random.default_rng([self.seed, int(episode)])
        if hasattr(self.spec, "sample_episode"):
            pairs = self.spec.sample_episode(rng, n_targets=self.n_targets,
                                             id_prefix=f"e{episode}-")
        else:
            pairs = [self.spec.sample_track(rng, t0=0.0, track_id=f"e{episode}-{i}")
                     for i in range(self.n_targets)]
        self._labels[episode] = [lab for _, lab in pairs]
        return [tr for tr, _ in pairs]

    def labels(self, episode: int) -> list[str]:
        if episode not in self._labels:
            self.tracks(episode)
        return self._labels[episode]


class ExplicitTracks:
    """Episodes from given lists of tracks (tests, custom experiments)."""

    def __init__(self, episodes: Sequence[Sequence[Trajectory]]) -> None:
        self.episodes = [list(e) for e in episodes]

    def tracks(self, episode: int) -> list[Trajectory]:
        return self.episodes[episode % len(self.episodes)]

    def labels(self, episode: int) -> list[None]:
        return [None] * len(self.tracks(episode))


def load_mission(scenario: str | Any, seed: int = 0, info: str | None = None,
                 n_targets: int | None = None, **overrides: Any) -> tuple[MissionConfig, Any]:
    """Resolve ``"corridor"|"blocks"|"city"|"tracks:FILE"`` (or a ScenarioSpec) into a
    :class:`MissionConfig` and a track source with ``tracks(episode)``/``labels(episode)``.

    Raises :class:`InputError` for an unknown scenario or a bad tracks file."""
    if isinstance(scenario, str) and scenario.startswith("tracks:"):
        path = Path(scenario[len("tracks:"):])
        if not str(path):
            raise InputError("tracks: needs a file, e.g. tracks:data/trips.csv")
        tracks = read_tracks_csv(path)
        src = ReplayTracks(tracks, n_targets or (1 if info == "full" else 3), seed=seed)
        return replay_config(src, f"tracks:{path.name}", info, n_targets, **overrides), src
    if isinstance(scenario, str):
        from firmware_sim.world.scenarios import get_scenario
        try:
            spec = get_scenario(scenario)
        except (KeyError, ValueError) as exc:
            raise InputError(str(exc).strip("'\"")) from None
    else:
        spec = scenario
    cfg = mission_config(spec.name, spec, info, n_targets, **overrides)
    return cfg, SpecTracks(spec, cfg.n_targets, seed)


# ---------------------------------------------------------------------------------------------
# the environment
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Observation:
    """What the helicopter knows after a step (thesis §3.3.1 observation).

    targets[i]: exact (2,) position when the camera sees target i, else ``None``;
    intercepted[i]: target i has been intercepted; active[i]: target i is in the world.
    """

    step: int
    t_s: float
    heli_xy: np.ndarray
    targets: tuple[np.ndarray | None, ...]
    intercepted: tuple[bool, ...]
    active: tuple[bool, ...]
    track_ids: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Alert:
    """Ground alert network report at episode start (§3.3.3): true position and velocity."""

    track_id: str
    t_s: float
    xy: np.ndarray
    v_xy: np.ndarray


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
    info : "full" | "partial" | None — None = the scenario's default (table above).
    action_space : "grid" (default) | "continuous".
    directions : 8 (default) or 4 compass directions for grid moves.
    n_targets : targets per episode (None = scenario default).
    alerts : bool | None — expose :meth:`alerts` (None = scenario default: city-partial and
        replayed tracks on, as §3.3.3).
    config, source : give both to bypass scenario resolution (tests, custom worlds).
    **overrides : MissionConfig fields (e.g. ``r_obs_m=300``, ``max_steps=40``).

    Step order: the helicopter moves (deterministically), the targets advance one ``dt_s``,
    then the camera observes and the reward model scores the new state.
    """

    def __init__(self, scenario: str | Any = "blocks", seed: int = 0, *,
                 info: str | None = None, action_space: str = "grid", directions: int = 8,
                 n_targets: int | None = None, alerts: bool | None = None,
                 config: MissionConfig | None = None, source: Any = None,
                 **overrides: Any) -> None:
        if action_space not in ("grid", "continuous"):
            raise ValueError("action_space must be 'grid' or 'continuous'")
        if config is not None and source is not None:
            self.config = replace(config, **overrides) if overrides else config
            self.source = source
        else:
            self.config, self.source = load_mission(scenario, seed, info, n_targets,
                                                    **overrides)
        if alerts is not None:
            self.config = replace(self.config, alert_network=bool(alerts))
        self.seed = int(seed)
        self.action_space = action_space
        self.reward_model = self.config.reward
        self.camera = Camera(self.config.r_obs_m)
        self._moves = grid_actions(directions)
        self._actions_cache: dict[tuple[int, int], list[GridAction]] = {}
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
        self.cell = cfg.cell_of(cfg.agent_start)
        self.heli_xy = cfg.cell_centre(self.cell)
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
        expanding a search tree with :meth:`next_heli_xy`."""
        cell = self.config.cell_of(heli_xy)
        acts = self._actions_cache.get(cell)
        if acts is None:
            nx, ny = self.config.grid_shape
            i, j = cell
            acts = [a for a in self._moves if 0 <= i + a.di < nx and 0 <= j + a.dj < ny]
            self._actions_cache[cell] = acts
        if self.action_space == "grid":
            return list(acts)
        c = self.config.cell_m
        x, y = float(heli_xy[0]), float(heli_xy[1])
        return [PositionTarget(x + a.di * c, y + a.dj * c) for a in acts]

    def next_heli_xy(self, heli_xy: np.ndarray, action: Any) -> tuple[np.ndarray, int]:
        """Deterministic agent transition (§3.2.1): next position and cells moved.

        Grid: cell centre + (di, dj)·cell (clipped to the grid). Continuous: at most
        ``speed_limit·dt`` towards the target; cells moved = round(distance / cell)."""
        cfg = self.config
        if isinstance(action, GridAction):
            nx, ny = cfg.grid_shape
            i, j = cfg.cell_of(heli_xy)
            ni = min(max(i + action.di, 0), nx - 1)
            nj = min(max(j + action.dj, 0), ny - 1)
            c = cfg.cell_m
            nxt = np.array([cfg.bounds[0] + (ni + 0.5) * c, cfg.bounds[1] + (nj + 0.5) * c])
            return nxt, max(abs(ni - i), abs(nj - j))
        if isinstance(action, PositionTarget):
            tgt = np.array([action.x, action.y], dtype=float)
        else:
            tgt = np.asarray(action, dtype=float).reshape(2)
        b = cfg.bounds
        tgt = np.array([min(max(tgt[0], b[0]), b[2]), min(max(tgt[1], b[1]), b[3])])
        d = tgt - heli_xy
        dist = math.hypot(d[0], d[1])
        reach = cfg.speed_limit_ms * cfg.dt_s
        nxt = tgt if dist <= reach else heli_xy + d * (reach / dist)
        moved = math.hypot(*(nxt - heli_xy))
        return nxt, min(2, int(round(moved / cfg.cell_m)))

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
        if self.action_space == "grid" and not isinstance(action, GridAction):
            raise TypeError(f"grid action space needs a GridAction, got {action!r}")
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

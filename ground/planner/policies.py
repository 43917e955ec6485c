"""Mission planners: belief tracking + forward search, one code path for every transport.

A :class:`SearchPlanner` owns the per-target beliefs (:mod:`ground.belief`), a predictor
(the motion model) and a :class:`~ground.planner.search.ForwardSearch`. Per decision it
forecasts every target's belief ``max_depth`` steps ahead once (the cache: this forecast does
not depend on the helicopter's action), builds a :class:`PlanningProblem` and searches.
The lockstep runner and the MAVLink runner both call :meth:`begin_episode`,
:meth:`observe`, :meth:`decide`, :meth:`end_episode`.

Planners compared in the thesis (§3.2.3, §3.3.3), built by :func:`make_planner`:

* ``dpgp`` — DPGP motion model (:class:`~ground.belief.predictor.DPGPPredictor`) with the
  ``mission`` preset (:data:`MISSION_DPGP_PRESET`), learned online; gaps filled by
  Algorithm 2 (:func:`ground.motion.partial.add_partial`).
* ``markov`` — the Markov model with a position cell equal to the interception region and
  two velocity bins per axis, self-transition prior (§3.3.3).
* ``pursuit`` — "goes to the target's last observed location but uses forward search"
  (§3.3.3): stationary predictor, no negative information (the belief stays at the last
  sighting).
* ``naive`` — naive pursuit for the full-information case (§3.2.3): no search; each step the
  move that brings the helicopter closest to the nearest target not yet intercepted.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ground.belief.estimator import BeliefConfig, BeliefTracker
from ground.belief.predictor import (
    BeliefPredictor,
    DPGPPredictor,
    ModelPredictor,
    StationaryPredictor,
    dpgp_add_partial,
    psd2,
)
from ground.planner.problem import PlanningProblem, RewardSpec
from ground.planner.search import ForwardSearch, SearchParams

PLANNERS = ("dpgp", "markov", "pursuit", "naive")


@dataclass(frozen=True)
class MissionGeometry:
    """What the planner knows of the mission (from the world's MissionConfig).

    dt_s : step length; reward : RewardSpec; bounds : helicopter region (cell centres);
    full_information : camera sees everything (§3.2); prior_xy / prior_std : belief of a
    target that is neither alerted nor seen at the start.
    """

    dt_s: float
    reward: RewardSpec
    bounds: tuple[float, float, float, float] | None
    full_information: bool
    prior_xy: tuple[float, float]
    prior_std: float


def reward_spec_from_model(rm: Any, cell_m: float, origin: tuple[float, float]) -> RewardSpec:
    """Translate the world's reward model (``firmware_sim.world.mission_env``) exactly."""
    if hasattr(rm, "r_int_m"):
        return RewardSpec(kind="intercept", r_obs=float(rm.r_obs_m), r_int=float(rm.r_int_m),
                          step_penalty=float(rm.step_penalty),
                          intercept_bonus=float(rm.intercept_bonus),
                          track_bonus=float(rm.track_bonus), penalise_intercept_step=False)
    if hasattr(rm, "share_bonus"):
        return RewardSpec(kind="cell", cell_bonus=float(rm.share_bonus), cell_m=float(rm.cell_m),
                          grid_origin=tuple(float(v) for v in rm.origin), r_obs=np.inf,
                          r_int=float(rm.cell_m) / 2)
    raise ValueError(f"unknown reward model {type(rm).__name__}")


def geometry_from_config(cfg: Any) -> MissionGeometry:
    """:class:`MissionGeometry` of a world ``MissionConfig``."""
    x0, y0, x1, y1 = cfg.bounds
    c = cfg.cell_m
    return MissionGeometry(
        dt_s=float(cfg.dt_s),
        reward=reward_spec_from_model(cfg.reward, c, (x0, y0)),
        bounds=(x0 + c / 2, y0 + c / 2, x1 - c / 2, y1 - c / 2),
        full_information=cfg.info == "full",
        prior_xy=(0.5 * (x0 + x1), 0.5 * (y0 + y1)),
        prior_std=0.5 * max(x1 - x0, y1 - y0))


class SearchPlanner:
    """Beliefs + predictor + forward search (module docstring).

    Parameters
    ----------
    name : label for results; predictor : a :class:`BeliefPredictor`;
    search : the :class:`ForwardSearch`; geometry : :class:`MissionGeometry`;
    negative_information : apply the "unseen" update in the beliefs and in the search.
    seed : seeds the belief integration points.
    """

    def __init__(self, name: str, predictor: BeliefPredictor, search: ForwardSearch,
                 geometry: MissionGeometry, negative_information: bool = True,
                 seed: int = 0) -> None:
        self.name = name
        self.predictor = predictor
        self.search = search
        self.geometry = geometry
        self.negative_information = negative_information
        r_obs = geometry.reward.r_obs if np.isfinite(geometry.reward.r_obs) else 1e12
        self.tracker = BeliefTracker(BeliefConfig(
            r_obs=r_obs, negative_information=negative_information and not
            geometry.full_information, seed=seed))
        self.decision_ms: list[float] = []
        self.last_forecast: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.active: dict[str, bool] = {}

    # -- episode ------------------------------------------------------------------------------
    def begin_episode(self, t: float, heli_xy: np.ndarray, track_ids: list[str],
                      seen: dict[str, np.ndarray], alerts: dict[str, tuple] | None = None
                      ) -> None:
        """Beliefs from alerts (§3.3.3), else first sighting, else the region prior."""
        g = self.geometry
        init: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
        for tid in track_ids:
            if alerts and tid in alerts:
                init[tid] = alerts[tid]
            elif tid in seen:
                init[tid] = (np.asarray(seen[tid], float), None)
            else:
                init[tid] = (np.asarray(g.prior_xy, float), None)
        self.tracker.reset(t, init)
        for tid, b in self.tracker.beliefs.items():
            if not (alerts and tid in alerts) and tid not in seen:
                b.kf.P = g.prior_std**2 * np.eye(2)
            if tid in seen:
                b._log(t, np.asarray(seen[tid], float), True, heli_xy)
            else:
                b._log(t, b.mean, False, heli_xy)
        self.active = dict.fromkeys(track_ids, True)

    def observe(self, t: float, heli_xy: np.ndarray, seen: dict[str, np.ndarray],
                intercepted: set[str], active: dict[str, bool] | None = None) -> None:
        """One step of the estimator: predict, then seen / unseen updates."""
        self.tracker.step(self.predictor, t, heli_xy, seen, intercepted)
        if active is not None:
            self.active.update(active)

    def end_episode(self) -> None:
        """Online learning (§3.3.3): observed parts of the tracks (gaps via Algorithm 2)."""
        r_obs = self.geometry.reward.r_obs
        for tid, b in self.tracker.beliefs.items():
            tr = b.log.trajectory(tid)
            if int(tr.observed.sum()) < 2:
                continue
            if isinstance(self.predictor, DPGPPredictor):
                self.predictor.learn(tr, np.array(b.log.observer_xy), r_obs)
            else:
                self.predictor.learn(tr)

    # -- decisions ----------------------------------------------------------------------------
    def problem(self, heli_xy: np.ndarray, actions: np.ndarray, action_costs: np.ndarray
                ) -> PlanningProblem:
        """The decision's :class:`PlanningProblem` with the cached per-target forecasts."""
        g = self.geometry
        D = self.search.max_depth
        ids = list(self.tracker.beliefs)
        T = len(ids)
        means = np.zeros((T, 2))
        covs = np.zeros((T, 2, 2))
        q = np.zeros(T)
        dm = np.zeros((D, T, 2))
        dP = np.zeros((D, T, 2, 2))
        self.last_forecast = {}
        for i, tid in enumerate(ids):
            b = self.tracker.beliefs[tid]
            means[i], covs[i] = b.mean, b.cov
            act = self.active.get(tid, True)
            q[i] = 0.0 if (b.intercepted or not act) else 1.0
            if not act:
                covs[i] = 1e-6 * np.eye(2)
                means[i] = np.array([1e12, 1e12])  # out of every disc: contributes nothing
                continue
            fm, fc = self.predictor.open_loop(b.history(), b.mean, b.cov, g.dt_s, D, t_now=b.t)
            self.last_forecast[tid] = (fm, fc)
            prev_m = np.vstack([b.mean[None], fm[:-1]])
            prev_c = np.concatenate([b.cov[None], fc[:-1]])
            dm[:, i] = fm - prev_m
            dP[:, i] = psd2(fc - prev_c)
        return PlanningProblem(heli=heli_xy, actions=actions, means=means, covs=covs, q=q,
                               dm=dm, dP=dP, reward=g.reward, action_costs=action_costs,
                               full_information=g.full_information,
                               negative_information=self.negative_information,
                               bounds=g.bounds)

    def decide(self, heli_xy: np.ndarray, actions: np.ndarray, action_costs: np.ndarray) -> int:
        """Index of the chosen action among ``actions`` (A, 2) displacements."""
        t0 = time.perf_counter()
        pb = self.problem(heli_xy, actions, action_costs)
        budget = self.search.budget_ms
        if budget is not None:  # the forecasts spent part of the decision's budget
            spent = (time.perf_counter() - t0) * 1e3
            self.search.budget_ms = max(0.2 * budget, budget - spent)
        try:
            res = self.search.plan(pb)
        finally:
            self.search.budget_ms = budget
        self.decision_ms.append((time.perf_counter() - t0) * 1e3)
        return res.action

    @property
    def n_patterns(self) -> int | None:
        m = getattr(self.predictor, "model", None)
        n = getattr(m, "n_patterns_", None)
        return None if n is None else int(n)


class NaivePursuit(SearchPlanner):
    """Naive pursuit (§3.2.3): move to the nearest un-intercepted target's last position."""

    def decide(self, heli_xy: np.ndarray, actions: np.ndarray, action_costs: np.ndarray) -> int:
        t0 = time.perf_counter()
        nxt = np.asarray(heli_xy, float) + actions
        if self.geometry.bounds is not None:
            x0, y0, x1, y1 = self.geometry.bounds
            nxt = np.column_stack([np.clip(nxt[:, 0], x0, x1), np.clip(nxt[:, 1], y0, y1)])
        pts = [b.mean for tid, b in self.tracker.beliefs.items()
               if not b.intercepted and self.active.get(tid, True)]
        if not pts:  # everything intercepted: follow the closest target to keep it in view
            pts = [b.mean for tid, b in self.tracker.beliefs.items() if self.active.get(tid, True)]
        if not pts:
            a = int(np.argmax(action_costs))
        else:
            P = np.array(pts)
            d0 = np.linalg.norm(P - heli_xy, axis=1)
            goal = P[int(np.argmin(d0))]
            d = np.linalg.norm(nxt - goal, axis=1)
            a = int(np.lexsort((-action_costs, np.round(d, 6)))[0])
        self.decision_ms.append((time.perf_counter() - t0) * 1e3)
        return a


#: the DPGP preset missions fly with (:data:`ground.motion.dpgp.PRESETS`); the mission results
#: JSON records it (``dpgp_preset``)
MISSION_DPGP_PRESET = "mission"


@dataclass(frozen=True)
class PredictorOptions:
    """How :func:`make_planner` builds its motion model.

    ``markov_cell_m`` / ``markov_velocity_bins``: the Markov model's position cell
    (default: the interception radius) and velocity bins per axis (default 2, §3.3.3; the
    §3.2.3 comparison used several resolutions). ``dpgp_params``: DPGP settings over the
    :data:`MISSION_DPGP_PRESET` preset, by their dotted names (e.g.
    ``{"kernel.track_effect": 0.0}`` for the thesis's kernel;
    :func:`ground.motion.dpgp_options.parse_dpgp_options` reads them from ``--dpgp``).
    ``complete_tails``: Algorithm 2 also completes the unobserved head and tail of every
    partial track (:func:`ground.motion.partial.add_partial`).
    """

    markov_cell_m: float | None = None
    markov_velocity_bins: int = 2
    dpgp_params: Mapping[str, object] | None = None
    complete_tails: bool = False


def warm_up_kernels(planner: str) -> None:
    """Compile (or load from numba's disk cache) the kernels the timed decisions of
    ``planner`` use: the search's fringe level and, for DPGP, the moment-matching
    propagation. A cold compile takes seconds, which an anytime budget would absorb and a
    real-time vehicle would not wait for; later calls in the process return at once."""
    from ground.planner.fringe_kernel import warm_up as warm_fringe

    warm_fringe()
    if planner == "dpgp":
        from ground.motion.moment_matching_kernels import warm_up as warm_propagation

        warm_propagation()


def make_planner(name: str, geometry: MissionGeometry, *, depth: int = 3,
                 budget_ms: float | None = 80.0, max_branches: int = 3, seed: int = 0,
                 predictor: PredictorOptions | None = None) -> SearchPlanner:
    """Build planner ``name`` (one of :data:`PLANNERS`) for a mission.

    ``predictor``: how its motion model is built (:class:`PredictorOptions`; default
    ``PredictorOptions()``)."""
    opt = predictor if predictor is not None else PredictorOptions()
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose from {', '.join(PLANNERS)}")
    warm_up_kernels(name)   # compile before the first timed decision
    search = ForwardSearch(max_depth=depth, budget_ms=budget_ms,
                           params=SearchParams(max_branches=max_branches, seed=seed))
    q_proc = 0.5 * (geometry.reward.r_int if np.isfinite(geometry.reward.r_int) else 10.0)
    if name == "dpgp":
        from ground.motion.dpgp import DPGP
        model = DPGP.from_preset(MISSION_DPGP_PRESET, opt.dpgp_params, random_state=seed)
        learner = functools.partial(dpgp_add_partial, complete_tails=opt.complete_tails)
        pred: BeliefPredictor = DPGPPredictor(model, process_var=q_proc / geometry.dt_s,
                                              partial_learner=learner)
        return SearchPlanner(name, pred, search, geometry, True, seed)
    if name == "markov":
        from ground.motion.baselines import MarkovModel

        cell = opt.markov_cell_m or geometry.reward.r_int
        pred = ModelPredictor(MarkovModel(cell_size=cell, n_velocity_bins=opt.markov_velocity_bins),
                              process_var=q_proc / geometry.dt_s)
        return SearchPlanner(name, pred, search, geometry, True, seed)
    q_pursuit = (geometry.reward.r_int if np.isfinite(geometry.reward.r_int) else 10.0)
    pred = StationaryPredictor(process_var=q_pursuit**2 / geometry.dt_s / 4)
    cls = NaivePursuit if name == "naive" else SearchPlanner
    return cls(name, pred, search, geometry, False, seed)

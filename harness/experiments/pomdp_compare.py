"""kestrel's forward search against pomdp_py's POUCT and POMCP on the same missions.

Every solver flies the same lockstep episodes (:class:`MissionEnv`, world seed ``seed + r`` for
run ``r``) with the same :class:`~ground.planner.policies.SearchPlanner` around it: the same
belief tracker (filterpy Kalman filters with negative information, §3.3.2), the same motion
model forecasts (a Markov or DPGP model fitted once per run on ``n_train`` tracks of the
scenario and then frozen, so that no solver's episodes change another's model) and the same
rewards; only ``planner.search`` differs:

* ``kestrel`` — :class:`~ground.planner.search.ForwardSearch` (anytime, ``depth`` levels,
  ``max_branches`` = 3 outcomes per AND node);
* ``kestrel-all`` — the same with the all-outcomes fringe
  (``SearchParams(fringe_outcomes="all")``, an approximation with a per-decision bound);
* ``pouct`` / ``pomcp`` — :class:`~ground.planner.pomdp_py_search.PomdpPySearch`;
* ``<solver>@sims`` — pomdp_py with no time limit and as many simulations per decision as
  the unbudgeted kestrel search of the same decision evaluates (node, action) pairs.

Solvers take turns episode by episode (interleaved), so machine load falls on all of them
alike; latency ratios are of the same run. Choices the thesis leaves open (it compares no
solvers) are the arguments of :class:`CompareSettings`, recorded in the results JSON.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from firmware_sim.world.mission_env import MissionEnv
from firmware_sim.world.scenarios import get_scenario
from ground.missions.runner import fly_episode
from ground.planner.policies import SearchPlanner, geometry_from_config, make_planner
from ground.planner.pomdp_py_search import PomdpPySearch
from ground.planner.search import ForwardSearch, SearchParams, SearchResult


@dataclass(frozen=True)
class CompareSettings:
    """One comparison: scenario, solvers, budgets (ms per decision; None = equal sims)."""

    scenario: str = "blocks"
    solvers: tuple[str, ...] = ("kestrel", "pouct", "pomcp")
    budgets_ms: tuple[float | None, ...] = (10.0, 30.0, 100.0)
    runs: int = 5
    episodes: int = 1
    max_steps: int | None = None
    depth: int = 3
    max_branches: int = 3
    predictor: str = "markov"
    n_train: int = 30
    seed: int = 11
    extra: dict = field(default_factory=dict)


#: kestrel's solvers and the fringe expectation each uses (``SearchParams.fringe_outcomes``)
KESTREL = {"kestrel": "kept", "kestrel-all": "all"}


class FrozenPlanner(SearchPlanner):
    """A planner whose motion model does not learn from its episodes (shared, fitted once)."""

    def end_episode(self) -> None:
        """No online learning: every solver plans with the same fitted model."""


class Recorded:
    """A search wrapper that records (search ms, nodes or simulations, depth) per decision."""

    def __init__(self, inner: Any) -> None:
        object.__setattr__(self, "inner", inner)
        object.__setattr__(self, "stats", [])

    def __getattr__(self, key: str) -> Any:
        return getattr(self.inner, key)

    def __setattr__(self, key: str, value: Any) -> None:
        setattr(self.inner, key, value)

    def plan(self, problem: Any) -> SearchResult:
        t0 = time.perf_counter()
        r = self.inner.plan(problem)
        self.stats.append(((time.perf_counter() - t0) * 1e3, r.nodes, r.depth))
        return r


class EqualSims:
    """pomdp_py with the simulation count of kestrel's unbudgeted search of the decision:
    one simulation per (belief node, action) pair kestrel evaluates."""

    def __init__(self, solver: str, depth: int, max_branches: int, seed: int) -> None:
        self.max_depth = depth
        self.budget_ms: float | None = None
        self.ref = ForwardSearch(max_depth=depth, budget_ms=None,
                                 params=SearchParams(max_branches=max_branches, seed=seed))
        self.pp = PomdpPySearch(solver, max_depth=depth, budget_ms=None, num_sims=1, seed=seed)

    def plan(self, problem: Any) -> SearchResult:
        ref = self.ref.plan(problem)
        self.pp.num_sims = max(1, ref.nodes * len(problem.actions))
        return self.pp.plan(problem)


def _search(name: str, s: CompareSettings, budget: float | None, seed: int) -> Any:
    base = name.split("@")[0]
    if name.endswith("@sims"):
        return EqualSims(base, s.depth, s.max_branches, seed)
    if base in KESTREL:
        return ForwardSearch(max_depth=s.depth, budget_ms=budget,
                             params=SearchParams(max_branches=s.max_branches, seed=seed,
                                                 fringe_outcomes=KESTREL[base]))
    return PomdpPySearch(base, max_depth=s.depth, budget_ms=budget, seed=seed)


def _unbudgeted(name: str) -> bool:
    """Solvers that run with no time limit: kestrel's complete searches, pomdp_py at
    kestrel's simulation count."""
    return name in KESTREL or name.endswith("@sims")


def _fitted_predictor(s: CompareSettings, env: MissionEnv, seed: int) -> Any:
    """The run's motion model, fitted on ``n_train`` scenario tracks (then frozen)."""
    geo = geometry_from_config(env.config)
    pl = make_planner(s.predictor, geo, depth=s.depth, seed=seed)
    tracks, _ = get_scenario(s.scenario).generate(s.n_train, seed=seed + 1000)
    pl.predictor.model.fit(tracks)
    pl.predictor.n_learned_ = len(tracks)
    return pl.predictor


def _env(s: CompareSettings, seed: int) -> MissionEnv:
    kw = {} if s.max_steps is None else {"max_steps": s.max_steps}
    return MissionEnv(s.scenario, seed=seed, **kw)


def run_compare(s: CompareSettings, log: Any = None) -> dict:
    """Runs × budgets × episodes × solvers (interleaved); per-episode rows."""
    rows = []
    budgets: list[float | None] = list(s.budgets_ms)
    if any(n.endswith("@sims") for n in s.solvers) and None not in budgets:
        budgets.append(None)
    for r in range(s.runs):
        seed = s.seed + r
        env0 = _env(s, seed)
        pred = _fitted_predictor(s, env0, seed)
        geo = geometry_from_config(env0.config)
        for b in budgets:
            for e in range(s.episodes):
                order = list(s.solvers[e % len(s.solvers):] + s.solvers[:e % len(s.solvers)])
                for name in order:
                    if (b is None and not _unbudgeted(name)) or (b is not None
                                                                 and name.endswith("@sims")):
                        continue
                    search = Recorded(_search(name, s, b, seed))
                    pl = FrozenPlanner(name, pred, search, geo, True, seed)
                    res = fly_episode(_env(s, seed), pl, e)
                    st = np.array(search.stats).reshape(-1, 3)
                    rows.append({"run": r, "budget_ms": b, "episode": e, "solver": name,
                                 "reward": res.total, "steps": res.steps,
                                 "decision_ms": list(res.decision_ms),
                                 "search_ms": st[:, 0].tolist(), "nodes": st[:, 1].tolist(),
                                 "depth": st[:, 2].tolist()})
                    if log is not None:
                        log(f"run {r} budget {b} ep {e} {name:12s} reward {res.total:8.1f} "
                            f"decision p50 {np.median(res.decision_ms):6.1f} ms")
    # the forward search's own choices (fringe values, stay steps, integration points)
    kestrel = asdict(SearchParams(max_branches=s.max_branches, seed=s.seed))
    kestrel["fringe_outcomes"] = {n: KESTREL[n] for n in s.solvers if n in KESTREL}
    return {"settings": asdict(s), "kestrel_search": kestrel, "rows": rows}


def ci95(x: np.ndarray) -> float:
    """Half-width of the Student-t 95 % confidence interval of the mean of ``x``."""
    x = np.asarray(x, float)
    if len(x) < 2:
        return float("nan")
    return float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x)))


def summarise(result: dict) -> list[dict]:
    """Per (budget, solver): reward mean ± 95 % CI over runs (each run's mean episode
    reward), decision and search latency p50 / p95, nodes or simulations per decision."""
    rows = result["rows"]
    keys = sorted({(str(r["budget_ms"]), r["solver"]) for r in rows},
                  key=lambda k: (k[0] == "None", float(k[0]) if k[0] != "None" else 0.0, k[1]))
    out = []
    for bk, solver in keys:
        sel = [r for r in rows if str(r["budget_ms"]) == bk and r["solver"] == solver]
        runs = sorted({r["run"] for r in sel})
        per_run = np.array([np.mean([r["reward"] for r in sel if r["run"] == k]) for k in runs])
        dec = np.concatenate([r["decision_ms"] for r in sel])
        srch = np.concatenate([r["search_ms"] for r in sel])
        nodes = np.concatenate([r["nodes"] for r in sel])
        depth = np.concatenate([r["depth"] for r in sel])
        out.append({"budget_ms": bk, "solver": solver, "reward": float(per_run.mean()),
                    "ci95": ci95(per_run), "runs": len(runs), "episodes": len(sel),
                    "decision_p50": float(np.percentile(dec, 50)),
                    "decision_p95": float(np.percentile(dec, 95)),
                    "search_p50": float(np.percentile(srch, 50)),
                    "search_p95": float(np.percentile(srch, 95)),
                    "nodes_p50": float(np.median(nodes)), "depth_mean": float(depth.mean())})
    return out

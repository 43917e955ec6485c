"""The generative model the pomdp_py solvers plan with is the forward search's model; the
POUCT / POMCP wrapper runs one decision; without pomdp_py it fails naming the extra."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from ground.planner import pomdp_py_search
from ground.planner.generative import InterceptionModel
from ground.planner.problem import PlanningProblem, RewardSpec
from ground.planner.search import ForwardSearch, SearchParams
from ground.planner.search_arrays import unique_rows
from kestrel.cli import InputError

HAS_POMDP_PY = importlib.util.find_spec("pomdp_py") is not None
ACTIONS5 = np.array([[0, 0], [50, 0], [-50, 0], [0, 50], [0, -50]], float)


def problem(spec: RewardSpec | None = None, q: tuple = (1.0, 1.0)) -> PlanningProblem:
    rng = np.random.default_rng(4)
    D, T = 3, 2
    return PlanningProblem(
        heli=[0.0, 0.0], actions=ACTIONS5, means=np.array([[60.0, 10.0], [-40.0, 70.0]]),
        covs=np.array([np.eye(2) * 900.0, np.eye(2) * 2500.0]), q=np.array(q),
        dm=rng.normal(0, 15, (D, T, 2)), dP=np.tile(np.diag([80.0, 40.0]), (D, T, 1, 1)),
        reward=spec or RewardSpec(r_obs=80.0, r_int=30.0, penalise_intercept_step=False),
        action_costs=np.array([0.0, -1, -1, -1, -1]))


@pytest.mark.parametrize("spec", [
    RewardSpec(r_obs=80.0, r_int=30.0, penalise_intercept_step=False),
    RewardSpec(r_obs=80.0, r_int=30.0, penalise_intercept_step=True,
               track_only_after_intercept=True),
    RewardSpec(kind="cell", cell_m=50.0, cell_bonus=10.0, grid_origin=(-25.0, -25.0),
               r_obs=np.inf, r_int=25.0)])
def test_sampled_reward_has_the_search_reward_as_its_mean(spec):
    """Mean of the sampled one-step reward from the root belief = the forward search's
    expected reward R(b, a) (within 4 standard errors), for every action."""
    pb = problem(spec, q=(1.0, 0.0))
    g = InterceptionModel(pb, seed=1)
    roots = g.sample_root(6000)
    fs = ForwardSearch(max_depth=1, budget_ms=None, params=SearchParams(n_points=4096))
    R = fs._branch(pb, 0, pb.heli[None], pb.means[None], pb.covs[None], pb.q[None],
                   need_cov=False)["R"][0]
    for a in range(len(pb.actions)):
        r = np.array([g.step(s, a)[2] for s in roots])
        se = r.std() / np.sqrt(len(r)) + 1e-9
        assert abs(r.mean() - R[a]) < 4 * se + 0.02 * abs(R[a]) + 1e-6, (a, r.mean(), R[a])


def test_states_move_by_the_forecast_increments():
    """After d steps a root state's targets have mean m + Σ dm and covariance P + Σ dP (the
    search's propagated belief); the helicopter moves deterministically; seen = in the disc."""
    pb = problem()
    g = InterceptionModel(pb, seed=2)
    states = g.sample_root(8000)
    for _ in range(3):
        out = [g.step(s, 1) for s in states]
        states = [o[0] for o in out]
    x = np.array([s.targets for s in states])            # (n, T, 2)
    assert np.allclose(x.mean(0), pb.means + pb.dm.sum(0), atol=3.0)
    for t in range(2):
        want = pb.covs[t] + pb.dP[:, t].sum(0)
        assert np.allclose(np.cov(x[:, t].T), want, rtol=0.08, atol=0.03 * np.trace(want))
    assert all(s.heli == (150.0, 0.0) and s.d == 3 for s in states[:5])
    for s, o, _ in out[:200]:
        d = np.linalg.norm(np.array(s.targets) - np.array(s.heli), axis=1)
        assert o == tuple(bool(v) for v in d <= 80.0)
    # an intercepted target stays intercepted and earns no step penalty
    caught = np.array([s.caught for s in states])
    assert caught.any() and len(unique_rows(caught.astype(float))[0]) <= 4


def test_without_pomdp_py_the_solver_names_the_extra(monkeypatch):
    monkeypatch.setattr(pomdp_py_search, "pomdp_py", None)
    with pytest.raises(InputError, match="'pomdp' extra"):
        pomdp_py_search.PomdpPySearch("pouct")


@pytest.mark.skipif(not HAS_POMDP_PY, reason="pomdp_py (the 'pomdp' extra) is not installed")
@pytest.mark.parametrize("solver", ["pouct", "pomcp"])
def test_pomdp_py_solvers_run_one_decision(solver):
    """A target 50 m east, still: both solvers move east (the forward search does too)."""
    pb = PlanningProblem(
        heli=[0.0, 0.0], actions=ACTIONS5, means=np.array([[50.0, 0.0]]),
        covs=np.eye(2)[None] * 25.0, q=np.ones(1), dm=np.zeros((2, 1, 2)),
        dP=np.tile(np.eye(2), (2, 1, 1, 1)),
        reward=RewardSpec(r_obs=80.0, r_int=20.0, penalise_intercept_step=False))
    s = pomdp_py_search.PomdpPySearch(solver, max_depth=2, budget_ms=None, num_sims=400, seed=3)
    res = s.plan(pb)
    assert res.action == 1 == ForwardSearch(max_depth=2, budget_ms=None).plan(pb).action
    assert res.nodes == 400 and np.isfinite(res.q_values[1])
    with pytest.raises(ValueError):
        pomdp_py_search.PomdpPySearch("despot")

"""Forward search: against brute-force expectimax and a hand-solved problem; rewards; anytime."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ground.planner.policies import reward_spec_from_model
from ground.planner.problem import PlanningProblem, RewardSpec
from ground.planner.reference import expectimax_reference
from ground.planner.search import (
    ForwardSearch,
    SearchParams,
    outcome_probs,
    outcome_table,
    step_reward,
)
from kestrel.mission.rewards import GridShareReward, InterceptTrackReward

ACTIONS5 = np.array([[0, 0], [50, 0], [-50, 0], [0, 50], [0, -50]], float)


def tiny_problem(T: int = 2, D: int = 3, seed: int = 0, full: bool = False, *,
                 spread: float = 120.0, var: tuple[float, float] = (200.0, 3000.0),
                 drift: tuple[float, float] = (20.0, 50.0),
                 action_costs: np.ndarray | None = None) -> PlanningProblem:
    """Random beliefs within ``spread`` m of the helicopter, variances in ``var``, forecast
    steps of sd ``drift[0]`` m and variance ``drift[1]`` m² per step."""
    rng = np.random.default_rng(seed)
    extra = {} if action_costs is None else {"action_costs": action_costs}
    return PlanningProblem(
        heli=[0.0, 0.0], actions=ACTIONS5, means=rng.uniform(-spread, spread, (T, 2)),
        covs=np.array([np.eye(2) * s for s in rng.uniform(*var, T)]), q=np.ones(T),
        dm=rng.normal(0, drift[0], (D, T, 2)), dP=np.tile(np.eye(2) * drift[1], (D, T, 1, 1)),
        reward=RewardSpec(r_obs=80.0, r_int=30.0, penalise_intercept_step=False),
        full_information=full, **extra)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("depth", [1, 2, 3])
def test_vectorised_search_equals_brute_force_expectimax(seed, depth):
    pb = tiny_problem(seed=seed)
    fs = ForwardSearch(max_depth=depth, budget_ms=None,
                       params=SearchParams(max_branches=4, n_points=32))
    res = fs.plan(pb)
    ref = expectimax_reference(pb, depth, SearchParams(max_branches=4, n_points=32))
    assert res.depth == depth
    assert np.allclose(res.q_values, ref, atol=1e-8)
    assert res.action == int(np.argmax(ref))


def test_limited_branching_matches_reference_too():
    pb = tiny_problem(T=3, D=2, seed=5)
    res = ForwardSearch(max_depth=2, budget_ms=None, params=SearchParams(max_branches=2)).plan(pb)
    ref = expectimax_reference(pb, 2, SearchParams(max_branches=2))
    assert np.allclose(res.q_values, ref, atol=1e-8)


def test_full_information_and_uncached_reference_agree():
    pb = tiny_problem(T=2, D=2, seed=3, full=True)
    res = ForwardSearch(max_depth=2, budget_ms=None).plan(pb)

    def recompute(d, t, mean, cov):  # the "no caching" path: same numbers recomputed
        return pb.dm[d, t], pb.dP[d, t]

    ref = expectimax_reference(pb, 2, increments=recompute)
    assert np.allclose(res.q_values, ref, atol=1e-8)


def test_hand_solved_interception():
    """A stationary, perfectly known target 100 m east, moves of 50 m, r_int 10 m:
    east twice intercepts on step 2. With γ = 1, no heuristic, depth 2:
    Q(east) = −10 (step 1, not yet) + 100 (intercept) + track bonuses (r_obs = 10: 0, 1)."""
    pb = PlanningProblem(
        heli=[0.0, 0.0], actions=ACTIONS5, means=[[100.0, 0.0]], covs=[1e-6 * np.eye(2)],
        q=[1.0], dm=np.zeros((2, 1, 2)), dP=np.zeros((2, 1, 2, 2)),
        reward=RewardSpec(r_obs=10.0, r_int=10.0, penalise_intercept_step=False))
    res = ForwardSearch(max_depth=2, budget_ms=None,
                        params=SearchParams(gamma=1.0, heuristic_weight=0.0)).plan(pb)
    assert res.action == 1
    assert res.q_values[1] == pytest.approx(-10.0 + 100.0 + 1.0)
    # every other first move cannot intercept within two steps: −10 −10
    assert np.allclose(np.delete(res.q_values, 1), -20.0)


def test_observation_branch_probabilities_are_products():
    table = outcome_table(2, False)
    p = outcome_probs(np.array([0.3, 0.6]), table, False)
    expect = {(True, True): 0.18, (True, False): 0.12, (False, True): 0.42,
              (False, False): 0.28}
    for row, pr in zip(table, p, strict=True):
        assert pr == pytest.approx(expect[tuple(bool(v) for v in row)])
    assert p.sum() == pytest.approx(1.0)


def test_expected_reward_is_the_worlds_reward_for_known_states():
    """On (nearly) deterministic beliefs the planner's expected reward equals the world's
    reward model exactly (CORRIDOR/BLOCKS and city)."""
    rng = np.random.default_rng(0)
    rm = InterceptTrackReward(r_int_m=50.0, r_obs_m=250.0)
    spec = reward_spec_from_model(rm, 50.0, (0.0, 0.0))
    for _ in range(50):
        h = rng.uniform(0, 500, 2)
        xy = h + rng.normal(0, 150, (3, 2))
        was = rng.random(3) < 0.3
        r_world, _ = rm.evaluate(h, xy, was, np.ones(3, bool), 1)
        d = np.linalg.norm(xy - h, axis=1)
        r = step_reward(spec, h, xy, np.tile(1e-9 * np.eye(2), (3, 1, 1)), (~was).astype(float),
                        (d <= 250.0).astype(float), (d <= 50.0).astype(float))
        assert float(r) == pytest.approx(float(r_world))
    city = GridShareReward(cell_m=254.5, origin=(0.0, 0.0))
    cs = reward_spec_from_model(city, 254.5, (0.0, 0.0))
    for _ in range(30):
        h = (rng.integers(0, 20, 2) + 0.5) * 254.5
        xy = h + rng.normal(0, 200, (1, 2))
        r_world, _ = city.evaluate(h, xy, np.zeros(1, bool), np.ones(1, bool), 0)
        r = step_reward(cs, h, xy, np.tile(1e-6 * np.eye(2), (1, 1, 1)), np.ones(1),
                        np.ones(1), np.zeros(1))
        assert float(r) == pytest.approx(float(r_world), abs=1e-6)


def test_anytime_returns_deepest_completed_depth():
    ticks = itertools.count()
    # each clock read advances 10 ms: depth 1 completes, then the budget is exhausted
    clock = lambda: next(ticks) * 0.010  # noqa: E731
    fs = ForwardSearch(max_depth=4, budget_ms=25.0, clock=clock)
    res = fs.plan(tiny_problem(D=4))
    assert 1 <= res.depth < 4
    full = ForwardSearch(max_depth=res.depth, budget_ms=None).plan(tiny_problem(D=4))
    assert res.action == full.action and np.allclose(res.q_values, full.q_values)


def test_unlimited_budget_reaches_max_depth():
    res = ForwardSearch(max_depth=3, budget_ms=None).plan(tiny_problem(D=3))
    assert res.depth == 3 and res.nodes > 1


def test_configuration_errors():
    with pytest.raises(ValueError):
        ForwardSearch(max_depth=0)
    with pytest.raises(ValueError):
        ForwardSearch(budget_ms=-1)
    with pytest.raises(ValueError):
        RewardSpec(r_obs=10.0, r_int=20.0)


@pytest.mark.parametrize("negative_information", [True, False])
def test_shared_nodes_and_fringe_shortcut_match_reference(negative_information):
    """Three targets, a helicopter in the corner of its region (two of five moves clip to
    'stay', so branches share belief nodes), depth 3, limited branching: the deduplicated
    search with the fringe shortcut equals node-by-node expectimax."""
    rng = np.random.default_rng(7)
    T, D, K = 3, 3, 2
    pb = PlanningProblem(
        heli=[0.0, 0.0], actions=ACTIONS5,
        means=np.array([[60.0, 40.0], [400.0, 300.0], [-20.0, 90.0]]),
        covs=np.array([np.eye(2) * s for s in (900.0, 100.0, 2500.0)]), q=np.array([1, 1, 0.0]),
        dm=rng.normal(0, 15, (D, T, 2)), dP=np.tile(np.eye(2) * 80.0, (D, T, 1, 1)),
        reward=RewardSpec(r_obs=90.0, r_int=30.0, penalise_intercept_step=False),
        negative_information=negative_information, bounds=(0.0, 0.0, 500.0, 500.0))
    res = ForwardSearch(max_depth=D, budget_ms=None, params=SearchParams(max_branches=K)).plan(pb)
    ref = expectimax_reference(pb, D, SearchParams(max_branches=K))
    assert np.allclose(res.q_values, ref, atol=1e-8)
    assert res.action == int(np.argmax(ref))
    # fewer belief nodes were expanded than the tree has internal nodes
    A = len(pb.actions)
    assert res.nodes < 1 + A * K + (A * K) ** 2


def test_unique_rows_and_dense_unique_are_exact():
    from ground.planner.search_arrays import dense_unique as _dense_unique
    from ground.planner.search_arrays import unique_rows as _unique_rows

    rng = np.random.default_rng(0)
    x = rng.integers(0, 3, (500, 4)).astype(float)
    x[::5, 1] = -0.0
    first, inv = _unique_rows(x)
    assert len(first) == len(np.unique(x, axis=0))
    assert np.array_equal(x[first][inv], x)
    y = x.copy()
    y[3, 2] += 1e-12                       # differs in the last bits: a distinct row
    assert len(_unique_rows(y)[0]) == len(np.unique(y, axis=0))
    code = rng.integers(0, 300, 1000)
    pc, pinv = _dense_unique(code, 300)
    ref_pc, ref_inv = np.unique(code, return_inverse=True)
    assert np.array_equal(pc, ref_pc) and np.array_equal(pinv, ref_inv)


def test_city_cell_reward_depth3_matches_reference():
    """The city's cell-sharing reward (no observation branching) through the fringe path."""
    rng = np.random.default_rng(1)
    c = 254.5
    acts = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1], [2, 0]], float) * c
    pb = PlanningProblem(
        heli=[c / 2, c / 2], actions=acts, means=rng.uniform(0, 2000, (2, 2)),
        covs=np.tile(np.eye(2) * 1e4, (2, 1, 1)), q=np.ones(2),
        dm=rng.normal(0, 100, (3, 2, 2)), dP=np.tile(np.eye(2) * 500.0, (3, 2, 1, 1)),
        reward=RewardSpec(kind="cell", cell_m=c, r_obs=np.inf, r_int=c / 2),
        action_costs=np.array([0, -1, -1, -1, -1, -2.0]), bounds=(c / 2, c / 2, 19.5 * c, 19.5 * c))
    res = ForwardSearch(max_depth=3, budget_ms=None).plan(pb)
    ref = expectimax_reference(pb, 3)
    assert np.allclose(res.q_values, ref, atol=1e-8)
    assert res.action == int(np.argmax(ref))


@pytest.mark.parametrize("negative_information", [True, False])
@pytest.mark.parametrize("spec", [
    RewardSpec(r_obs=80.0, r_int=30.0, penalise_intercept_step=False),
    RewardSpec(r_obs=80.0, r_int=30.0, penalise_intercept_step=True,
               track_only_after_intercept=True)])
def test_compiled_fringe_equals_numpy_fringe(negative_information, spec):
    """The numba fringe level gives the numpy level's Q-values (three targets, one of them
    intercepted, clipped moves, depths 1-3, K = 3) and both equal node-by-node expectimax."""
    rng = np.random.default_rng(3)
    T, D = 3, 3
    pb = PlanningProblem(
        heli=[10.0, 0.0], actions=ACTIONS5, means=rng.uniform(-100, 150, (T, 2)),
        covs=np.array([np.eye(2) * s for s in (400.0, 2500.0, 9000.0)]), q=np.array([1, 0, 1.0]),
        dm=rng.normal(0, 25, (D, T, 2)), dP=np.tile(np.eye(2) * 60.0, (D, T, 1, 1)),
        reward=spec, action_costs=np.array([0.0, -1, -1, -1, -1]),
        negative_information=negative_information, bounds=(0.0, -200.0, 300.0, 200.0))
    for depth in (1, 2, 3):
        fast = ForwardSearch(max_depth=depth, budget_ms=None, params=SearchParams(max_branches=3))
        slow = ForwardSearch(max_depth=depth, budget_ms=None, params=SearchParams(max_branches=3))
        slow.compiled_fringe = False
        a, b = fast.plan(pb), slow.plan(pb)
        assert np.allclose(a.q_values, b.q_values, rtol=0, atol=1e-9)
        assert a.action == b.action and a.nodes == b.nodes
        ref = expectimax_reference(pb, depth, SearchParams(max_branches=3))
        assert np.allclose(a.q_values, ref, atol=1e-8)


def test_anytime_search_goes_deeper_when_levels_are_cheap():
    """A clock that advances 1 ms per read and a 60 ms budget: the level cost model lets
    the search reach depth 3 (a model that multiplied the next level's node count by the
    branching factor again stopped at depth 1), and the result is the depth-3 search's."""
    ticks = itertools.count()
    clock = lambda: next(ticks) * 0.001  # noqa: E731
    res = ForwardSearch(max_depth=3, budget_ms=60.0, clock=clock).plan(tiny_problem(D=3))
    assert res.depth == 3
    full = ForwardSearch(max_depth=3, budget_ms=None).plan(tiny_problem(D=3))
    assert np.allclose(res.q_values, full.q_values)


def test_level_cost_model():
    """Cost of the next level: square root of the node ratio after one level, the exponent
    fitted on the last two levels (clipped to [0.5, 1]) after that; with the same level of
    recent levels of two sizes or more, the least-squares line through them."""
    from ground.planner.search_arrays import next_level_ms

    assert next_level_ms([], 10) == 0.0
    assert next_level_ms([(1, 2.0)], 16) == pytest.approx(2.0 * 16**0.5)
    # cost grew x4 for x16 nodes: alpha = 0.5
    assert next_level_ms([(1, 1.0), (16, 4.0)], 256) == pytest.approx(4.0 * 16**0.5)
    # cost grew x16 for x4 nodes: alpha clipped to 1
    assert next_level_ms([(4, 1.0), (16, 16.0)], 64) == pytest.approx(16.0 * 4.0)
    seen = [(1, 2.0), (11, 3.0), (101, 12.0)]            # 1.9 ms + 0.1 ms per node
    assert next_level_ms([(1, 2.0)], 1000, seen) == pytest.approx(101.9)
    assert next_level_ms([(1, 2.0)], 1000, [(1, 2.0), (1, 3.0)]) == pytest.approx(
        2.0 * 1000**0.5)                                  # one node count: the ratio model


def test_anytime_search_learns_level_costs():
    """A clock that advances 5 ms per read: every level costs the same whatever its size.
    The node-ratio model alone predicts the fringe level over a 45 ms budget; the line
    through the levels searched (sizes 1 and A K) says it is cheap, and the search reaches
    depth 3 within the budget."""
    from ground.planner.search_arrays import next_level_ms

    ticks = itertools.count()
    clock = lambda: next(ticks) * 0.005  # noqa: E731
    fs = ForwardSearch(max_depth=3, budget_ms=45.0, clock=clock,
                       params=SearchParams(max_branches=3))
    res = fs.plan(tiny_problem(T=3, D=3, seed=2))
    assert res.depth == 3
    (n0, c0), (n1, c1), (n2, _) = list(fs.level_costs_)
    assert n0 < n1 < n2 and c0 == pytest.approx(c1)
    assert 35.0 + next_level_ms([(n0, c0), (n1, c1)], n2) > 45.0    # the ratio model stops


def test_city_fringe_value_is_the_value_of_staying():
    """City: the fringe value is the discounted cell reward of staying put for
    ``stay_steps`` steps. A known target standing in the helicopter's cell is worth
    10 (1 - γ^L) / (1 - γ) at the fringe; a far, still target is worth nothing, and no move
    towards it is charged for (the search stays: moves cost, nothing is in reach)."""
    from ground.planner.search import leaf_value

    c = 254.5
    acts = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1], [2, 0]], float) * c
    spec = RewardSpec(kind="cell", cell_m=c, r_obs=np.inf, r_int=c / 2)

    def city(target_cell, D=3):
        return PlanningProblem(
            heli=[c / 2, c / 2], actions=acts, means=[(np.array(target_cell) + 0.5) * c],
            covs=[np.eye(2)], q=[1.0], dm=np.zeros((D, 1, 2)), dP=np.zeros((D, 1, 2, 2)),
            reward=spec, action_costs=np.array([0, -1, -1, -1, -1, -2.0]),
            bounds=(c / 2, c / 2, 19.5 * c, 19.5 * c))

    p = SearchParams(stay_steps=7, gamma=0.9)
    pb = city((0, 0))
    v = leaf_value(pb, pb.heli, pb.means, pb.q, p, covs=pb.covs, depth=3)
    assert float(v) == pytest.approx(10.0 * (1 - 0.9**7) / (1 - 0.9))
    res = ForwardSearch(max_depth=3, budget_ms=None).plan(city((12, 12)))
    assert res.action == 0
    assert res.q_values[0] == pytest.approx(0.0, abs=1e-9)
    assert np.all(res.q_values[1:] < -0.5)


def _near_problem(T: int = 3, D: int = 2, seed: int = 4) -> PlanningProblem:
    """Targets close to the helicopter with wide beliefs: two or three of them uncertain
    after most moves, so the fringe ranks outcomes."""
    return tiny_problem(T, D, seed, spread=60.0, var=(1500.0, 4000.0), drift=(15.0, 80.0),
                        action_costs=np.array([0.0, -1, -1, -1, -1]))


@pytest.mark.parametrize("K", [2, 3, 5])
def test_compiled_fringe_ranks_outcomes_as_numpy(K):
    """Two or three uncertain targets: the compiled fringe's scalar ranking (K = 3) and its
    general ranking (other K) keep the numpy level's outcomes, ties included."""
    pb = _near_problem()
    fast = ForwardSearch(max_depth=2, budget_ms=None, params=SearchParams(max_branches=K))
    slow = ForwardSearch(max_depth=2, budget_ms=None, params=SearchParams(max_branches=K))
    slow.compiled_fringe = False
    a, b = fast.plan(pb), slow.plan(pb)
    assert np.allclose(a.q_values, b.q_values, rtol=1e-13, atol=1e-10)
    assert a.nodes == b.nodes and a.fringe_bound == 0.0


def test_all_outcomes_fringe_is_within_its_bound():
    """``fringe_outcomes="all"``: every joint outcome at the fringe, compiled and numpy and
    node by node alike; the root Q-values move from the K = 3 search's by no more than the
    bound the search reports, and the bound is not vacuous here (outcomes are dropped)."""
    pb = _near_problem()
    kept = ForwardSearch(max_depth=2, budget_ms=None, params=SearchParams(max_branches=3))
    p_all = SearchParams(max_branches=3, fringe_outcomes="all")
    fast = ForwardSearch(max_depth=2, budget_ms=None, params=p_all)
    slow = ForwardSearch(max_depth=2, budget_ms=None, params=p_all)
    slow.compiled_fringe = False
    a, b, k = fast.plan(pb), slow.plan(pb), kept.plan(pb)
    assert np.allclose(a.q_values, b.q_values, rtol=1e-13, atol=1e-10)
    assert a.fringe_bound == pytest.approx(b.fringe_bound, rel=1e-12)
    assert np.allclose(a.q_values, expectimax_reference(pb, 2, p_all), atol=1e-8)
    dq = np.abs(a.q_values - k.q_values).max()
    assert 0 < dq <= a.fringe_bound
    assert a.fringe_bound < np.ptp(k.q_values) * 10    # finite and of the Q-values' scale
    with pytest.raises(ValueError, match="fringe_outcomes"):
        ForwardSearch(params=SearchParams(fringe_outcomes="some"))


def test_compiled_sums_follow_numpy_order():
    """The disc level's compiled sums equal numpy's ``sum`` bit for bit (its eight running
    sums, combined pairwise), at the lengths the integration points take."""
    from ground.planner.disc_level import _numpy_sum

    rng = np.random.default_rng(0)
    for n in (1, 7, 8, 9, 31, 32, 33, 64, 100, 128):
        x = rng.normal(0, 1e3, n) * rng.choice([1e-8, 1.0, 1e8], n)
        assert _numpy_sum(x) == x.sum()


def test_compiled_moments_equal_numpy_moments():
    """The disc level's compiled moments are :func:`~ground.planner.search_arrays.moments`
    bit for bit, with points inside and with none (the belief itself)."""
    from ground.planner.disc_level import _moments_into
    from ground.planner.search_arrays import moments

    rng = np.random.default_rng(1)
    st = np.column_stack([np.array([0.0, 3.0, 32.0, 1.0]), rng.normal(0, 50, (4, 5))])
    mb, Pb = rng.normal(0, 100, (4, 2)), np.array([np.eye(2) * s for s in (10.0, 2.0, 5.0, 1.0)])
    mean, cov = moments(st, mb, Pb, True)
    out = np.zeros((4, 14))
    for k in range(4):
        _moments_into(st[k], mb[k], Pb[k], True, out, k, 2)
    assert np.array_equal(out[:, 2:4], mean) and np.array_equal(out[:, 4:8], cov.reshape(4, 4))

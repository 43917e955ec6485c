"""MFMC (Alg. 4): hand-checked stitching on a tiny chain, one use per transition, bounds."""

from __future__ import annotations

import numpy as np
import pytest

from ground.batch.mfmc import MFMC, Lipschitz, MFMCConfig
from ground.batch.transitions import Transitions
from kestrel.cli import InputError


def _chain() -> Transitions:
    """Right-moving chain: two copies of each step 0->1->2->3 (rewards -1 and -2), an exit
    3->4 that is terminal, and decoys with action 0 exactly at the start state."""
    s = np.array([0.0, 1.0, 2.0, 3.0, 0.1, 1.1, 2.1, 3.1, 0.0, 0.0])
    a = np.array([1, 1, 1, 1, 1, 1, 1, 1, 0, 0])
    r = np.array([-1, -1, -1, -1, -2, -2, -2, -2, -100, -100], dtype=float)
    nxt = s + 1.0
    nxt[8:] = 0.0
    term = np.array([0, 0, 0, 1, 0, 0, 0, 0, 0, 0], dtype=bool)
    return Transitions(s[:, None], a, r, nxt[:, None], term, True)


def right(states: np.ndarray) -> np.ndarray:
    return np.ones(len(states), dtype=int)


def test_stitched_episodes_on_chain_match_hand_computation():
    data = _chain()
    est = MFMC(data, n_episodes=2, horizon=4).evaluate(right, np.zeros((2, 1)))
    # Episode 1 follows the exact copies 0,1,2,3 (terminal after the 4th): -4.
    # Episode 2 finds 0.0 taken and uses 0.1 -> 1.1 -> 2.1 -> 3.1 (never terminal): -8.
    np.testing.assert_array_equal(est.rows, [[0, 1, 2, 3], [4, 5, 6, 7]])
    np.testing.assert_allclose(est.episode_returns, [-4.0, -8.0])
    assert est.value == pytest.approx(-6.0)
    np.testing.assert_array_equal(est.episode_lengths, [4, 4])
    width = 3.1 - 0.0  # the state range of the data normalises Δ
    np.testing.assert_allclose(est.distances[1], [0.1 / width, 0, 0, 0])
    np.testing.assert_allclose(est.distances[0], 0.0)


def test_terminal_transition_stops_the_episode_and_later_steps_add_nothing():
    data = _chain()
    est = MFMC(data, n_episodes=1, horizon=8).evaluate(right, np.zeros((1, 1)))
    np.testing.assert_array_equal(est.rows[0], [0, 1, 2, 3, -1, -1, -1, -1])
    assert est.value == -4.0 and est.episode_lengths[0] == 4


def test_discrete_actions_never_match_across_actions():
    data = _chain()
    est = MFMC(data, n_episodes=1, horizon=1).evaluate(
        lambda s: np.zeros(len(s), dtype=int), np.zeros((1, 1)))
    assert est.rows[0, 0] in (8, 9) and est.value == -100.0


def test_each_transition_used_at_most_once_and_all_when_pT_equals_data():
    rng = np.random.default_rng(3)
    n = 600
    s = rng.uniform(-1, 1, (3 * n, 2))
    a = rng.integers(0, 2, 3 * n)
    data = Transitions(s, a, -np.ones(3 * n), s + 0.01, np.zeros(3 * n, bool), True)
    mf = MFMC(data, n_episodes=20, horizon=30, config=MFMCConfig(initial_k=2))
    est = mf.evaluate(lambda x: (x[:, 0] > 0).astype(int), np.zeros((20, 2)))
    assert est.rows.min() >= 0
    assert np.unique(est.rows).size == est.rows.size == 600
    s = s[:n]
    # every transition of the chosen actions gets used when p*T == |D| and both halves fit
    half = Transitions(s, np.ones(n, int), -np.ones(n), s, np.zeros(n, bool), True)
    est = MFMC(half, n_episodes=20, horizon=30).evaluate(right, np.zeros((20, 2)))
    np.testing.assert_array_equal(np.sort(est.rows.ravel()), np.arange(n))
    # a second evaluation starts from whole data again
    est2 = MFMC(half, n_episodes=20, horizon=30).evaluate(right, np.zeros((20, 2)))
    np.testing.assert_array_equal(est.rows, est2.rows)


def test_running_out_of_one_action_is_a_clear_error():
    data = _chain()
    with pytest.raises(InputError, match="ran out of data.*action 0"):
        MFMC(data, n_episodes=1, horizon=3).evaluate(
            lambda s: np.zeros(len(s), dtype=int), np.zeros((1, 1)))


def test_pT_larger_than_data_is_refused():
    with pytest.raises(InputError, match="exceeds the 10 transitions"):
        MFMC(_chain(), n_episodes=3, horizon=4)


def test_unknown_action_and_bad_start_shape_are_input_errors():
    mf = MFMC(_chain(), n_episodes=2, horizon=2)
    with pytest.raises(InputError, match="never appears"):
        mf.evaluate(lambda s: np.full(len(s), 7), np.zeros((2, 1)))
    with pytest.raises(InputError, match="start_states"):
        mf.evaluate(right, np.zeros((3, 1)))


def test_continuous_actions_use_the_action_term():
    s = np.zeros((4, 1))
    a = np.array([[-1.0], [-0.5], [0.5], [1.0]])
    r = np.array([1.0, 2.0, 3.0, 4.0])
    data = Transitions(s, a, r, s, np.zeros(4, bool), False)
    mf = MFMC(data, n_episodes=1, horizon=2)
    est = mf.evaluate(lambda x: np.full((len(x), 1), 0.6), np.zeros((1, 1)))
    # nearest action 0.5 first (Δ = 0.1/2), then 1.0 (Δ = 0.4/2)
    np.testing.assert_array_equal(est.rows[0], [2, 3])
    np.testing.assert_allclose(est.distances[0], [0.05, 0.2])
    assert est.value == 7.0


def test_dispersion_and_hoeffding_terms_follow_eqs_5_8_and_5_13():
    data = _chain()
    cfg = MFMCConfig(lipschitz=Lipschitz(m=0.5, rho=2.0, pi=1.0), delta=0.05, return_range=10.0)
    est = MFMC(data, n_episodes=2, horizon=4, config=cfg).evaluate(right, np.zeros((2, 1)))
    q = 0.5 * (1 + 1.0)  # L_m (1 + L_pi) = 1: L_{T-t} = L_rho (T - t)
    assert q == 1.0
    weights = 2.0 * np.array([4, 3, 2, 1])
    expected = max(est.distances[0] @ weights, est.distances[1] @ weights)
    assert est.dispersion == pytest.approx(expected)
    assert est.dispersion == pytest.approx(0.1 / 3.1 * 2.0 * 4)
    assert est.hoeffding == pytest.approx(10.0 * np.sqrt(-np.log(0.05) / 4))
    assert est.lower_bound == pytest.approx(est.value - est.dispersion - est.hoeffding)
    cfg = MFMCConfig(lipschitz=Lipschitz(m=0.25, rho=1.0, pi=1.0))
    est = MFMC(data, n_episodes=2, horizon=4, config=cfg).evaluate(right, np.zeros((2, 1)))
    w = np.array([sum(0.5 ** i for i in range(4 - t)) for t in range(4)])
    assert est.dispersion == pytest.approx(est.distances[1] @ w)

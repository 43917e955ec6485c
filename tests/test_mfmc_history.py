"""MFMC on an action-history state: a chain with a one-step actuator lag, and choosing k."""

from __future__ import annotations

import numpy as np
import pytest

from ground.batch.history import choose_history
from ground.batch.mfmc import MFMC, MFMCConfig
from ground.batch.transitions import Episode, Transitions
from kestrel.cli import InputError


def _lag_chain_episode(start: float, actions: list[int], lag: bool = True) -> Episode:
    """A chain whose move at step t is the PREVIOUS command (u_t = a_{t-1}, u_0 = 0; with
    ``lag=False`` u_t = a_t): s' = s + u_t, r = u_t. The state s does not show u."""
    s, prev = [start], 0
    rewards = []
    for a in actions:
        u = prev if lag else a
        s.append(s[-1] + u)
        rewards.append(float(u))
        prev = a
    return Episode(np.array(s)[:, None], np.array(actions), np.array(rewards), False, True)


def _hand_data() -> Transitions:
    """Two episodes (0, 1) from s = 0 (every (s=0, a=1) row has u = 0), one (1, 1) from s = 2
    (its second row has u = 1) and one (0, 0) from s = 10 (stretches the state range to 10)."""
    eps = [_lag_chain_episode(0.0, [0, 1]), _lag_chain_episode(0.0, [0, 1]),
           _lag_chain_episode(2.0, [1, 1]), _lag_chain_episode(10.0, [0, 0])]
    return Transitions.from_episodes(eps, discrete=True)


def always_one(states: np.ndarray) -> np.ndarray:
    return np.ones(len(states), dtype=int)


def test_history_recovers_the_true_return_where_plain_mfmc_cannot():
    # Truth for "always 1" from s = 0 over T = 2: u = (0, 1), return 0 + 1 = 1.
    true = float(_lag_chain_episode(0.0, [1, 1]).rewards.sum())
    assert true == 1.0
    data = _hand_data()
    # Plain MFMC matches (s=0, a=1) exactly twice, both rows with u = 0: return 0, whatever
    # the tie order, since every a=1 row within Δ < 0.2 of s = 0 has r = 0.
    plain = MFMC(data, n_episodes=1, horizon=2).evaluate(always_one, np.zeros((1, 1)))
    assert plain.value == 0.0
    # With a_{t-1} in the matching state, step 1 asks for (s=0, a_{t-1}=1): the (s=2, 1, 1)
    # row is at Δ = 2/10 against 1 for the other (0, 0, 1) row, and it has u = 1.
    hist = MFMC(data, n_episodes=1, horizon=2, config=MFMCConfig(history=1)).evaluate(
        always_one, np.zeros((1, 1)))
    assert hist.value == true
    np.testing.assert_allclose(hist.distances[0], [0.0, 0.2])


def test_previous_actions_are_newest_first_and_padded_per_episode():
    data = _hand_data()
    lags = data.previous_actions(2)
    np.testing.assert_array_equal(lags[:4], [[0, 0], [0, 0], [0, 0], [0, 0]])
    np.testing.assert_array_equal(lags[4:6], [[0, 0], [1, 0]])
    assert data.previous_actions(0).shape == (len(data), 0)
    shuffled = data.subset(np.array([0, 1, 2, 3, 5, 4, 6, 7]))
    with pytest.raises(InputError, match="time order"):
        shuffled.previous_actions(1)
    no_ids = Transitions(data.observations, data.actions, data.rewards,
                         data.next_observations, data.terminals, True)
    with pytest.raises(InputError, match="episode_ids"):
        MFMC(no_ids, 1, 2, config=MFMCConfig(history=1))
    with pytest.raises(InputError, match="history"):
        MFMC(data, 1, 2, config=MFMCConfig(history=-1))


def test_continuous_history_holds_the_policys_own_actions():
    # Step 0 (history: the pad 0) matches row 0, whose action is 0.5; the policy chose 0.7.
    # Step 1 must then ask for a_{t-1} = 0.7 (row 2, exact), not 0.5 (row 1, exact).
    s = np.zeros((4, 1))
    a = np.array([[0.5], [0.7], [0.7], [0.1]])
    ids = np.array([0, 0, 0, 0])
    data = Transitions(s, a, np.array([1.0, 2.0, 3.0, 4.0]), s, np.zeros(4, bool), False, ids)
    mf = MFMC(data, 1, 2, config=MFMCConfig(history=1))
    est = mf.evaluate(lambda x: np.full((len(x), 1), 0.7), np.zeros((1, 1)))
    np.testing.assert_array_equal(est.rows[0], [0, 2])
    np.testing.assert_allclose(est.distances[0], [0.2 / 0.6, 0.0])


def _random_chain(lag: bool, n: int = 120, length: int = 15) -> Transitions:
    rng = np.random.default_rng(4)
    eps = [_lag_chain_episode(0.0, list(rng.integers(0, 2, length)), lag) for _ in range(n)]
    return Transitions.from_episodes(eps, discrete=True)


def test_held_out_replay_chooses_history_on_the_lag_chain_and_none_on_a_markov_one():
    # noise-free chains: the right matching state replays every held-out episode exactly
    lagged = choose_history(_random_chain(True), (0, 1, 2, 4), seed=1)
    assert lagged.k == 1 and lagged.error[1] == 0.0 < lagged.error[0]
    assert lagged.excess_se[0] > 0.0 and lagged.as_dict()["candidates"] == (0, 1, 2, 4)
    markov = choose_history(_random_chain(False), (0, 1, 2, 4), seed=1)
    assert markov.k == 0 and markov.error[0] == 0.0 and markov.n_heldout == 30
    with pytest.raises(InputError, match="held-out"):
        choose_history(_random_chain(False, n=3), (0, 1), seed=1)


def test_replay_plays_logged_actions_open_loop():
    data = _hand_data()
    mf = MFMC(data, n_episodes=1, horizon=2, config=MFMCConfig(history=1))
    est = mf.replay(np.array([[1, 1], [0, 0]]), np.array([[0.0], [10.0]]), np.array([2, 1]))
    assert est.n_episodes == 2 and list(est.episode_lengths) == [2, 1]
    assert est.episode_returns[0] == 1.0
    with pytest.raises(InputError, match="replay"):
        mf.replay(np.ones((1, 3), dtype=int), np.zeros((1, 1)), np.array([3]))

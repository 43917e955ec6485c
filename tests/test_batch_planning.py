"""Grid interpolation, value iteration against brute force, the tabular ML-count model."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import sparse

from ground.batch.grid import Grid
from ground.batch.planning import MDPMatrices, Task, plan, value_iteration
from ground.batch.tabular import tabular_matrices
from ground.batch.transitions import Transitions
from kestrel.cli import InputError


def test_multilinear_interpolation_is_exact_for_linear_functions():
    g = Grid((0.0, -1.0), (2.0, 1.0), (5, 3))
    nodes = g.nodes()
    f = 3 * nodes[:, 0] - 2 * nodes[:, 1] + 1
    pts = np.random.default_rng(0).uniform([0, -1], [2, 1], (50, 2))
    idx, w = g.interpolation(pts)
    np.testing.assert_allclose(w.sum(1), 1.0)
    np.testing.assert_allclose((w * f[idx]).sum(1), 3 * pts[:, 0] - 2 * pts[:, 1] + 1)
    assert g.nearest(np.array([[0.49, 0.6]]))[0] == np.ravel_multi_index((1, 2), (5, 3))
    with pytest.raises(InputError):
        Grid((0.0,), (1.0,), (1,))


def _random_task(seed: int):
    """A 3×3 grid whose model jumps to random nodes; state rewards; one terminal node."""
    rng = np.random.default_rng(seed)
    g = Grid((0.0, 0.0), (2.0, 2.0), (3, 3))
    nodes = g.nodes()
    jump = rng.integers(0, 9, (3, 9))  # action k moves node i to node jump[k, i]
    value = rng.normal(size=9)
    term = np.zeros(9, bool)
    term[4] = True

    def successor(states, k):
        return nodes[jump[k, g.nearest(states)]]

    task = Task(g, (0.0, 1.0, 2.0), lambda s, s2: value[g.nearest(s2)],
                lambda s2: term[g.nearest(s2)], horizon=5, discrete=True, reward_min=-5.0)
    return task, successor, jump, value, term


def _brute_force(jump, value, term, horizon):
    best = np.full(9, -np.inf)
    for start in range(9):
        for seq in itertools.product(range(3), repeat=horizon):
            s, total = start, 0.0
            for k in seq:
                s = jump[k, s]
                total += value[s]
                if term[s]:
                    break
            best[start] = max(best[start], total)
    return best


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_value_iteration_matches_brute_force_over_action_sequences(seed):
    task, successor, jump, value, term = _random_task(seed)
    pol = plan(task, successor, patience=0)
    np.testing.assert_allclose(pol.values, _brute_force(jump, value, term, 5), rtol=1e-5)
    # the greedy first action achieves the optimum
    nodes = task.grid.nodes()
    first = pol(nodes)
    for i in range(9):
        s = jump[first[i], i]
        assert value[s] + (0 if term[s] else _brute_force(jump, value, term, 4)[s]) == \
            pytest.approx(pol.values[i], rel=1e-5)


def test_tabular_model_counts_match_hand_computation():
    g = Grid((0.0,), (2.0,), (3,))
    task = Task(g, (0.0, 1.0), lambda s, s2: -np.ones(len(s)), lambda s2: s2[:, 0] > 5,
                horizon=3, discrete=True, reward_min=-7.0)
    s = np.array([[0.0], [0.1], [0.0], [1.0]])
    nxt = np.array([[1.0], [2.0], [0.0], [2.0]])
    data = Transitions(s, np.array([1, 1, 1, 0]), np.array([-1.0, -3.0, -2.0, -1.0]), nxt,
                       np.array([False, False, True, False]), True)
    mdp = tabular_matrices(task, data)
    p1 = mdp.transitions[1].toarray()
    np.testing.assert_allclose(p1[0], [0, 1 / 3, 1 / 3])  # the terminal third ends the episode
    assert mdp.rewards[1, 0] == pytest.approx(-2.0)
    # unvisited (node 1, action 1) is absorbing with the lowest reward
    assert p1[1, 1] == 1.0 and mdp.rewards[1, 1] == -7.0
    np.testing.assert_allclose(mdp.transitions[0].toarray()[1], [0, 0, 1])
    pol = value_iteration(task, mdp, patience=0)
    assert pol.values[1] == pytest.approx(-1 + -7 * 2)  # action 0 to node 2, then unknown


def test_continuous_policy_reports_action_values():
    g = Grid((0.0,), (1.0,), (2,))
    task = Task(g, (-1.0, 0.5), lambda s, s2: s2[:, 0], lambda s2: np.zeros(len(s2), bool),
                horizon=2, discrete=False, reward_min=0.0)
    mdp = MDPMatrices([sparse.csr_matrix(np.eye(2)), sparse.csr_matrix(np.eye(2)[[1, 1]])],
                      np.array([[0.0, 0.0], [1.0, 1.0]]))
    out = value_iteration(task, mdp, patience=0)(np.array([[0.1], [0.9]]))
    assert out.shape == (2, 1) and np.all(out == 0.5)

"""Batch data: validation, Minari round trip, collection from a Gymnasium environment."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from ground.batch.collect import collect, collect_episodes
from ground.batch.transitions import Episode, Transitions, load_minari, write_minari
from kestrel.cli import InputError


def _ok(**kw):
    base = dict(observations=np.zeros((3, 2)), actions=np.array([0, 1, 0]),
                rewards=np.zeros(3), next_observations=np.ones((3, 2)),
                terminals=np.zeros(3, bool), discrete=True)
    base.update(kw)
    return Transitions(**base)


@pytest.mark.parametrize("kw,msg", [
    (dict(next_observations=np.zeros((2, 2))), "next_observations shape"),
    (dict(actions=np.array([0, 1])), "discrete actions must be"),
    (dict(actions=np.array([0.5, 1, 0])), "integers"),
    (dict(rewards=np.array([0.0, np.nan, 0.0])), "NaN"),
    (dict(observations=np.zeros(3)), r"\(N, d_s\)"),
    (dict(terminals=np.zeros(4, bool)), "terminals"),
])
def test_bad_shapes_are_one_line_input_errors(kw, msg):
    with pytest.raises(InputError, match=msg) as err:
        _ok(**kw)
    assert "\n" not in str(err.value)


def test_from_episodes_flattens_and_marks_terminal_last_step():
    eps = [Episode(np.arange(4.0)[:, None], np.array([1, 1, 0]), -np.ones(3), True, False),
           Episode(np.arange(3.0)[:, None], np.array([0, 1]), -np.ones(2), False, True)]
    t = Transitions.from_episodes(eps, discrete=True)
    assert len(t) == 5 and t.n_episodes == 2
    np.testing.assert_array_equal(t.terminals, [0, 0, 1, 0, 0])
    np.testing.assert_array_equal(t.next_observations[:, 0], [1, 2, 3, 1, 2])
    np.testing.assert_array_equal(t.first_episodes(1).actions, [1, 1, 0])


def test_minari_round_trip_and_collect(tmp_path):
    env = gym.make("CartPole-v1")
    eps = collect_episodes(env, None, n_episodes=4, seed=5, max_steps=20)
    again = collect_episodes(env, None, n_episodes=4, seed=5, max_steps=20)
    for a, b in zip(eps, again, strict=True):
        np.testing.assert_array_equal(a.observations, b.observations)
    assert all(len(e) <= 20 for e in eps)
    write_minari(eps, "kestrel-test/cartpole-v0", env, root=tmp_path)
    back = load_minari("kestrel-test/cartpole-v0", root=tmp_path)
    direct = Transitions.from_episodes(eps, discrete=True)
    np.testing.assert_allclose(back.observations, direct.observations, rtol=1e-6)
    np.testing.assert_array_equal(back.actions, direct.actions)
    np.testing.assert_array_equal(back.terminals, direct.terminals)
    with pytest.raises(InputError, match="already exists"):
        write_minari(eps, "kestrel-test/cartpole-v0", env, root=tmp_path)
    t = collect("CartPole-v1", lambda o, rng: int(o[2] > 0), 2, seed=1)
    assert t.discrete and t.state_dim == 4 and t.terminals.sum() <= 2


def test_actions_outside_the_space_are_refused(tmp_path):
    env = gym.make("CartPole-v1")
    eps = collect_episodes(env, None, n_episodes=1, seed=0, max_steps=5)
    bad = [Episode(e.observations, np.full(len(e), 3), e.rewards, e.terminated, e.truncated)
           for e in eps]
    write_minari(bad, "kestrel-test/bad-v0", env, root=tmp_path)
    with pytest.raises(InputError, match="outside the action space"):
        load_minari("kestrel-test/bad-v0", root=tmp_path)
    with pytest.raises(InputError, match="cannot load"):
        load_minari("kestrel-test/missing-v0", root=tmp_path)

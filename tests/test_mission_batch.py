"""Lockstep CORRIDOR episodes as batch data: MFMC on them, the ρ choice, the SRM structure."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ground.batch.mfmc import MFMC, MFMCConfig
from ground.batch.srm.search import SearchConfig
from harness.experiments.mission_batch import DEFAULT_RHO, choose
from harness.experiments.mission_batch_data import (
    MissionSetup,
    action_box,
    epsilon_pursuit,
    log_episodes,
    mfmc_ranges,
    pursuit_index,
    relative,
    rollout_returns,
)
from harness.experiments.mission_batch_srm import QUICK, run_cell, structure


def _pursuit(env):
    def policy(states: np.ndarray) -> np.ndarray:
        out = []
        for s in np.atleast_2d(states):
            acts = env.actions_at(s[:2])
            m = acts[pursuit_index(s, acts, env.config.cell_m)]
            out.append((m.di, m.dj))
        return np.array(out, float)
    return policy


def test_mfmc_reproduces_a_logged_mission_episode_under_its_logging_policy():
    setup = MissionSetup()
    env = setup.env(3)
    env.reset(0)
    logged = log_episodes(setup, range(4), 3, epsilon_pursuit(0.0, env.config.cell_m))
    data = logged.transitions()
    low, high = mfmc_ranges(env)
    policy = _pursuit(env)
    box = action_box(4.0)
    real = rollout_returns(setup, policy, range(4), 3)
    np.testing.assert_allclose(real, logged.returns())   # the behaviour is the policy
    for k, ep in enumerate(logged.episodes):
        one = data.subset(data.episode_ids == k)
        mfmc = MFMC(one, 1, len(ep), config=MFMCConfig(
            state_low=low, state_high=high, action_low=box[0], action_high=box[1]))
        est = mfmc.evaluate(policy, ep.observations[:1])
        assert est.value == float(ep.rewards.sum())
        assert np.all(est.distances == 0.0)
        assert ep.terminated and est.episode_lengths[0] == len(ep)


def test_rho_choice_leaves_the_default_only_for_a_strictly_higher_estimate():
    assert choose({0.0: 70.0, DEFAULT_RHO: 70.0, 0.64: 69.0}, DEFAULT_RHO) == DEFAULT_RHO
    assert choose({0.0: 70.5, DEFAULT_RHO: 70.0, 0.64: 69.0}, DEFAULT_RHO) == 0.0


def test_srm_structure_is_nested_and_the_pipeline_picks_a_class_by_its_bound():
    st = structure()
    caps = [c.cap for c in st.classes]
    assert caps == sorted(caps) and len(set(caps)) == len(caps)
    rng = np.random.default_rng(0)
    s = np.column_stack([rng.uniform(0, 1000, (50, 4)), rng.uniform(-80, 80, (50, 2))])
    for small, big in zip(st.classes, st.classes[1:], strict=False):
        theta = small.sample(3, rng)
        for t in theta:   # every policy of Π_k is a policy of Π_k+1
            np.testing.assert_allclose(small.policy(t)(s), big.policy(big.lift(t, small))(s))
    # the relative state's projection gives the same z, so the same policies
    rel = structure("relative")
    for t in st[2].sample(3, rng):
        np.testing.assert_allclose(rel[2].policy(t)(relative(s)), st[2].policy(t)(s))
    scale = replace(QUICK, n_true=4, n_sign_draws=3, search=SearchConfig(
        n_restarts=4, local_rounds=1, local_moves=4, sup_rounds=1, sup_moves=2))
    cell = run_cell(MissionSetup(), scale, 16, 0, 0)
    bounds = [c["bound"] for c in cell["classes"]]
    assert cell["k_hat"] == int(np.argmax(bounds))
    assert all(c["bound"] < c["v_mfmc"] for c in cell["classes"])
    # Ω grows along the structure (the same sign draws, suprema over growing classes)
    rad = [c["rademacher"] for c in cell["classes"]]
    assert all(b >= a - 1e-12 for a, b in zip(rad, rad[1:], strict=False))
    assert -10.0 * 60 <= cell["srm_true"] <= 100.0

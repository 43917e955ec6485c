"""Beliefs: disc geometry, negative information, exact observations, alerts, predictors."""

from __future__ import annotations

import numpy as np
import pytest

from ground.belief.disc import split_by_disc, standard_normal_points
from ground.belief.estimator import BeliefConfig, BeliefTracker, TargetBelief
from ground.belief.predictor import ModelPredictor, StationaryPredictor
from ground.motion.baselines import ConstantVelocity, MarkovModel
from kestrel.tracks.trajectory import Trajectory


def grid_mass(m: np.ndarray, P: np.ndarray, c: np.ndarray, r: float, n: int = 801) -> float:
    """Gaussian mass in the disc by a dense grid over the disc (independent of the code)."""
    xs = np.linspace(c[0] - r, c[0] + r, n)
    ys = np.linspace(c[1] - r, c[1] + r, n)
    X, Y = np.meshgrid(xs, ys)
    d = np.stack([X - m[0], Y - m[1]], -1)
    Pi = np.linalg.inv(P)
    dens = np.exp(-0.5 * np.einsum("...i,ij,...j->...", d, Pi, d)) / (
        2 * np.pi * np.sqrt(np.linalg.det(P)))
    inside = (X - c[0]) ** 2 + (Y - c[1]) ** 2 <= r * r
    return float((dens * inside).sum() * (xs[1] - xs[0]) * (ys[1] - ys[0]))


@pytest.mark.parametrize("m,P,c,r", [
    ([0.0, 0.0], [[100.0, 0.0], [0.0, 100.0]], [5.0, 0.0], 10.0),
    ([3.0, -2.0], [[400.0, 150.0], [150.0, 100.0]], [-10.0, 5.0], 15.0),
    ([50.0, 50.0], [[25.0, -10.0], [-10.0, 49.0]], [40.0, 45.0], 8.0),
])
def test_branch_probability_is_gaussian_mass_in_disc(m, P, c, r):
    m, P, c = np.array(m), np.array(P), np.array(c)
    z = standard_normal_points(4096, seed=1)
    s = split_by_disc(m[None], P[None], c[None], r, z)
    assert s.p_in[0] == pytest.approx(grid_mass(m, P, c, r), abs=0.015)
    # law of total expectation: the two parts recombine to the whole Gaussian
    p = s.p_in[0]
    recon = p * s.mean_in[0] + (1 - p) * s.mean_out[0]
    assert np.allclose(recon, m, atol=0.05 * np.sqrt(np.trace(P)))


def test_negative_information_pushes_mass_out_of_disc():
    cfg = BeliefConfig(r_obs=20.0, n_points=4096)
    b = TargetBelief("t", cfg)
    b.initialise(0.0, [0.0, 0.0])
    b.kf.P = 30.0**2 * np.eye(2)
    heli = np.array([25.0, 0.0])
    z = standard_normal_points(4096, seed=7)
    before = split_by_disc(b.mean[None], b.cov[None], heli[None], 20.0, z).p_in[0]
    b.update_unseen(1.0, heli)
    after = split_by_disc(b.mean[None], b.cov[None], heli[None], 20.0, z).p_in[0]
    # (a single moment-matched Gaussian cannot leave the disc empty, but it must lose mass)
    assert before > 0.1
    assert after < 0.9 * before
    # the mean moved away from the helicopter, along -x
    assert b.mean[0] < -3.0 and abs(b.mean[1]) < 2.0
    # looking again and again without seeing keeps pushing the mass out
    for k in range(5):
        b.update_unseen(2.0 + k, heli)
    later = split_by_disc(b.mean[None], b.cov[None], heli[None], 20.0, z).p_in[0]
    assert later < 0.5 * before
    assert b.log.observed == [False] * 6


def test_unseen_when_all_mass_inside_does_not_break():
    b = TargetBelief("t", BeliefConfig(r_obs=100.0))
    b.initialise(0.0, [0.0, 0.0])
    b.update_unseen(1.0, [0.0, 0.0])
    assert b.n_contradictions == 1
    assert np.all(np.isfinite(b.mean)) and np.all(np.linalg.eigvalsh(b.cov) > 0)
    assert np.linalg.norm(b.mean) < 100.0 or np.trace(b.cov) > 100.0


def test_negative_information_off_keeps_belief():
    b = TargetBelief("t", BeliefConfig(r_obs=20.0, negative_information=False))
    b.initialise(0.0, [0.0, 0.0])
    m0, P0 = b.mean, b.cov
    b.update_unseen(1.0, [5.0, 0.0])
    assert np.allclose(b.mean, m0) and np.allclose(b.cov, P0)


def test_exact_observation_collapses_belief():
    b = TargetBelief("t", BeliefConfig(r_obs=20.0, obs_std=0.05))
    b.initialise(0.0, [0.0, 0.0])
    b.kf.P = 100.0 * np.eye(2)
    b.update_seen(1.0, [12.0, -3.0])
    assert np.allclose(b.mean, [12.0, -3.0], atol=1e-3)
    assert np.all(np.diag(b.cov) < 0.01)
    assert b.history().xy[-1].tolist() == [12.0, -3.0]


def test_alert_reinitialises_belief_with_velocity():
    tr = BeliefTracker(BeliefConfig(r_obs=50.0, alert_std=2.0))
    tr.reset(0.0, {"a": (np.array([10.0, 20.0]), np.array([1.0, -2.0])),
                   "b": (np.array([0.0, 0.0]), None)})
    a = tr.beliefs["a"]
    a.update_seen(5.0, [100.0, 100.0])
    a.intercepted = True
    # re-initialise from a new alert: everything from before is forgotten
    a.initialise(10.0, np.array([-5.0, 7.0]), np.array([3.0, 0.0]))
    assert np.allclose(a.mean, [-5.0, 7.0])
    assert np.allclose(a.cov, 4.0 * np.eye(2))
    assert not a.intercepted
    h = a.history()
    assert len(h) == 2 and np.allclose(h.xy[1] - h.xy[0], [3.0, 0.0])  # velocity × 1 s
    assert len(tr.beliefs["b"].history()) == 1


def test_stationary_predictor_grows_covariance_only():
    p = StationaryPredictor(process_var=2.0)
    m, P = p.open_loop(Trajectory("x", [0.0], [[0.0, 0.0]]), np.array([1.0, 2.0]),
                       np.eye(2), dt=5.0, n_steps=3)
    assert np.allclose(m, [[1, 2]] * 3)
    assert np.allclose(np.diagonal(P, axis1=1, axis2=2)[:, 0], [11.0, 21.0, 31.0])


def _line(track_id: str, v: float = 5.0, n: int = 20) -> Trajectory:
    t = np.arange(n) * 10.0
    return Trajectory(track_id, t, np.column_stack([v * t, np.zeros(n)]))


def test_model_predictor_applies_increments_of_a_real_baseline():
    pred = ModelPredictor(ConstantVelocity(), process_var=0.0)
    pred.learn(_line("a"))
    pred.learn(_line("b"))
    hist = _line("q", n=3)
    # belief somewhere else than the last observation: the *increments* are applied
    m, P = pred.open_loop(hist, np.array([0.0, 100.0]), np.eye(2), dt=10.0, n_steps=3,
                          t_now=float(hist.t[-1]))
    assert np.allclose(m[:, 0], [50.0, 100.0, 150.0], atol=1e-6)
    assert np.allclose(m[:, 1], 100.0)
    assert np.all(np.diff(np.diagonal(P, axis1=1, axis2=2)[:, 0]) >= -1e-9)


def test_markov_predictor_moves_belief_downstream():
    pred = ModelPredictor(MarkovModel(cell_size=50.0, n_velocity_bins=2), process_var=0.0)
    for k in range(5):
        pred.learn(_line(str(k)))
    hist = _line("q", n=4)
    m, _ = pred.open_loop(hist, hist.xy[-1], np.eye(2), dt=10.0, n_steps=4,
                          t_now=float(hist.t[-1]))
    assert m[-1, 0] > hist.xy[-1, 0] + 50.0


def test_unfitted_model_falls_back_to_stationary():
    pred = ModelPredictor(MarkovModel(), process_var=1.0)
    m, _ = pred.open_loop(_line("q", n=3), np.array([3.0, 4.0]), np.eye(2), 10.0, 2)
    assert np.allclose(m, [[3, 4], [3, 4]])


def test_config_is_validated():
    with pytest.raises(ValueError, match="r_obs"):
        BeliefConfig(r_obs=0.0)


def test_dpgp_predictor_learns_gappy_tracks_through_algorithm_2():
    """Online learning (§3.3.3): a track with a gap goes through add_partial — the gap
    is filled (Algorithm 2) so the model holds the whole track, not just the seen points."""
    from ground.belief.predictor import DPGPPredictor, dpgp_add_partial
    from ground.motion.dpgp import DPGP

    calls = []

    def recording_add_partial(model, traj, obs_xy, r):
        calls.append(int((~traj.observed).sum()))
        dpgp_add_partial(model, traj, obs_xy, r)

    pred = DPGPPredictor(DPGP.from_preset("default", {"sampler.n_sweeps": 1,
                                                      "sampler.refit_every": 0},
                                          random_state=0),
                         partial_learner=recording_add_partial)
    for k in range(3):
        pred.learn(_line(str(k)))
    tr = _line("gappy", n=20)
    observed = np.ones(20, bool)
    observed[8:13] = False
    gappy = Trajectory("gappy", tr.t, tr.xy, observed)
    observer = np.tile([[0.0, 500.0]], (20, 1))  # far away: the gap is "not near the observer"
    pred.learn(gappy, observer, 50.0)
    assert pred.n_learned_ == 4 and calls == [5]  # complete tracks skip Algorithm 2
    assert len(pred.model.track_ids_) == 4
    m, P = pred.open_loop(_line("q", n=4), np.array([150.0, 0.0]), np.eye(2), 10.0, 3)
    assert m[-1, 0] > 150.0 + 60.0  # the learned flow carries the belief downstream


def test_mission_planner_uses_the_mission_preset_and_passes_complete_tails():
    """make_planner("dpgp") builds its model from the named mission preset (ρ = 0.04, plain
    Gibbs), overrides on top, and hands ``complete_tails`` to Algorithm 2's online step."""
    from firmware_sim.world.mission_env import MissionEnv
    from ground.planner.policies import (
        MISSION_DPGP_PRESET,
        PredictorOptions,
        geometry_from_config,
        make_planner,
    )

    assert MISSION_DPGP_PRESET == "mission"
    geo = geometry_from_config(MissionEnv("corridor", seed=0).config)
    pl = make_planner("dpgp", geo, seed=3, predictor=PredictorOptions(
        dpgp_params={"sampler.n_sweeps": 2}, complete_tails=True))
    m = pl.predictor.model
    assert m.kernel.track_effect == 0.04 and m.sampler.n_split_merge == 0
    assert m.sampler.n_sweeps == 2 and m.random_state == 3
    assert pl.predictor.partial_learner.keywords == {"complete_tails": True}
    assert make_planner("dpgp", geo).predictor.partial_learner.keywords == {
        "complete_tails": False}

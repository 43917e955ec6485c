"""A mission's online DPGP gets a split-conformal scale from held-out (not yet learned)
tracks, stored in its state, applied by propagate, kept across a reload (with the partial
tracks online Algorithm 2 keeps)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np

from ground.belief.estimator import TrackLog
from ground.missions.calibration import HORIZON_STEPS, episode_scores, store_scale
from ground.missions.model_state import load_planner_model, save_planner_model
from ground.motion.dpgp import DPGP
from ground.motion.dpgp.conformal import observed_at
from ground.motion.partial import PartialTrajectory
from kestrel.tracks.trajectory import Trajectory

STEP = 10.0
T = STEP * np.arange(16)


def _track(tid: str, rng: np.random.Generator) -> Trajectory:
    """East at about 5 m/s with a slow random wander (the DPGP's covariances are wrong for
    it in some way, which the scale is for)."""
    v = np.array([5.0, 0.0]) + rng.normal(0.0, 0.4, 2)
    wander = np.cumsum(rng.normal(0.0, 3.0, (len(T), 2)), axis=0)
    return Trajectory(tid, T, T[:, None] * v + wander)


def _planner(model: DPGP, tracks: list[Trajectory]) -> SimpleNamespace:
    """What the calibration reads of a planner: its model and its beliefs' track logs (the
    second target of an episode is unseen for four steps)."""
    beliefs = {}
    for k, tr in enumerate(tracks):
        log = TrackLog()
        seen = np.ones(len(tr), bool)
        if k == 1:
            seen[6:10] = False
        log.t, log.xy, log.observed = list(tr.t), list(tr.xy), list(seen)
        log.observer_xy = [np.zeros(2)] * len(tr)
        beliefs[tr.track_id] = SimpleNamespace(log=log)
    return SimpleNamespace(name="dpgp", tracker=SimpleNamespace(beliefs=beliefs),
                           predictor=SimpleNamespace(model=model, n_learned_=1))


def test_observed_at_needs_seen_fixes_on_both_sides() -> None:
    tr = Trajectory("a", T[:5], np.zeros((5, 2)), np.array([1, 1, 0, 1, 1], bool))
    got = observed_at(tr, np.array([0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 35.0]))
    assert got.tolist() == [True, True, True, False, False, False, True]


def test_mission_scale_is_fitted_on_held_out_tracks_stored_and_reloaded(tmp_path) -> None:
    rng = np.random.default_rng(3)
    model = DPGP.from_preset("mission", {"sampler.n_sweeps": 1,
                                          "sampler.refit_every": 0}, random_state=0)
    model.prediction = dataclasses.replace(model.prediction, calibration_max_tracks=8)
    model.fit([_track(f"fit{k}", rng) for k in range(3)])
    assert model.calibration_ is None
    stored = []
    for ep in range(3):
        tracks = [_track(f"{ep}-{k}", rng) for k in range(3)]
        planner = _planner(model, tracks)
        scores = episode_scores(planner, STEP)    # before the model learns them
        assert len(scores) == 3 and model.state_.calibration == (
            stored[-1] if stored else None)        # scoring leaves the model as it was
        for tr in tracks:
            model.add_trajectory(tr)
        stored.append(store_scale(planner, scores, STEP))
        stored[-1] = model.state_.calibration
    doc = model.state_.calibration
    assert len(doc["online"]["scores"]) == 8       # the window keeps the last 8 tracks
    cal = model.calibration_
    assert cal is not None and cal.n.min() >= 19
    assert set(cal.horizons_s) <= set(STEP * np.asarray(HORIZON_STEPS))
    assert not np.allclose(cal.scale, 1.0)

    # propagate (the planner's beliefs) applies it
    x0, P0 = np.array([20.0, 0.0]), 1e-6 * np.eye(2)
    model.state_.calibration = None
    _, raw = model.propagate(x0, P0, None, STEP, 2)
    model.state_.calibration = doc
    _, calibrated = model.propagate(x0, P0, None, STEP, 2)
    c = cal.scale_at(STEP * np.arange(1, 3))[:, None, None]
    np.testing.assert_allclose(calibrated, P0 + c * (raw - P0))
    # an uncertain belief keeps its own covariance; only the forecast's growth is scaled, so
    # a filter predicting one step at a time does not compound c(dt) on its covariance
    P1 = 400.0 * np.eye(2)
    model.state_.calibration = None
    _, raw1 = model.propagate(x0, P1, None, STEP, 1)
    model.state_.calibration = doc
    _, cal1 = model.propagate(x0, P1, None, STEP, 1)
    np.testing.assert_allclose(cal1 - P1, c[0] * (raw1 - P1), rtol=1e-9, atol=1e-9)
    assert not np.allclose(cal1, c[0] * raw1)

    # the mission state's model file keeps it, and the partial tracks kept with the model
    seen = np.ones(len(T), bool)
    seen[5:9] = False
    kept = PartialTrajectory(Trajectory("2-1", T, tracks[1].xy, seen), np.ones((len(T), 2)),
                             250.0)
    model.partial_tracks_ = {10: kept}
    path = save_planner_model(planner, tmp_path, episodes=3)
    again = SimpleNamespace(name="dpgp", predictor=SimpleNamespace(model=None, n_learned_=0))
    load_planner_model(again, path, 9)
    back = again.predictor.model
    assert back.state_.calibration["online"] == doc["online"]
    np.testing.assert_allclose(back.calibration_.scale, cal.scale)
    np.testing.assert_allclose(back.propagate(x0, P0, None, STEP, 2)[1], calibrated)
    got = back.partial_tracks_[10]
    assert got.trajectory.track_id == "2-1" and got.r_obs == 250.0
    np.testing.assert_array_equal(got.trajectory.observed, seen)
    np.testing.assert_allclose(got.trajectory.xy, kept.trajectory.xy)
    np.testing.assert_allclose(got.observer_xy, kept.observer_xy)

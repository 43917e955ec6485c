"""Partial observability (Algorithm 2) and the model file."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from test_dpgp_model import crossing_flows  # noqa: I001  (sibling test module)

from ground.motion.dpgp import DPGP
from ground.motion.model_io import load_model, save_model
from ground.motion.partial import (
    PartialTrajectory,
    complete,
    initial_completion,
    observed_span,
)
from kestrel.cli import InputError
from kestrel.tracks.trajectory import Trajectory


def _partial(tr: Trajectory, gap: slice, r_obs: float = 30.0) -> PartialTrajectory:
    """Hide ``gap``; the observer sat 40 m to the side of the true path during the gap (so
    the truth is outside its radius but a straight-through guess near it is not always)."""
    obs = np.ones(len(tr), bool)
    obs[gap] = False
    observer = tr.xy + np.array([0.0, 40.0])
    observer[obs] = tr.xy[obs] + np.array([0.0, 5.0])   # close while seen
    hidden = tr.xy.copy()
    hidden[~obs] = 0.0                                   # placeholders
    return PartialTrajectory(Trajectory(tr.track_id, tr.t, hidden, obs), observer, r_obs)


def test_completions_avoid_observer_and_join_observed_points() -> None:
    trajs, _ = crossing_flows(6, seed=0)
    m = DPGP(n_sweeps=1, random_state=0).fit(trajs)
    pt = _partial(trajs[0], slice(3, 8))
    sup = m._supports()[int(m.assignments_[0])]
    rng = np.random.default_rng(0)
    idx = np.flatnonzero(~pt.trajectory.observed)
    for _ in range(20):
        xy, _nf = complete(pt, sup, rng, max_tries=5)
        d = np.linalg.norm(xy[idx] - pt.observer_xy[idx], axis=1)
        assert np.all(d >= pt.r_obs)
        np.testing.assert_array_equal(xy[pt.trajectory.observed],
                                      pt.trajectory.xy[pt.trajectory.observed])
        # the completion is smooth: no jump into the next observed point
        steps = np.linalg.norm(np.diff(xy[2:10], axis=0), axis=1)
        assert steps.max() < 4 * np.median(np.linalg.norm(np.diff(trajs[0].xy, axis=0), axis=1))
    init = initial_completion(pt)
    assert np.all(np.linalg.norm(init[idx] - pt.observer_xy[idx], axis=1) >= pt.r_obs)


def test_fallback_keeps_constraint_when_rejection_fails() -> None:
    trajs, _ = crossing_flows(4, seed=1)
    m = DPGP(n_sweeps=1, random_state=0).fit(trajs)
    tr = trajs[0]
    obs = np.ones(len(tr), bool)
    obs[4:7] = False
    # observer sitting on the true path with a huge radius: every draw is rejected
    pt = PartialTrajectory(Trajectory(tr.track_id, tr.t, tr.xy, obs), tr.xy.copy(), 500.0)
    xy, nf = complete(pt, m._supports()[0], np.random.default_rng(0), max_tries=3)
    assert nf == 1
    assert np.all(np.linalg.norm(xy[4:7] - tr.xy[4:7], axis=1) >= 500.0)


def test_fit_partial_runs_algorithm_2_and_model_averages() -> None:
    trajs, labels = crossing_flows(5, seed=3)
    partials = [_partial(tr, slice(4, 8)) if k % 2 == 0 else
                PartialTrajectory(tr, tr.xy + 100.0, 10.0) for k, tr in enumerate(trajs)]
    m = DPGP(n_sweeps=2, random_state=0).fit_partial(partials, n_completions=2)
    assert m.n_patterns_ == 2
    assert len(set(zip(m.assignments_, labels, strict=True))) == 2
    assert len(m.completion_models_) == 2
    assert sum(w for w, _ in m.completion_models_) == pytest.approx(1.0)
    for k, pt in enumerate(partials):
        idx = np.flatnonzero(~pt.trajectory.observed)
        for xy in m.completions_[k]:
            assert np.all(np.linalg.norm(xy[idx] - pt.observer_xy[idx], axis=1) >= pt.r_obs)
    pred = m.predict(trajs[0].until(trajs[0].t[5]), np.array([10.0, 30.0]))
    assert pred.mean.shape == (2, 2) and np.all(np.isfinite(pred.cov))
    # online: one more partial track
    m.add_partial(_partial(trajs[1], slice(3, 6)))
    assert len(m.history_n_patterns_) == len(trajs) + 1


def test_partial_trajectory_validation() -> None:
    tr = Trajectory("a", [0, 1, 2], [[0, 0], [1, 0], [2, 0]])
    with pytest.raises(ValueError):
        PartialTrajectory(tr, np.zeros((2, 2)), 1.0)
    with pytest.raises(ValueError):
        PartialTrajectory(Trajectory("a", [0, 1], [[0, 0], [1, 0]], [False, False]),
                          np.zeros((2, 2)), 1.0)


def test_save_load_round_trip(tmp_path) -> None:
    trajs, _ = crossing_flows(5, seed=2)
    m = DPGP(n_sweeps=1, random_state=4, track_effect=0.07).fit(trajs)
    path = save_model(m, tmp_path / "model.npz")
    assert not list(tmp_path.glob(".*tmp"))
    m2 = load_model(path)
    assert m2.track_effect == 0.07
    np.testing.assert_array_equal(m.assignments_, m2.assignments_)
    assert m2.alpha_ == m.alpha_ and m2.dt_ == m.dt_
    q = trajs[0].until(trajs[0].t[6])
    np.testing.assert_allclose(m.pattern_posterior(q), m2.pattern_posterior(q))
    p1, p2 = m.predict(q, np.array([5.0, 20.0])), m2.predict(q, np.array([5.0, 20.0]))
    np.testing.assert_allclose(p1.mean, p2.mean)
    np.testing.assert_allclose(p1.cov, p2.cov)
    # continued online learning is identical too (rng state saved)
    extra = crossing_flows(1, seed=9)[0][0]
    m.add_trajectory(extra)
    m2.add_trajectory(extra)
    np.testing.assert_array_equal(m.assignments_, m2.assignments_)
    with zipfile.ZipFile(path) as z:
        assert not any(n.endswith(".pkl") for n in z.namelist())


def test_load_rejects_bad_files(tmp_path) -> None:
    bad = tmp_path / "junk.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.npz"):
        load_model(bad)
    with pytest.raises(InputError, match="no such"):
        load_model(tmp_path / "missing.npz")
    trajs, _ = crossing_flows(2, seed=2)
    m = DPGP(n_sweeps=0, random_state=4).fit(trajs)
    good = save_model(m, tmp_path / "m.npz")
    with np.load(good) as z:
        data = {k: z[k] for k in z.files}
    hdr = json.loads(str(data["header"]))
    hdr["version"] = 99
    data["header"] = np.array(json.dumps(hdr))
    np.savez(tmp_path / "v99.npz", **data)
    with pytest.raises(InputError, match="version"):
        load_model(tmp_path / "v99.npz")
    hdr["version"] = 1
    # a file written before ``track_effect`` existed keeps the kernel it was trained with
    del hdr["params"]["track_effect"]
    data["header"] = np.array(json.dumps(hdr))
    np.savez(tmp_path / "old.npz", **data)
    assert load_model(tmp_path / "old.npz").track_effect == 0.0
    data["z"] = data["z"][:-1]
    np.savez(tmp_path / "short.npz", **data)
    with pytest.raises(InputError, match="short.npz"):
        load_model(tmp_path / "short.npz")


def test_speed_normalised_model_round_trip_and_partial(tmp_path) -> None:
    trajs, labels = crossing_flows(5, seed=3)
    partials = [_partial(tr, slice(4, 8)) if k % 2 == 0 else
                PartialTrajectory(tr, tr.xy + 100.0, 10.0) for k, tr in enumerate(trajs)]
    m = DPGP(n_sweeps=2, random_state=0, track_effect=0.0,
             normalise_speed=True).fit_partial(partials, n_completions=2)
    assert m.n_patterns_ == 2
    assert len(set(zip(m.assignments_, labels, strict=True))) == 2
    # completions walked at the track's own speed still join the observed points and
    # stay outside the observer's radius
    for k, pt in enumerate(partials):
        idx = np.flatnonzero(~pt.trajectory.observed)
        for xy in m.completions_[k]:
            assert np.all(np.linalg.norm(xy[idx] - pt.observer_xy[idx], axis=1) >= pt.r_obs)
    plain = DPGP(n_sweeps=1, random_state=4, normalise_speed=True).fit(trajs)
    m2 = load_model(save_model(plain, tmp_path / "m.npz"))
    assert m2.normalise_speed and m2._speeds == plain._speeds
    assert m2.speed_ref_ == plain.speed_ref_
    q = trajs[0].until(trajs[0].t[6])
    p1, p2 = plain.predict(q, np.array([5.0, 20.0])), m2.predict(q, np.array([5.0, 20.0]))
    np.testing.assert_allclose(p1.mean, p2.mean)
    np.testing.assert_allclose(p1.cov, p2.cov)


def test_observed_span_and_learning_without_tails() -> None:
    trajs, labels = crossing_flows(5, seed=3)
    tr = trajs[0]
    lead_tail = _partial(tr, slice(0, 2))
    obs = lead_tail.trajectory.observed.copy()
    obs[-3:] = False
    pt = PartialTrajectory(Trajectory(tr.track_id, tr.t, lead_tail.trajectory.xy, obs),
                           lead_tail.observer_xy, lead_tail.r_obs)
    span = observed_span(pt)
    n = len(tr)
    assert len(span.trajectory) == n - 5
    np.testing.assert_array_equal(span.trajectory.t, tr.t[2:n - 3])
    assert span.trajectory.observed.all() and len(span.observer_xy) == n - 5
    inner = _partial(tr, slice(4, 7))
    assert observed_span(inner) is inner                     # interior gaps stay
    # learning: tails dropped, interior gaps still completed (and kept out of the radius)
    partials = [pt if k == 0 else _partial(t, slice(4, 7)) for k, t in enumerate(trajs)]
    m = DPGP(n_sweeps=2, random_state=0, complete_tails=False).fit_partial(partials, 2)
    assert m.completions_[0] == []                           # no gap left to complete
    assert len(m._X[0]) == n - 6                             # flow tuples of the span
    xy = m.completions_[1][0]
    gap = partials[1]
    assert np.all(np.linalg.norm(xy[4:7] - gap.observer_xy[4:7], axis=1) >= gap.r_obs)
    assert len(set(zip(m.assignments_, labels, strict=True))) == 2
    full = DPGP(n_sweeps=2, random_state=0, complete_tails=True).fit_partial(partials, 2)
    assert len(full.completions_[0][0]) == n
    # online
    before = len(m._X)
    m.add_partial(pt)
    assert len(m._X) == before + 1 and len(m._X[-1]) == n - 6

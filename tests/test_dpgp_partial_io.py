"""Partial observability (Algorithm 2) and the model file."""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from test_dpgp_model import crossing_flows, make  # noqa: I001  (sibling test module)

from ground.motion.dpgp import DPGPState
from ground.motion.model_io import load_model, save_model
from ground.motion.partial import (
    PartialTrajectory,
    add_partial,
    complete,
    fit_partial,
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
    m = make(n_sweeps=1, random_state=0).fit(trajs)
    pt = _partial(trajs[0], slice(3, 8))
    sup = m.pattern_support(int(m.assignments_[0]))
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
    m = make(n_sweeps=1, random_state=0).fit(trajs)
    tr = trajs[0]
    obs = np.ones(len(tr), bool)
    obs[4:7] = False
    # observer sitting on the true path with a huge radius: every draw is rejected
    pt = PartialTrajectory(Trajectory(tr.track_id, tr.t, tr.xy, obs), tr.xy.copy(), 500.0)
    xy, nf = complete(pt, m.pattern_support(0), np.random.default_rng(0), max_tries=3)
    assert nf == 1
    assert np.all(np.linalg.norm(xy[4:7] - tr.xy[4:7], axis=1) >= 500.0)


def test_fit_partial_runs_algorithm_2_and_model_averages() -> None:
    trajs, labels = crossing_flows(5, seed=3)
    partials = [_partial(tr, slice(4, 8)) if k % 2 == 0 else
                PartialTrajectory(tr, tr.xy + 100.0, 10.0) for k, tr in enumerate(trajs)]
    m = fit_partial(make(n_sweeps=2, random_state=0), partials, n_completions=2)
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
    add_partial(m, _partial(trajs[1], slice(3, 6)))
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
    m = make(n_sweeps=1, random_state=4, track_effect=0.07, history_points=3).fit(trajs)
    path = save_model(m, tmp_path / "model.npz")
    assert not list(tmp_path.glob(".*tmp"))
    m2 = load_model(path)
    assert m2.get_params() == m.get_params()
    assert m2.kernel.track_effect == 0.07 and m2.prediction.history_points == 3
    # every stored field of the state comes back (the derived caches are rebuilt)
    for f in dataclasses.fields(DPGPState):
        a, b = getattr(m.state_, f.name), getattr(m2.state_, f.name)
        if f.metadata["io"] in ("ragged", "array"):
            assert len(a) == len(b)
            for u, v in zip(a, b, strict=True):
                np.testing.assert_array_equal(u, v)
        elif f.metadata["io"] == "patterns":
            assert sorted(a) == sorted(b)
            for k in a:
                assert sorted(a[k].members) == sorted(b[k].members)
                np.testing.assert_array_equal(a[k].log_hyp, b[k].log_hyp)
                assert a[k].fitted_size == b[k].fitted_size
                assert a[k].fitted_members == b[k].fitted_members
        elif f.metadata["io"] == "rng":
            assert a.bit_generator.state == b.bit_generator.state
        elif f.name in ("desc", "lnew"):
            np.testing.assert_allclose(a, b, rtol=1e-12)
        elif f.metadata["io"] == "scale":
            assert (a.extent, a.resolution) == (b.extent, b.resolution)
            np.testing.assert_array_equal(a.rms, b.rms)
        elif f.metadata["io"] == "optional_array":
            np.testing.assert_array_equal(a, b)
        elif f.name not in ("stack_cache", "sampler_stats"):
            assert a == b, f.name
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


def _tamper(src: Path, dst: Path, edit) -> Path:
    with np.load(src) as z:
        data = {k: z[k] for k in z.files}
    hdr = json.loads(str(data["header"]))
    edit(hdr, data)
    data["header"] = np.array(json.dumps(hdr))
    np.savez(dst, **data)
    return dst


def test_load_rejects_bad_files(tmp_path) -> None:
    bad = tmp_path / "junk.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.npz"):
        load_model(bad)
    with pytest.raises(InputError, match="no such"):
        load_model(tmp_path / "missing.npz")
    trajs, _ = crossing_flows(2, seed=2)
    m = make(n_sweeps=0, random_state=4).fit(trajs)
    good = save_model(m, tmp_path / "m.npz")
    v99 = _tamper(good, tmp_path / "v99.npz", lambda h, d: h.update(version=99))
    with pytest.raises(InputError, match=r"v99.npz: .*version 99 is not supported"):
        load_model(v99)
    short = _tamper(good, tmp_path / "short.npz",
                    lambda h, d: d.update(z=d["z"][:-1]))
    with pytest.raises(InputError, match=r"short.npz: .*version 2"):
        load_model(short)
    unknown = _tamper(good, tmp_path / "unknown.npz",
                      lambda h, d: h["params"]["kernel"].update(warp=1))
    with pytest.raises(InputError, match="unknown.npz"):
        load_model(unknown)


V1 = Path(__file__).parent / "data" / "dpgp_model_v1.npz"


def test_version_1_files_are_converted() -> None:
    """A model file of format version 1 (written by the previous DPGP, flat parameters)
    loads and predicts and keeps learning as the model that wrote it did (its outputs were
    stored next to it when it was written)."""
    want = json.loads(V1.with_suffix(".json").read_text())
    m = load_model(V1)
    assert m.kernel.track_effect == 0.01 and m.sampler.n_split_merge == 10
    trajs, _ = crossing_flows(3, seed=2)
    q = trajs[0].until(trajs[0].t[6])
    np.testing.assert_array_equal(m.assignments_, want["assignments"])
    assert m.alpha_ == want["alpha"]
    np.testing.assert_allclose(m.pattern_posterior(q), want["posterior"], rtol=1e-9)
    p = m.predict(q, np.array([5.0, 20.0]))
    np.testing.assert_allclose(p.mean, want["mean"], rtol=1e-9)
    np.testing.assert_allclose(p.cov, want["cov"], rtol=1e-9)
    m.add_trajectory(crossing_flows(1, seed=9)[0][0])
    np.testing.assert_array_equal(m.assignments_, want["after_add_assignments"])
    assert m.alpha_ == pytest.approx(want["after_add_alpha"], rel=1e-12)


def test_version_1_files_of_removed_options_are_refused(tmp_path) -> None:
    for name, value in (("normalise_speed", True), ("prediction_support", "pattern"),
                        ("noise_model", "white")):
        f = _tamper(V1, tmp_path / f"{name}.npz",
                    lambda h, d, n=name, v=value: h["params"].update({n: v}))
        with pytest.raises(InputError, match=rf"{name}.npz: .*version 1.*{name}") as e:
            load_model(f)
        assert len(str(e.value).splitlines()) == 1
    # a version-1 file written before ``track_effect`` existed keeps the thesis's kernel
    old = _tamper(V1, tmp_path / "old.npz", lambda h, d: h["params"].pop("track_effect"))
    assert load_model(old).kernel.track_effect == 0.0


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
    m = fit_partial(make(n_sweeps=2, random_state=0), partials, 2)
    assert m.completions_[0] == []                           # no gap left to complete
    assert len(m.state_.X[0]) == n - 6                             # flow tuples of the span
    xy = m.completions_[1][0]
    gap = partials[1]
    assert np.all(np.linalg.norm(xy[4:7] - gap.observer_xy[4:7], axis=1) >= gap.r_obs)
    assert len(set(zip(m.assignments_, labels, strict=True))) == 2
    full = fit_partial(make(n_sweeps=2, random_state=0), partials, 2, complete_tails=True)
    assert len(full.completions_[0][0]) == n
    # online
    before = len(m.state_.X)
    add_partial(m, pt)
    assert len(m.state_.X) == before + 1 and len(m.state_.X[-1]) == n - 6
    add_partial(m, pt, complete_tails=True)
    assert len(m.state_.X[-1]) == n - 1


def test_every_state_field_declares_how_it_is_stored() -> None:
    """The model file and DPGPState.copy iterate the fields by their storage kind: a field
    without one would be missed, so each must declare a known kind."""
    from ground.motion.dpgp.state import IO_KINDS

    for f in dataclasses.fields(DPGPState):
        assert f.metadata.get("io") in IO_KINDS, f.name


def test_resampling_step_is_chosen_from_the_data() -> None:
    from ground.motion.dpgp.step import choose_dt, nice_floor

    rng = np.random.default_rng(0)
    regular = [Trajectory(f"r{k}", np.cumsum(10 * (1 + 0.25 * rng.uniform(-1, 1, 30))),
                          rng.normal(0, 1, (30, 2))) for k in range(3)]
    assert choose_dt(regular) is None            # jitter, no gaps: raw fixes
    gappy = [Trajectory(f"g{k}", np.cumsum(np.where(rng.random(30) < 0.2, 200.0, 69.0)),
                        rng.normal(0, 1, (30, 2))) for k in range(3)]
    assert choose_dt(gappy) == 20.0               # a third of 69 s, rounded down
    assert [nice_floor(x) for x in (0.7, 3.0, 23.0, 99.0)] == [0.5, 2.0, 20.0, 50.0]
    m = make(n_sweeps=0, random_state=0).fit(gappy)
    assert m.resample_dt_ == 20.0 and m.dt_ == 20.0
    assert make(n_sweeps=0, dt=None).fit(gappy).resample_dt_ is None


def test_fit_holds_out_tracks_and_stores_a_conformal_scale(tmp_path) -> None:
    from ground.motion.dpgp.conformal import holdout_split

    trajs, _ = crossing_flows(35, seed=0, n=6)
    m = make(n_sweeps=0, random_state=0).fit(trajs)
    _, held = holdout_split(70, 0.1, 100, 0)                      # seeded: 7 of 70
    assert len(held) == 7 and set(m.track_ids_) == {t.track_id for i, t in enumerate(trajs)
                                                     if i not in set(held.tolist())}
    cal = m.calibration_
    assert cal is not None and m.state_.calibration["n_tracks"] == 7
    other = make(n_sweeps=0, random_state=1).fit(trajs)      # another chain: same hold-out
    assert sorted(other.track_ids_) == sorted(m.track_ids_)
    m2 = load_model(save_model(m, tmp_path / "m.npz"))
    assert m2.state_.calibration == m.state_.calibration
    p = m2.propagate(np.zeros(2), np.eye(2), None, 5.0, 3)[1]
    m2.state_.calibration = None
    q = m2.propagate(np.zeros(2), np.eye(2), None, 5.0, 3)[1]
    c = cal.scale_at(5.0 * np.arange(1, 4))[:, None, None]   # the forecast's growth scaled
    np.testing.assert_allclose(p, np.eye(2) + c * (q - np.eye(2)))
    assert len(holdout_split(70, 0.0, 100, 0)[1]) == 0             # calibration_fraction=0
    assert len(holdout_split(60, 0.1, 100, 0)[1]) == 0             # 6 < 7: none held out

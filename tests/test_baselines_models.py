"""Baseline motion models: sanity behaviour that could fail."""

from __future__ import annotations

import numpy as np
import pytest

from ground.motion.base import MotionModel
from ground.motion.baselines import (
    ConstantVelocity,
    KNNFlow,
    KNNVelocityFlow,
    MarkovModel,
    Pursuit,
    SingleTrajectoryGP,
)
from ground.motion.baselines.flow_integration import integrate_flow, last_velocity
from kestrel.tracks.trajectory import Trajectory

H = np.array([0.0, 10.0, 60.0, 300.0])


def _line(v=(2.0, -1.0), n=12, dt=10.0, x0=(5.0, 7.0), tid="q") -> Trajectory:
    t = np.cumsum(np.r_[0.0, dt * (1 + 0.3 * np.sin(np.arange(n - 1)))])  # irregular
    return Trajectory(tid, t, np.asarray(x0) + t[:, None] * np.asarray(v))


@pytest.mark.parametrize("m", [Pursuit(), ConstantVelocity(), MarkovModel(cell_size=50.0),
                               KNNFlow(), KNNVelocityFlow(), SingleTrajectoryGP()])
def test_protocol_and_shapes(m) -> None:
    assert isinstance(m, MotionModel)
    assert m.fit([_line()]) is m
    p = m.predict(_line(), H)
    assert p.mean.shape == (4, 2)
    assert p.cov is None or p.cov.shape == (4, 2, 2)
    np.testing.assert_allclose(p.mean[0], _line().xy[-1], atol=1e-9)


def test_pursuit_returns_last_point() -> None:
    tr = _line()
    p = Pursuit().fit([]).predict(tr, H)
    np.testing.assert_array_equal(p.mean, np.repeat(tr.xy[-1:], 4, 0))


def test_cv_extrapolates_straight_line_exactly_and_cov_grows() -> None:
    tr = _line()
    hist = tr.until(tr.t[6])
    p = ConstantVelocity().predict(hist, tr.t[7:] - hist.t[-1])
    np.testing.assert_allclose(p.mean, tr.xy[7:], atol=1e-9)
    assert p.cov is None  # no training data → no covariance
    rng = np.random.default_rng(0)
    noisy = [Trajectory(str(i), np.arange(30) * 10.0,
                        np.cumsum(rng.normal(0, 3, (30, 2)), 0) + np.arange(30)[:, None] * 5)
             for i in range(5)]
    p = ConstantVelocity().fit(noisy).predict(noisy[0], np.array([10.0, 60.0, 300.0]))
    var = p.cov[:, 0, 0]
    assert np.all(np.diff(var) > 0)


def test_last_velocity_and_integration() -> None:
    np.testing.assert_allclose(last_velocity(_line()), [2.0, -1.0])
    x = integrate_flow(lambda x, v: np.array([1.0, 0.0]), np.zeros(2), np.zeros(2),
                       np.array([0.0, 5.0, 12.5]), step_s=2.0)
    np.testing.assert_allclose(x, [[0, 0], [5, 0], [12.5, 0]])


def test_markov_without_data_stays_put() -> None:
    tr = _line()
    p = MarkovModel(cell_size=20.0).fit([]).predict(tr, H)
    np.testing.assert_allclose(p.mean, np.repeat(tr.xy[-1:], 4, 0))
    assert np.all(np.linalg.eigvalsh(p.cov) > 0)


def test_markov_learns_a_flow_and_spreads() -> None:
    # training: eastward motion at 5 m/s on y≈0, sampled every 10 s
    train = [Trajectory(str(i), np.arange(40) * 10.0,
                        np.column_stack([np.arange(40) * 50.0, np.full(40, 3.0 * i)]))
             for i in range(5)]
    m = MarkovModel(cell_size=50.0, self_transition_prior=0.1).fit(train)
    hist = Trajectory("h", [0.0, 10.0], [[500.0, 5.0], [550.0, 5.0]])
    p = m.predict(hist, np.array([100.0, 200.0]))
    # 10 steps of ≈ one cell each → ≈ 500 m east (the self prior slows it slightly)
    assert 400 < p.mean[0, 0] - 550 < 510 and abs(p.mean[0, 1] - 5) < 30
    assert p.mean[1, 0] > p.mean[0, 0]
    assert p.cov[1, 0, 0] > p.cov[0, 0, 0]
    # stronger self-transition prior → slower predicted motion
    slow = MarkovModel(cell_size=50.0, self_transition_prior=5.0).fit(train)
    assert slow.predict(hist, np.array([100.0])).mean[0, 0] < p.mean[0, 0] - 50
    assert MarkovModel(n_cells=20).fit(train).cell_size_ > MarkovModel(n_cells=60).fit(
        train).cell_size_


def _two_way_lane(n_each=6) -> list[Trajectory]:
    """A shared lane along y≈0, half the vessels go east and half go west at 5 m/s."""
    out = []
    t = np.arange(60) * 20.0
    for i in range(n_each):
        y = 2.0 * i
        out.append(Trajectory(f"e{i}", t, np.column_stack([t * 5.0, np.full(60, y)])))
        out.append(Trajectory(f"w{i}", t, np.column_stack([6000 - t * 5.0, np.full(60, -y)])))
    return out


def test_knnv_separates_two_way_lanes_where_knn_cancels() -> None:
    train = _two_way_lane()
    hist = Trajectory("q", [0.0, 20.0, 40.0], [[2000.0, 1.0], [2100.0, 1.0], [2200.0, 1.0]])
    h = np.array([300.0])
    knn = KNNFlow(k=10).fit(train).predict(hist, h).mean[0]
    knnv = KNNVelocityFlow(k=10, velocity_weight=60.0).fit(train).predict(hist, h).mean[0]
    truth = np.array([2200.0 + 1500.0, 1.0])
    assert np.linalg.norm(knnv - truth) < 50.0
    assert np.linalg.norm(knn - truth) > 500.0  # opposite derivatives average out
    # and the westbound query goes west
    west = Trajectory("w", [0.0, 20.0, 40.0], [[4000.0, 0.0], [3900.0, 0.0], [3800.0, 0.0]])
    pw = KNNVelocityFlow(k=10).fit(train).predict(west, h).mean[0]
    assert np.linalg.norm(pw - [2300.0, 0.0]) < 50.0


def test_knn_online_equals_batch() -> None:
    train = _two_way_lane(2)
    a = KNNFlow(k=3).fit(train)
    b = KNNFlow(k=3)
    for tr in train:
        b.add_trajectory(tr)
    hist = _line(x0=(1000.0, 0.0))
    np.testing.assert_allclose(a.predict(hist, H).mean, b.predict(hist, H).mean)


def test_single_gp_follows_own_motion_and_ignores_training() -> None:
    tr = _line(v=(3.0, 0.0), n=20)
    m = SingleTrajectoryGP()
    p1 = m.fit([]).predict(tr, np.array([10.0, 30.0]))
    p2 = m.fit(_two_way_lane(1)).predict(tr, np.array([10.0, 30.0]))
    np.testing.assert_allclose(p1.mean, p2.mean)
    np.testing.assert_allclose(p1.mean[0], tr.xy[-1] + [30.0, 0.0], atol=3.0)
    assert p1.cov[1, 0, 0] > p1.cov[0, 0, 0] > 0


def test_gradient_of_single_gp_lml() -> None:
    from scipy.optimize import check_grad

    from ground.motion.baselines.single_gp import _neg_lml

    rng = np.random.default_rng(0)
    x = rng.normal(size=(12, 2)) * 50
    y = np.sin(x[:, 0] / 40) + 0.1 * rng.normal(size=12)
    th = np.log([1.0, 0.2, 30.0, 40.0])
    err = check_grad(lambda t: _neg_lml(t, x, y)[0], lambda t: _neg_lml(t, x, y)[1], th)
    assert err < 1e-4 * (1 + np.linalg.norm(_neg_lml(th, x, y)[1]))


@pytest.mark.parametrize("bad", [lambda: KNNFlow(k=0), lambda: MarkovModel(cell_size=-1),
                                 lambda: MarkovModel(self_transition_prior=0),
                                 lambda: ConstantVelocity(n_points=1),
                                 lambda: KNNVelocityFlow(velocity_weight=-1)])
def test_config_validated(bad) -> None:
    with pytest.raises(ValueError):
        bad()


def test_single_gp_ellipses_cover_a_persistent_velocity_offset() -> None:
    """The target's deviation from its fitted flow persists (variance t² σ_n²): tracks whose
    future keeps a velocity offset as large as their noisy derivatives' scatter are inside
    the 95 % ellipse about as often as promised (independent step errors would give
    variance t Δt σ_n² and far too small ellipses)."""
    rng = np.random.default_rng(5)
    m = SingleTrajectoryGP()
    h = np.array([200.0])
    inside = 0
    n_tracks = 60
    for k in range(n_tracks):
        v = np.array([3.0, 1.0])
        t = np.arange(25) * 10.0
        vel = v + rng.normal(0, 0.3, (25, 2))          # derivative scatter σ = 0.3 m/s
        xy = np.vstack([[0.0, 0.0], np.cumsum(vel[:-1] * 10.0, axis=0)])
        hist = Trajectory(f"t{k}", t, xy)
        truth = xy[-1] + h[0] * (v + rng.normal(0, 0.3, 2))
        p = m.predict(hist, h)
        d = truth - p.mean[0]
        inside += float(d @ np.linalg.solve(p.cov[0], d)) <= 5.991
    assert inside / n_tracks > 0.8

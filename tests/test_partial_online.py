"""Online Algorithm 2: completions are latent variables, redrawn at every refit sweep."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ground.motion.dpgp import DPGP
from ground.motion.partial import PartialTrajectory, add_partial, refit_partial
from kestrel.tracks.trajectory import Trajectory

T = 10.0 * np.arange(9)            # 9 fixes, 10 s apart
GAP = slice(3, 6)                  # the partial trip's unseen fixes
NORTH = {"n0", "n1", "n2"}


def _trip(tid: str, start: tuple[float, float], v: tuple[float, float],
          rng: np.random.Generator) -> Trajectory:
    xy = np.asarray(start) + T[:, None] * np.asarray(v) + rng.normal(0.0, 1.0, (len(T), 2))
    return Trajectory(tid, T, xy)


@pytest.fixture(scope="module")
def fitted() -> DPGP:
    """Two patterns far apart: north along x ≈ 0 ("n*") and east along y ≈ 1500 ("e*")."""
    rng = np.random.default_rng(0)
    north = [_trip(f"n{k}", (5.0 * k, 0.0), (0.0, 5.0), rng) for k in range(3)]
    east = [_trip(f"e{k}", (0.0, 1500.0 + 5.0 * k), (5.0, 0.0), rng) for k in range(3)]
    return DPGP.from_preset("mission", {"sampler.n_sweeps": 2, "sampler.refit_every": 0},
                            random_state=1).fit(north + east)


def _partial_north() -> PartialTrajectory:
    """A northward trip seen at its first and last three fixes; the observer was far away."""
    tr = _trip("p", (2.0, 0.0), (0.0, 5.0), np.random.default_rng(5))
    seen = np.ones(len(T), bool)
    seen[GAP] = False
    return PartialTrajectory(Trajectory("p", T, tr.xy, seen), np.full((len(T), 2), 1e5), 10.0)


def _pattern_of(model: DPGP, tid: str) -> set[str]:
    """Track ids sharing ``tid``'s pattern."""
    z = model.assignments_
    i = model.track_ids_.index(tid)
    return {model.track_ids_[k] for k in np.flatnonzero(z == z[i])}


def test_frozen_completion_pins_a_trip_and_the_resampled_one_moves(fitted: DPGP) -> None:
    """A completion drawn where the model knew nothing: a ±150 m zigzag (derivatives of
    ±30 m/s, the prior's variance drawn step by step). Under the north pattern its tuples
    have a likelihood of order exp(−10⁴), so frozen, the trip stays in a pattern of its
    own however many sweeps run; redrawn by the blocked step of Algorithm 2 (pattern from
    the observed fixes, then the gap from that pattern), it joins the north trips."""
    pt = _partial_north()
    garbage = pt.trajectory.xy.copy()
    garbage[GAP, 0] += 150.0 * (-1.0) ** np.arange(GAP.stop - GAP.start)
    model = fitted.snapshot().add_trajectory(Trajectory("p", T, garbage))
    model.partial_tracks_ = {model.track_ids_.index("p"): pt}

    frozen = model.snapshot()
    for _ in range(4):
        frozen.sweep()
        assert _pattern_of(frozen, "p") == {"p"}

    refit_partial(model)
    assert NORTH <= _pattern_of(model, "p")
    assert not any(t.startswith("e") for t in _pattern_of(model, "p"))
    i = model.track_ids_.index("p")
    assert np.abs(model.state_.Y[i]).max() < 15.0    # the zigzag is gone from its tuples


def test_add_partial_keeps_partial_tracks_and_refits_on_schedule(fitted: DPGP,
                                                                 monkeypatch) -> None:
    """add_partial keeps each partial track (observed span) by its model index and runs the
    model's scheduled refit itself, with the completions redrawn."""
    import ground.motion.partial as partial

    model = fitted.snapshot()
    model.sampler = dataclasses.replace(model.sampler, refit_every=8)
    calls: list[int] = []
    real = partial.refit_partial
    monkeypatch.setattr(partial, "refit_partial",
                        lambda m, max_tries=50: calls.append(m.state_.n_trajectories)
                        or real(m, max_tries))
    add_partial(model, _partial_north())
    assert calls == []                                  # 7 trajectories: no refit due
    pt2 = PartialTrajectory(Trajectory("q", T, _partial_north().trajectory.xy,
                                       _partial_north().trajectory.observed),
                            np.full((len(T), 2), 1e5), 10.0)
    add_partial(model, pt2)
    assert calls == [8]                                 # the 8th: refit, ours
    assert sorted(model.partial_tracks_) == [6, 7]
    assert model.partial_tracks_[7].trajectory.track_id == "q"
    assert NORTH | {"p", "q"} <= _pattern_of(model, "p")

"""Flow tuples of partially observed tracks (ground.motion.dpgp.tuples)."""

from __future__ import annotations

import numpy as np

from ground.motion.dpgp.tuples import observed_runs, prepare
from kestrel.tracks.trajectory import Trajectory


def _corner() -> Trajectory:
    """East at 5 m/s for 10 fixes, then north at 5 m/s; the fixes around the corner unseen."""
    t = np.arange(20) * 2.0
    xy = np.where(t[:, None] < 20.0, np.c_[5.0 * t, 0 * t],
                  np.c_[100.0 + 0 * t, 5.0 * (t - 20.0)])
    seen = np.ones(20, bool)
    seen[7:13] = False
    return Trajectory("c", t, xy, seen)


def test_no_tuple_spans_an_unobserved_gap() -> None:
    tr = _corner()
    runs = observed_runs(tr)
    assert [len(r) for r in runs] == [7, 7]
    X, Y = prepare(tr, None)
    assert len(X) == 6 + 6
    speeds = np.linalg.norm(Y, axis=1)
    np.testing.assert_allclose(speeds, 5.0)
    # every derivative is due east or due north: no diagonal chord across the corner
    assert np.all(np.isclose(Y[:, 0], 0.0) | np.isclose(Y[:, 1], 0.0))
    Xr, Yr = prepare(tr, 1.0)                        # resampled run by run
    assert len(Xr) == 12 + 12
    assert np.all(np.isclose(Yr[:, 0], 0.0) | np.isclose(Yr[:, 1], 0.0))


def test_a_fully_observed_track_is_unchanged() -> None:
    tr = _corner()
    full = Trajectory("c", tr.t, tr.xy)
    X, Y = prepare(full, None)
    X0, Y0 = full.derivatives()
    np.testing.assert_array_equal(X, X0)
    np.testing.assert_array_equal(Y, Y0)
    assert observed_runs(full) == [full]

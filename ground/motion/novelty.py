"""Novel-route test sets: test trips that start or end where no training trip goes.

A learned-pattern model is tested on targets its patterns cannot explain by keeping the test
trips whose first or last fix is farther than ``radius`` metres from every fix of every
training trip ("a terminal no training trip touches"). The radius is kestrel's choice (the
thesis has no such test); it is recorded wherever a result uses it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from kestrel.tracks.trajectory import Trajectory


def novel_routes(train: Sequence[Trajectory], test: Sequence[Trajectory],
                 radius: float) -> list[Trajectory]:
    """The trips of ``test`` whose start or end is more than ``radius`` metres from every
    training fix (nearest-neighbour query on a k-d tree of all training fixes, O(N log N))."""
    if not radius > 0:
        raise ValueError("radius must be > 0")
    pts = [np.asarray(t.xy, float) for t in train if len(t.xy)]
    if not pts:
        return [t for t in test if len(t.xy)]
    tree = cKDTree(np.vstack(pts))
    out = []
    for t in test:
        if len(t.xy) == 0:
            continue
        ends = np.asarray(t.xy, float)[[0, -1]]
        d, _ = tree.query(ends)
        if float(np.max(d)) > radius:
            out.append(t)
    return out

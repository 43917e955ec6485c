"""The resampling step Δt chosen from the data (``DPGP(dt="auto")``, the default).

A flow tuple is ``(x_t, Δx_t / Δt)`` (§3.1.1); the thesis down-sampled its taxi traces to one
reading a minute, and its footnote 3 makes Δt a modelling scale. Kestrel's rule (the thesis
gives none):

- **fixes without gaps** (at most ``GAP_FRACTION`` = 5 % of the sampling intervals longer
  than ``GAP`` = 1.5 × the median interval; the simulators' tracks, with a jitter of ±25 %
  and no gaps): the tuples share nearly one Δt and are used as they come (``None``: no
  resampling; prediction integrates with the median interval);
- **fixes with gaps** (AIS: a fix every minute or so, and 14 % of the intervals of the
  New York Harbor training days longer than 1.5 × the median): every
  observed run is resampled to a third of the median interval, rounded down to 1, 2 or
  5 × 10ᵏ s. A tuple from a raw fix stands for the whole chord to the next fix; at a third
  of the interval each chord gives tuples spread along it, all with one Δt, and prediction
  integrates in steps a third as long. The fraction is kestrel's choice, matched to the step
  chosen on a held-out day of New York Harbor AIS (docs/results/ch3.md, "Choosing the
  step"), where a third of the 69 s median (20 s) beat raw fixes and 30 s, and 10 s was
  worse.

The chosen step is a learned attribute (``DPGPState.resample_dt``), written to the model file
and to every results JSON; ``dt=`` a number overrides it and ``dt=None`` keeps raw fixes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ground.motion.dpgp.tuples import observed_runs
from kestrel.tracks.trajectory import Trajectory

AUTO = "auto"          # the ``dt`` value that asks for this rule
GAP = 1.5              # an interval longer than GAP × the median one is a gap
GAP_FRACTION = 0.05    # fixes with more gaps than this fraction of the intervals: resample
FRACTION = 1.0 / 3.0   # resampling step as a fraction of the median interval
MIN_INTERVALS = 10     # fewer sampling intervals than this: keep raw fixes


def nice_floor(x: float) -> float:
    """The largest of 1, 2, 5 × 10ᵏ not above ``x > 0``."""
    k = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0 ** k <= x * (1 + 1e-12):
            return m * 10.0 ** k
    return 10.0 ** k   # pragma: no cover - m = 1 always qualifies


def sampling_intervals(trajectories: Sequence[Trajectory]) -> np.ndarray:
    """Intervals between consecutive observed fixes of every run (positive ones only)."""
    parts = [np.diff(r.t) for tr in trajectories for r in observed_runs(tr) if len(r) > 1]
    d = np.concatenate(parts) if parts else np.zeros(0)
    return d[d > 0]


def choose_dt(trajectories: Sequence[Trajectory]) -> float | None:
    """The module docstring's rule: ``None`` (raw fixes) for fixes without gaps or too few
    fixes, else a third of the median interval rounded down to 1, 2 or 5 × 10ᵏ seconds."""
    d = sampling_intervals(trajectories)
    if len(d) < MIN_INTERVALS:
        return None
    med = float(np.median(d))
    if float(np.mean(d > GAP * med)) <= GAP_FRACTION:
        return None
    return nice_floor(FRACTION * med)

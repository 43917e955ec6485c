"""MFMC benchmark: one evaluation with p = 10, T = 500 over 1.25 M transitions (target < 1 s).

Data: 2,500 episodes × 500 steps of the uniformly random policy on the mountain-car rig from
the thesis's start (the random car never reaches the goal, so exactly 1.25 M transitions; the
thesis's size for Fig. 5-3a). Measures, wall and process CPU time:

1. building the k-d trees (once per data set, shared by every policy RBMS scores);
2. one evaluation (p = 10 stitched episodes of T = 500) of an energy-pumping policy;
3. the baseline measured in the same run: the same nearest-unused search as a brute-force
   scan of all transitions per step (numpy, no tree) for the first 20 steps, extrapolated;
4. how the cost grows with |D|: evaluation time at 1/8, 1/4, 1/2 and all of the data.

Run: ``.venv/bin/python benchmarks/bench_mfmc.py``
"""

from __future__ import annotations

import time

import numpy as np

from firmware_sim.rigs import mountain_car as mc
from ground.batch.mfmc import MFMC
from harness.experiments.ch5_data import collect_batch, random_discrete


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def energy(states: np.ndarray) -> np.ndarray:
    return (states[:, 1] > 0).astype(int)


def brute_force_steps(data, starts, steps: int) -> float:
    """Seconds for ``steps`` steps of p episodes by scanning all transitions (the baseline)."""
    scale = 1.0 / (data.observations.max(0) - data.observations.min(0))
    pts = data.observations * scale
    used = np.zeros(len(data), bool)
    s = starts.copy()
    t0 = time.perf_counter()
    for _ in range(steps):
        a = energy(s)
        for n in range(len(s)):
            d = np.abs(pts - s[n] * scale).sum(1)
            d[(data.actions != a[n]) | used] = np.inf
            i = int(np.argmin(d))
            used[i] = True
            s[n] = data.next_observations[i]
    return time.perf_counter() - t0


def main() -> None:
    p = mc.MountainCarParams(rock_c=0.005)
    dyn = mc.dynamics(p)
    data = collect_batch(dyn, random_discrete(2), 2500, 500, 0, discrete=True)
    starts = mc.reset_batch(p, 10, np.random.default_rng(1))
    print(f"data: {len(data):,} transitions")
    mf, wb, cb = _timed(lambda: MFMC(data, 10, 500))
    print(f"build k-d trees: wall {wb:.2f} s, cpu {cb:.2f} s")
    est, we, ce = _timed(lambda: mf.evaluate(energy, starts))
    print(f"evaluate p=10 T=500: wall {we:.3f} s, cpu {ce:.3f} s "
          f"(V = {est.value:.1f}, target < 1 s)")
    brute = brute_force_steps(data, starts, 20) * 500 / 20
    print(f"baseline brute-force scan (20 steps, extrapolated to 500): {brute:.1f} s; "
          f"ratio baseline / k-d tree = {brute / we:.0f}x")
    print("growth with |D| (evaluation only):")
    for frac in (8, 4, 2, 1):
        sub = data.first_episodes(2500 // frac)
        m = MFMC(sub, 10, 500)
        _, w, c = _timed(lambda m=m: m.evaluate(energy, starts))
        print(f"  |D| = {len(sub):>9,}: wall {w:.3f} s, cpu {c:.3f} s")


if __name__ == "__main__":
    main()

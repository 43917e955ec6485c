"""Benchmark: DP cooling-behaviour training on a 13-pack stand and the per-cycle tracker update.

    .venv/bin/python benchmarks/bench_health_train.py [--data DIR] [--packs 13] [--seed 0]

Data: ``--data DIR`` (a stand written by ``firmware-sim charger --out-dir DIR``), otherwise the
simulator ``firmware_sim.charger.dataset.simulate_stand`` if it is importable, otherwise the
synthetic generative model of ``onboard.health.synthetic``. Prints wall-clock numbers and ratios
against baselines measured in the same run:

* training vs the k-means baseline (k = 50, 10 restarts) fitted on the same cycles;
* the vectorised likelihood matrix (all trajectories × all behaviours, what one Gibbs sweep
  uses) vs a naive per-trajectory, per-behaviour evaluation from the raw samples;
* the tracker update per cycle (classify + filter step) vs the same update with the life-stage
  table built whole at every new age (the previous implementation), the two interleaved cycle
  by cycle on one pack; wall time and this thread's CPU time (``time.thread_time``: what the
  update itself costs on a machine other work shares), and the largest difference of their
  remaining-life distributions.
Also the tracker's state size (what the monitor journals per pack) against the full joint.
Targets: training < 60 s, per-cycle update < 5 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import OrderedDict

import numpy as np

from onboard.health.baselines import KMeansBaseline
from onboard.health.data import load_dataset, remaining_lives
from onboard.health.dpmixture import CoolingBehaviourModel
from onboard.health.life import RemainingLifeTracker
from onboard.health.stages import StageTable


def get_data(args: argparse.Namespace):
    if args.data:
        cyc, _, rem = load_dataset(os.path.join(args.data, "cooling_cycles.csv"),
                                   os.path.join(args.data, "packs.csv"))
        return cyc, rem, f"stand in {args.data}"
    try:
        from firmware_sim.charger.dataset import simulate_stand, write_stand
    except ImportError:
        from onboard.health.synthetic import synthetic_stand

        cyc, packs = synthetic_stand(args.packs, args.seed)
        return cyc, remaining_lives(cyc, packs), "synthetic generative model"
    t0 = time.perf_counter()
    rows, packs = simulate_stand(args.packs, args.seed)
    with tempfile.TemporaryDirectory() as d:
        cp, pp = write_stand(d, rows, packs)
        cyc, _, rem = load_dataset(cp, pp)
    print(f"simulated {args.packs}-pack stand (seed {args.seed}) in "
          f"{time.perf_counter() - t0:.1f} s")
    return cyc, rem, "firmware_sim.charger simulator"


def naive_loglik(model: CoolingBehaviourModel, cycles, n_traj: int) -> np.ndarray:
    """Per-trajectory, per-behaviour log-likelihood from the raw samples (reference loop)."""
    p = model.params_
    grid = model.prior.grid
    out = np.empty((n_traj, model.n_behaviours_))
    for i, c in enumerate(cycles[:n_traj]):
        tn, vn, en = model.norm_.apply(c.t, c.v, c.e)
        for j in range(model.n_behaviours_):
            mv = p["b0"][j] + p["c"][j] * np.exp(grid[p["g"][j]] * tn)
            me = np.polyval(p["d"][j][::-1], tn)
            out[i, j] = (0.5 * len(tn) * np.log(p["s_v"][j] / (2 * np.pi))
                         - 0.5 * p["s_v"][j] * np.sum((vn - mv) ** 2)
                         + 0.5 * len(tn) * np.log(p["s_e"][j] / (2 * np.pi))
                         - 0.5 * p["s_e"][j] * np.sum((en - me) ** 2))
    return out


class WholeTables:
    """Baseline life-stage table: q(j | l, c) built whole (all M+1 behaviours) at each new age
    and the last four kept, as before the table computed rows on demand."""

    def __init__(self, st: StageTable) -> None:
        self.st = st
        self.cache: OrderedDict[int, np.ndarray] = OrderedDict()

    def at(self, cycle: int) -> np.ndarray:
        st = self.st
        key = int(round(max(float(cycle), 0.0) / st.age_step))
        if key not in self.cache:
            c = key * st.age_step
            near = np.abs(c - st._pair_age) <= 5 * st.sigma_age
            wi = np.exp(-0.5 * ((c - st._pair_age) / st.sigma_age) ** 2)
            joint = np.empty((st.n_behaviours + 1, st.size))
            joint[:-1] = st._by_behaviour(near, wi[near]) + st._floor
            joint[-1] = joint[:-1].sum(axis=0) * (st.alpha / st._n)
            joint += 1e-300
            self.cache[key] = joint / joint.sum(axis=0, keepdims=True)
            while len(self.cache) > 4:
                self.cache.popitem(last=False)
        return self.cache[key]


def time_trackers(model: CoolingBehaviourModel, cycles) -> tuple[RemainingLifeTracker, dict]:
    """Per-cycle (wall, CPU) ms of the tracker and of the whole-table baseline, interleaved."""
    tracker, base = RemainingLifeTracker(model), RemainingLifeTracker(model)
    base._stages = WholeTables(StageTable.of(model))  # the previous implementation
    out: dict[str, list[tuple[float, float]]] = {"new": [], "base": []}
    diff = 0.0
    for c in cycles:
        for name, tr in (("new", tracker), ("base", base)):
            t0, c0 = time.perf_counter(), time.thread_time()
            tr.update(c.t, c.v, c.e, c.cycle)
            out[name].append((time.perf_counter() - t0, time.thread_time() - c0))
        diff = max(diff, float(np.abs(tracker.pmf - base.pmf).max()))
    return tracker, {k: np.array(v) * 1e3 for k, v in out.items()} | {"diff": diff}


def _pcts(x: np.ndarray) -> str:
    return f"median {np.median(x):.2f} ms, p99 {np.percentile(x, 99):.2f} ms"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data")
    ap.add_argument("--packs", type=int, default=13)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sweeps", type=int, default=30)
    args = ap.parse_args()
    cycles, rem, source = get_data(args)
    n_samples = sum(len(c.t) for c in cycles)
    print(f"data: {source}: {len({c.pack_id for c in cycles})} packs, {len(cycles)} cycles, "
          f"{n_samples} samples; {os.cpu_count()} CPUs")

    t0 = time.perf_counter()
    model = CoolingBehaviourModel(n_sweeps=args.sweeps, random_state=args.seed).fit(cycles, rem)
    t_train = time.perf_counter() - t0
    print(f"DP training ({args.sweeps} sweeps): {t_train:.2f} s -> {model.n_behaviours_} "
          f"behaviours, alpha={model.alpha_:.3g}   [target < 60 s]")

    t0 = time.perf_counter()
    KMeansBaseline(50, random_state=0).fit(cycles, rem)
    t_km = time.perf_counter() - t0
    print(f"baseline k-means fit (k=50, 10 restarts, incl. curve features): {t_km:.2f} s; "
          f"DP/k-means time ratio {t_train / t_km:.1f}")

    st = model.stats_for(cycles)
    reps = 5
    t0 = time.perf_counter()
    for _ in range(reps):
        ll = model.log_likelihood(st)
    t_vec = (time.perf_counter() - t0) / reps
    n_naive = min(300, len(cycles))
    t0 = time.perf_counter()
    ll_naive = naive_loglik(model, cycles, n_naive)
    t_naive = (time.perf_counter() - t0) * len(cycles) / n_naive
    err = float(np.max(np.abs(ll[:n_naive] - ll_naive) / np.maximum(1.0, np.abs(ll_naive))))
    print(f"likelihood matrix {len(cycles)}x{model.n_behaviours_}: vectorised {t_vec * 1e3:.1f} ms"
          f", naive loop {t_naive * 1e3:.0f} ms (extrapolated from {n_naive} rows); speed-up "
          f"{t_naive / t_vec:.0f}x; max rel. difference {err:.1e}")

    pack = sorted({c.pack_id for c in cycles})[0]
    mine = [c for c in cycles if c.pack_id == pack]
    tracker, tt = time_trackers(model, mine)
    times_ms = tt["new"][:, 0]
    print(f"tracker update per cycle (classify + filter, pack {pack}, {len(mine)} cycles): "
          f"wall {_pcts(times_ms)}; CPU {_pcts(tt['new'][:, 1])}  [target < 5 ms]")
    print(f"  baseline, whole life-stage table per age: wall {_pcts(tt['base'][:, 0])}; "
          f"CPU {_pcts(tt['base'][:, 1])}; CPU p99 ratio "
          f"{np.percentile(tt['base'][:, 1], 99) / np.percentile(tt['new'][:, 1], 99):.2f}x; "
          f"largest pmf difference {tt['diff']:.1e}")
    state = json.dumps(tracker.to_state())
    dense = json.dumps(tracker.joint.tolist())
    print(f"tracker state: {len(state) / 1e3:.1f} KB JSON (the joint on its support); the full "
          f"(M+1) x G joint as JSON lists {len(dense) / 1e3:.0f} KB; ratio "
          f"{len(dense) / len(state):.0f}x")
    t0 = time.perf_counter()
    StageTable(*StageTable.of(model).members(), n_behaviours=model.n_behaviours_,
               alpha=model.alpha_, size=len(model.life_grid_), sigma_l=model.sigma_l)
    print(f"life-stage table (once per model, shared by the packs' trackers): "
          f"{time.perf_counter() - t0:.2f} s")
    ok = t_train < 60 and np.median(times_ms) < 5
    print("targets met" if ok else "TARGETS NOT MET")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

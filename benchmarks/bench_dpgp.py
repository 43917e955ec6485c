"""DPGP benchmarks: every number is printed next to a baseline measured in the
same run.

    .venv/bin/python benchmarks/bench_dpgp.py [--quick]

1. One pattern's hyperparameter fit vs scikit-learn GaussianProcessRegressor with the same
   kernel (ConstantKernel·RBF(anisotropic) + WhiteKernel, same number of optimiser starts,
   same jitter), per output: wall time and log marginal likelihood.
2. A full Gibbs sweep over 500 BLOCKS trajectories (~30 points each); target < 10 s.
3. Assigning one new trajectory (``add_trajectory`` without refit); target < 50 ms.
4. A 20-step moment-matched propagation / prediction; target < 5 ms; baselines the
   per-pattern loop (one ``propagate_pattern`` per mixture component, the pre-batching path)
   and the sampling predictor of Joseph et al. 2010 (200 samples).
5. Cost growth: one sweep at several N with N_max = 10 vs the exact likelihood
   (no N_max, no thinning), and with twice the points per trajectory.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings

import numpy as np

from firmware_sim.world.scenarios import get_scenario
from ground.motion.dpgp import DPGP
from ground.motion.dpgp.prediction import components
from ground.motion.gp import FlowFieldGP, log_marginal_likelihood
from ground.motion.gp_threads import blas_single_thread
from ground.motion.moment_matching import mix_gaussians, propagate_pattern

CPU: dict[str, float] = {}


def timeit(fn, repeat: int = 1, key: str | None = None) -> tuple[float, object]:
    """Best wall time of ``repeat`` calls; the best process CPU time goes to CPU[key]
    (on a shared, loaded machine wall time overstates the cost)."""
    best, out, cpu = np.inf, None, np.inf
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        w = time.perf_counter() - t
        best, cpu = min(best, w), min(cpu, time.process_time() - c)
    if key:
        CPU[key] = cpu
    return best, out


def bench_hyperfit(trajs) -> None:
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    X = np.concatenate([tr.derivatives()[0] for tr in trajs[:10]])
    Y = np.concatenate([tr.derivatives()[1] for tr in trajs[:10]])
    print(f"\n[1] hyperparameter fit, one pattern: {len(X)} points, 2 outputs, 2 starts each")
    with blas_single_thread():
        t_ours, gp = timeit(lambda: FlowFieldGP(n_restarts=2).fit(X, Y), repeat=2)
        lml_ours = [log_marginal_likelihood(np.log(gp.hyperparameters_[d]), X, Y[:, d])
                    for d in range(2)]

        def sk():
            out = []
            for d in range(2):
                k = (ConstantKernel(1.0, (1e-5, 1e5)) * RBF([100.0, 100.0], (1e-3, 1e6))
                     + WhiteKernel(0.1, (1e-8, 1e3)))
                r = GaussianProcessRegressor(k, alpha=1e-8, n_restarts_optimizer=1,
                                             random_state=0).fit(X, Y[:, d])
                out.append(r)
            return out

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t_sk, regs = timeit(sk, repeat=2)
    lml_sk = [r.log_marginal_likelihood_value_ for r in regs]
    print(f"  kestrel FlowFieldGP : {t_ours * 1e3:8.1f} ms   log ML per output "
          f"{lml_ours[0]:.2f}, {lml_ours[1]:.2f}")
    print(f"  sklearn GPR         : {t_sk * 1e3:8.1f} ms   log ML per output "
          f"{lml_sk[0]:.2f}, {lml_sk[1]:.2f}")
    print(f"  time ratio sklearn/kestrel = {t_sk / t_ours:.2f}x; "
          f"log ML difference kestrel − sklearn = "
          f"{lml_ours[0] - lml_sk[0]:+.2e}, {lml_ours[1] - lml_sk[1]:+.2e}")


def sweep_time(trajs, n_max: int, cap: int, seed: int = 0) -> tuple[float, int]:
    m = DPGP.from_preset("default", {"sampler.n_sweeps": 0, "approximations.n_max": n_max,
                                     "approximations.max_cond_points": cap},
                         random_state=seed).fit(trajs)
    with blas_single_thread():
        t, _ = timeit(m.sweep)
    return t, m.n_patterns_


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (smoke run)")
    args = ap.parse_args()
    blocks = get_scenario("blocks")
    n_big = 100 if args.quick else 500
    trajs, _ = blocks.generate(n_big + 20, seed=1)
    train, new = trajs[:n_big], trajs[n_big:]
    print(f"BLOCKS: {n_big} training trajectories, "
          f"{np.mean([len(t) for t in train]):.1f} points on average")

    bench_hyperfit(train)

    print(f"\n[2] full Gibbs sweep over {n_big} trajectories (N_max = 10)")
    t0 = time.perf_counter()
    m = DPGP.from_preset("default", {"sampler.n_sweeps": 0, "sampler.refit_every": 0},
                         random_state=0).fit(train)
    t_seq = time.perf_counter() - t0
    with blas_single_thread():
        t_sweep, _ = timeit(m.sweep, key="sweep")
    print(f"  sequential (online) pass: {t_seq:.2f} s; one sweep: {t_sweep:.2f} s wall, "
          f"{CPU['sweep']:.2f} s CPU (target < 10 s); patterns {m.n_patterns_}")

    print("\n[3] assigning one new trajectory (add_trajectory, no refit)")
    ts, cs = [], []
    for tr in new:
        t, c = time.perf_counter(), time.process_time()
        m.add_trajectory(tr)
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    print(f"  median {np.median(ts) * 1e3:.1f} ms wall / {np.median(cs) * 1e3:.1f} ms CPU, "
          f"max {np.max(ts) * 1e3:.1f} ms (a pattern reaching a power-of-two size refits its "
          f"hyperparameters) (target < 50 ms) over {len(ts)} trajectories, "
          f"K = {m.n_patterns_}")

    print("\n[4] 20-step moment-matched prediction (CPU ms, single-threaded BLAS)")
    hist = new[0].until(new[0].t[8])
    post = m.pattern_posterior(hist)
    x0 = hist.xy[-1]
    K = m.n_patterns_
    mp = np.eye(len(post))[int(np.argmax(post))]
    top3 = np.zeros(K)
    top3[np.argsort(post[:K])[::-1][:3]] = [0.5, 0.3, 0.2]
    hz = m.dt_ * np.arange(1, 21)

    def per_pattern(w):
        """Baseline: the per-component loop (same maths, no stacking)."""
        comps = components(m.settings(), m.state_, w)
        dts = np.full(20, m.dt_)
        e2 = (np.cumsum(dts) ** 2)[:, None, None]
        out = [propagate_pattern(x0, np.eye(2), s, dts, include_noise=False) for _, s in comps]
        cs = [c + e2 * np.diag(s.hyp[:, 1] ** 2)[None]
              for (_, s), (_, c) in zip(comps, out, strict=True)]
        return mix_gaussians(np.array([c[0] for c in comps]), np.stack([o[0] for o in out]),
                             np.stack(cs))

    rows = [("MAP pattern", mp), ("3 weighted patterns", top3),
            ("posterior weights", post), ("DP prior weights", None)]
    print("  weights               comps   per-pattern   batched   ratio   (target < 5 ms)")
    with blas_single_thread():
        for name, w in rows:
            m.propagate(x0, np.eye(2), w, m.dt_, 20)            # warm the caches
            nc = len(components(m.settings(), m.state_, w))
            timeit(lambda w=w: per_pattern(w), 20, "base")
            timeit(lambda w=w: m.propagate(x0, np.eye(2), w, m.dt_, 20), 20, "new")
            print(f"  {name:20s}  {nc:5d}   {CPU['base'] * 1e3:8.2f} ms  {CPU['new'] * 1e3:7.2f} ms"
                  f"  {CPU['base'] / CPU['new']:5.1f}x")
        timeit(lambda: m.predict(hist, hz), 5, "pred_near")
        timeit(lambda: m.predict_samples(hist, hz, n_samples=200, random_state=0), 3, "samp")
    print(f"  predict() incl. classification: {CPU['pred_near'] * 1e3:6.2f} ms (supports of "
          f"the N_max nearest members built per call)")
    print(f"  sampling reference, 200 paths : {CPU['samp'] * 1e3:6.2f} ms")

    print("\n[5] cost growth of one sweep (N_max = 10 vs exact, no N_max / no thinning)")
    sizes = [25, 50, 100] if args.quick else [50, 100, 200, 400]
    print("   N    sweep N_max=10   sweep exact   ratio")
    for n in sizes:
        t_a, _ = sweep_time(train[:n], 10, 300)
        if n <= (100 if args.quick else 200):
            t_b, _ = sweep_time(train[:n], 10 ** 9, 10 ** 9)
            print(f"  {n:4d}  {t_a:10.2f} s   {t_b:10.2f} s   {t_b / t_a:5.1f}x")
        else:
            print(f"  {n:4d}  {t_a:10.2f} s   (exact skipped: too slow)")
    dense = dataclasses.replace(blocks, dt_s=blocks.dt_s / 2)
    dtr, _ = dense.generate(sizes[1], seed=1)
    t_d, _ = sweep_time(dtr, 10, 300)
    t_s, _ = sweep_time(train[: sizes[1]], 10, 300)
    print(f"  twice the points per trajectory ({np.mean([len(t) for t in dtr]):.0f} vs "
          f"{np.mean([len(t) for t in train[:sizes[1]]]):.0f}) at N = {sizes[1]}: "
          f"{t_d:.2f} s vs {t_s:.2f} s ({t_d / t_s:.1f}x)")


if __name__ == "__main__":
    main()

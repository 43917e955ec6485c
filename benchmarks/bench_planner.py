"""Planner benchmark: decision time for three targets at depth 3 and 4, lockstep speed.

Measures, on decision problems recorded while flying BLOCKS (three targets, 17 grid moves):

1. the full decision (belief forecasts through the motion model + vectorised forward search)
   with the DPGP predictor (trained on 30 BLOCKS tracks) and the pursuit predictor, depth 3
   and 4, no time budget (so the numbers are the cost of the complete search), p50 / p95;
2. the named baseline: the same expectimax written node by node without vectorisation
   (:func:`ground.planner.search.expectimax_reference`), on the same problems, depth 3 —
   printed as a speed-up ratio;
3. lockstep mission speed (simulated steps per second) with the pursuit planner, against the
   naive-pursuit policy (no search) measured in the same run.

Run: ``.venv/bin/python benchmarks/bench_planner.py [--quick]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from firmware_sim.world.mission_env import MissionEnv
from firmware_sim.world.scenarios import get_scenario
from ground.missions.runner import fly_episode
from ground.planner.policies import geometry_from_config, make_planner
from ground.planner.search import ForwardSearch, expectimax_reference


def record_problems(planner, env, n_episodes: int, max_problems: int):
    """Fly episodes with ``planner``; keep the decision problems met along the way (with
    their real belief forecasts) and the time each forecast took (ms)."""
    problems, forecast_ms = [], []
    orig = planner.decide

    def spy(heli, actions, costs):
        if len(problems) < max_problems:
            t = time.perf_counter()
            pb = planner.problem(heli, actions, costs)
            forecast_ms.append((time.perf_counter() - t) * 1e3)
            if pb.q.sum() > 0 or len(problems) < max_problems // 2:
                problems.append(pb)
        return orig(heli, actions, costs)

    planner.decide = spy
    for e in range(n_episodes):
        fly_episode(env, planner, e)
    planner.decide = orig
    return problems, forecast_ms


def pct(x):
    return np.percentile(x, 50), np.percentile(x, 95)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer problems")
    args = ap.parse_args()
    n_prob = 30 if args.quick else 80

    env = MissionEnv("blocks", seed=11)
    env.reset(0)
    geo = geometry_from_config(env.config)
    print(f"BLOCKS: {env.config.n_targets} targets, {len(env.actions())} actions at the start")

    # -- DPGP predictor trained on 30 tracks -------------------------------------------------
    spec = get_scenario("blocks")
    tracks, _ = spec.generate(30, seed=5)
    t0 = time.perf_counter()
    # flown with the usual anytime budget; the recorded problems carry 4-step forecasts
    dp = make_planner("dpgp", geo, depth=4, budget_ms=80.0)
    dp.predictor.model.fit(tracks)
    dp.predictor.n_learned_ = len(tracks)
    print(f"DPGP fitted on 30 tracks in {time.perf_counter() - t0:.1f} s, "
          f"{dp.n_patterns} patterns")
    pu = make_planner("pursuit", geo, depth=4, budget_ms=80.0)

    rows = {}
    for name, pl in (("dpgp", dp), ("pursuit", pu)):
        probs, fc_ms = record_problems(pl, MissionEnv("blocks", seed=11), 2, n_prob)
        f50, f95 = pct(fc_ms)
        print(f"{name:8s} belief forecasts for the decision (3 targets, 4 steps): "
              f"p50 {f50:.2f} ms, p95 {f95:.2f} ms")
        for depth in (3, 4):
            fs = ForwardSearch(max_depth=depth, max_branches=3, budget_ms=None)
            full, depths = [], []
            n_eval = len(probs) if depth == 3 else min(len(probs), 12 if args.quick else 30)
            for pb, f in list(zip(probs, fc_ms, strict=False))[:n_eval]:
                r = fs.plan(pb)
                full.append(f + r.elapsed_ms)
                depths.append(r.depth)
            p50, p95 = pct(full)
            rows[(name, depth)] = (p50, p95)
            print(f"{name:8s} depth {depth}: decision (forecast + search) p50 {p50:7.2f} ms  "
                  f"p95 {p95:7.2f} ms  (n={len(full)}, depth reached {min(depths)}..{max(depths)})")
        if name == "pursuit":
            # -- baseline: node-by-node expectimax on the same problems ----------------------
            sub = probs[: 5 if args.quick else 10]
            fs = ForwardSearch(max_depth=3, max_branches=3, budget_ms=None)
            tv, tr, agree = [], [], 0
            for pb in sub:
                t = time.perf_counter()
                a = fs.plan(pb)
                tv.append(time.perf_counter() - t)
                t = time.perf_counter()
                ref = expectimax_reference(pb, 3, max_branches=3)
                tr.append(time.perf_counter() - t)
                agree += int(np.allclose(ref, a.q_values, atol=1e-6))
            print(f"baseline node-by-node expectimax, depth 3: median "
                  f"{np.median(tr) * 1e3:.1f} ms vs vectorised {np.median(tv) * 1e3:.2f} ms "
                  f"-> speed-up x{np.median(tr) / np.median(tv):.1f} "
                  f"(same Q-values on {agree}/{len(sub)} problems)")

    # -- lockstep speed -----------------------------------------------------------------------
    n_ep = 3 if args.quick else 10
    speeds = {}
    for name in ("pursuit", "naive"):
        e2 = MissionEnv("blocks", seed=3)
        pl = make_planner(name, geometry_from_config(e2.config), depth=3, budget_ms=80.0)
        t = time.perf_counter()
        steps = sum(fly_episode(e2, pl, e).steps for e in range(n_ep))
        speeds[name] = steps / (time.perf_counter() - t)
    print(f"lockstep BLOCKS, pursuit planner (depth 3): {speeds['pursuit']:.0f} steps/s; "
          f"naive policy (no search): {speeds['naive']:.0f} steps/s; "
          f"ratio search/naive {speeds['pursuit'] / speeds['naive']:.2f}")


if __name__ == "__main__":
    main()

"""Planner benchmark: decision time for three targets at depth 3 and 4, lockstep speed.

Measures, on decision problems recorded while flying BLOCKS (three targets, 17 grid moves):

1. the full decision — belief forecasts through the motion model (``SearchPlanner.problem``)
   + forward search (``ForwardSearch.plan``) — with the DPGP predictor (trained on 30 BLOCKS
   tracks) and the pursuit predictor, depth 3 and 4, no time budget (so the numbers are the
   cost of the complete search), p50 / p95 of wall time and of process CPU time (the machine
   is shared: wall time includes waiting for a core, CPU time does not);
2. named baselines measured in the same run on the same problems:

   * ``numpy fringe`` — the same search with the fringe level in numpy instead of the
     compiled kernel (:mod:`ground.planner.fringe_kernel`); its Q-values are compared too;

   * ``reference`` — the same expectimax written node by node
     (:func:`ground.planner.reference.expectimax_reference`), depth 3, search only;
   * ``--baseline-rev REV`` (optional) — ``ground/planner/search.py`` as of git revision
     ``REV`` (read with ``git show``, never checked out), e.g. the search before the
     per-pair / shared-node / fringe rewrite; its Q-values are compared too;

3. lockstep mission speed (simulated steps per second) with the pursuit planner, against the
   naive-pursuit policy (no search) measured in the same run.

Run: ``.venv/bin/python benchmarks/bench_planner.py [--quick] [--baseline-rev 93f7de6]``
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np

from firmware_sim.world.mission_env import MissionEnv
from firmware_sim.world.scenarios import get_scenario
from ground.missions.runner import fly_episode
from ground.planner.policies import geometry_from_config, make_planner
from ground.planner.reference import expectimax_reference
from ground.planner.search import ForwardSearch, SearchParams

ROOT = Path(__file__).resolve().parents[1]


class NumpyFringe(ForwardSearch):
    """The same search with the numpy fringe level (the baseline of the compiled one)."""

    compiled_fringe = False


def _search_k3(cls, depth: int):
    """``cls`` at ``depth`` with K = 3 branches, unbudgeted; a ``--baseline-rev`` search may
    predate :class:`SearchParams` and take ``max_branches`` itself."""
    try:
        return cls(max_depth=depth, budget_ms=None, params=SearchParams(max_branches=3))
    except TypeError:
        return cls(max_depth=depth, max_branches=3, budget_ms=None)


def record_problems(planner, env, n_episodes: int, max_problems: int):
    """Fly episodes with ``planner``; keep the decision problems met along the way (with
    their real belief forecasts) and the (wall, cpu) ms each forecast took."""
    problems, forecast = [], []
    orig = planner.decide

    def spy(heli, actions, costs):
        if len(problems) < max_problems:
            t, c = time.perf_counter(), time.process_time()
            pb = planner.problem(heli, actions, costs)
            forecast.append(((time.perf_counter() - t) * 1e3, (time.process_time() - c) * 1e3))
            problems.append(pb)
        return orig(heli, actions, costs)

    planner.decide = spy
    for e in range(n_episodes):
        fly_episode(env, planner, e)
    planner.decide = orig
    return problems, np.array(forecast).reshape(-1, 2)


def timed(fn, *args, **kw):
    """(result, wall ms, cpu ms)."""
    t, c = time.perf_counter(), time.process_time()
    r = fn(*args, **kw)
    return r, (time.perf_counter() - t) * 1e3, (time.process_time() - c) * 1e3


def pct(x) -> str:
    return f"p50 {np.percentile(x, 50):7.2f}  p95 {np.percentile(x, 95):7.2f}"


def load_search_at(rev: str) -> ModuleType:
    """``ground/planner/search.py`` at git revision ``rev`` as a separate module."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:ground/planner/search.py"],
                         check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / f"search_{rev}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"search_{rev}", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer problems")
    ap.add_argument("--baseline-rev", default=None,
                    help="also time ground/planner/search.py of this git revision")
    args = ap.parse_args()
    n_prob = 30 if args.quick else 80
    old = load_search_at(args.baseline_rev) if args.baseline_rev else None

    env = MissionEnv("blocks", seed=11)
    env.reset(0)
    geo = geometry_from_config(env.config)
    print(f"BLOCKS: {env.config.n_targets} targets, {len(env.actions())} actions at the start")

    spec = get_scenario("blocks")
    tracks, _ = spec.generate(30, seed=5)
    t0 = time.perf_counter()
    dp = make_planner("dpgp", geo, depth=4, budget_ms=80.0)   # forecasts 4 steps ahead
    dp.predictor.model.fit(tracks)
    dp.predictor.n_learned_ = len(tracks)
    print(f"DPGP fitted on 30 tracks in {time.perf_counter() - t0:.1f} s, "
          f"{dp.n_patterns} patterns")
    pu = make_planner("pursuit", geo, depth=4, budget_ms=80.0)

    print("times in ms; decision = forecast + search; wall | cpu")
    for name, pl in (("dpgp", dp), ("pursuit", pu)):
        probs, fc = record_problems(pl, MissionEnv("blocks", seed=11), 2, n_prob)
        print(f"{name:8s} forecast (3 targets, 4 steps)        wall {pct(fc[:, 0])} | "
              f"cpu {pct(fc[:, 1])}  (n={len(probs)})")
        for depth in (3, 4):
            n_eval = len(probs) if depth == 3 else min(len(probs), 10 if args.quick else 25)
            sub = list(zip(probs, fc, strict=True))[:n_eval]
            impls = [("new", ForwardSearch), ("numpy fringe", NumpyFringe)] + (
                [(f"rev {args.baseline_rev}", old.ForwardSearch)] if old is not None else [])
            res = {}
            for lab, cls in impls:
                fs = _search_k3(cls, depth)
                rows = [(timed(fs.plan, pb), f) for pb, f in sub]
                wall = np.array([f[0] + w for (_, w, _), f in rows])
                cpu = np.array([f[1] + c for (_, _, c), f in rows])
                sw = np.array([w for (_, w, _), _ in rows])
                sc = np.array([c for (_, _, c), _ in rows])
                res[lab] = (wall, cpu, sw, sc, [r.q_values for (r, _, _), _ in rows],
                            [r.nodes for (r, _, _), _ in rows])
                print(f"{name:8s} depth {depth} {lab:12s} decision wall {pct(wall)} | "
                      f"cpu {pct(cpu)};  search only cpu {pct(sc)}  "
                      f"(n={len(rows)}, nodes p50 {np.median(res[lab][5]):.0f})")
            same = sum(int(np.allclose(a, b, rtol=0, atol=1e-9))
                       for a, b in zip(res["new"][4], res["numpy fringe"][4], strict=True))
            r50 = np.percentile(res["numpy fringe"][3], 50) / np.percentile(res["new"][3], 50)
            r95 = np.percentile(res["numpy fringe"][3], 95) / np.percentile(res["new"][3], 95)
            print(f"{'':8s} -> search cpu speed-up of the compiled fringe vs the numpy fringe: "
                  f"p50 x{r50:.1f}, p95 x{r95:.1f}; same Q-values on {same}/{len(sub)} problems")
            if old is not None:
                lab = f"rev {args.baseline_rev}"
                same = sum(int(np.allclose(a, b, atol=1e-9))
                           for a, b in zip(res["new"][4], res[lab][4], strict=True))
                r50 = np.percentile(res[lab][3], 50) / np.percentile(res["new"][3], 50)
                r95 = np.percentile(res[lab][3], 95) / np.percentile(res["new"][3], 95)
                print(f"{'':8s} -> search cpu speed-up vs {lab}: p50 x{r50:.1f}, p95 x{r95:.1f}; "
                      f"same Q-values on {same}/{len(sub)} problems")
        # -- baseline: node-by-node expectimax on the same problems --------------------------
        sub = probs[: 5 if args.quick else 10]
        fs = ForwardSearch(max_depth=3, budget_ms=None, params=SearchParams(max_branches=3))
        tv, tr, agree = [], [], 0
        for pb in sub:
            a, _, cv = timed(fs.plan, pb)
            ref, _, cr = timed(expectimax_reference, pb, 3, SearchParams(max_branches=3))
            tv.append(cv)
            tr.append(cr)
            agree += int(np.allclose(ref, a.q_values, atol=1e-6))
        print(f"{name:8s} baseline 'reference' (node-by-node expectimax), depth 3: cpu median "
              f"{np.median(tr):.1f} ms vs {np.median(tv):.2f} ms -> speed-up "
              f"x{np.median(tr) / np.median(tv):.1f} (same Q-values on {agree}/{len(sub)})")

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

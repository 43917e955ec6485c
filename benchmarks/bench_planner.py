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
   * ``all-outcomes fringe`` — the search with ``SearchParams(fringe_outcomes="all")`` (the
     fringe's expectation over every joint outcome, an approximation): its largest Q-value
     change against ``new`` is printed with the largest bound the search reported, and
     the decisions whose chosen action changed;

   * ``reference`` — the same expectimax written node by node
     (:func:`ground.planner.reference.expectimax_reference`), depth 3, search only;
   * ``--baseline-rev REV`` (optional) — ``ground/planner/search.py`` and its fringe kernel
     ``ground/planner/fringe_kernel.py`` as of git revision ``REV`` (read with ``git show``,
     never checked out), e.g. the search before the per-pair fringe kernel; its Q-values are
     compared too;

3. lockstep mission speed (simulated steps per second) with the pursuit planner, against the
   naive-pursuit policy (no search) measured in the same run.

``--busy`` pins the benchmark to one CPU and keeps the other busy with a spinning process
for the whole run (the "both cores busy" figure; wall times then include no waiting for the
spinner, but other users of the machine still count: the load average is printed).

Run: ``.venv/bin/python benchmarks/bench_planner.py [--quick] [--busy]
[--baseline-rev 47d9dce]``
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib.util
import os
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


class AllOutcomesFringe(ForwardSearch):
    """The same search with the all-outcomes fringe (``fringe_outcomes="all"``)."""

    def __init__(self, max_depth: int = 3, budget_ms: float | None = 80.0,
                 params: SearchParams | None = None) -> None:
        p = params if params is not None else SearchParams()
        super().__init__(max_depth, budget_ms, dataclasses.replace(p, fringe_outcomes="all"))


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


def _load_module_at(rev: str, path: str, name: str, replace: dict[str, str]) -> ModuleType:
    """``path`` at git revision ``rev`` as module ``name`` (its imports renamed by
    ``replace``), from a temporary file: never checked out."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"],
                         check=True, capture_output=True, text=True).stdout
    for a, b in replace.items():
        src = src.replace(a, b)
    file = Path(tempfile.mkdtemp()) / f"{name}.py"
    file.write_text(src)
    spec = importlib.util.spec_from_file_location(name, file)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def load_search_at(rev: str) -> ModuleType:
    """``ground/planner/search.py`` at git revision ``rev`` as a separate module, with the
    fringe kernel (``ground/planner/fringe_kernel.py``) of the same revision if it had one."""
    tag = rev.replace("~", "_").replace("^", "_")
    replace = {}
    has_kernel = subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e",
                                 f"{rev}:ground/planner/fringe_kernel.py"],
                                capture_output=True).returncode == 0
    if has_kernel:
        kname = f"fringe_kernel_{tag}"
        _load_module_at(rev, "ground/planner/fringe_kernel.py", kname, {})
        replace = {"ground.planner.fringe_kernel": kname}
    return _load_module_at(rev, "ground/planner/search.py", f"search_{tag}", replace)


@contextlib.contextmanager
def other_core_busy(enabled: bool):
    """With ``enabled``: this process on CPU 0 and a spinning process on CPU 1 ("both cores
    busy"), stopped on exit; otherwise nothing."""
    if not enabled:
        yield
        return
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        raise SystemExit("--busy needs two CPUs")
    os.sched_setaffinity(0, {cpus[0]})
    # the spinner stops by itself when this process dies (its parent changes)
    spin = subprocess.Popen([sys.executable, "-c",
                             f"import os; os.sched_setaffinity(0, {{{cpus[1]}}})\n"
                             f"while os.getppid() == {os.getpid()}: pass"])
    try:
        yield
    finally:
        spin.terminate()
        spin.wait()
        os.sched_setaffinity(0, set(cpus))


def time_impls(sub: list, impls: list, depth: int) -> dict:
    """Per implementation: decision wall / cpu (forecast + search), search cpu (ms), the
    Q-values and the nodes of every problem in ``sub`` ((problem, forecast ms) pairs). The
    implementations take turns problem by problem, so the machine's load falls on them
    alike; each plans one problem first, untimed (numba compiles or loads its kernels)."""
    searches = {lab: _search_k3(cls, depth) for lab, cls in impls}
    for fs in searches.values():
        fs.plan(sub[0][0])
    rows: dict = {lab: [] for lab in searches}
    for pb, f in sub:
        for lab, fs in searches.items():
            rows[lab].append((timed(fs.plan, pb), f))
    return {lab: {"wall": np.array([f[0] + w for (_, w, _), f in rs]),
                  "cpu": np.array([f[1] + c for (_, _, c), f in rs]),
                  "search": np.array([c for (_, _, c), _ in rs]),
                  "q": [r.q_values for (r, _, _), _ in rs],
                  "action": np.array([r.action for (r, _, _), _ in rs]),
                  "bound": np.array([getattr(r, "fringe_bound", 0.0) for (r, _, _), _ in rs]),
                  "nodes": np.array([r.nodes for (r, _, _), _ in rs])}
            for lab, rs in rows.items()}


def print_rows(name: str, depth: int, res: dict) -> None:
    """One table row per implementation, with the speed-up and Q-value agreement of "new"
    against it (same problems, same run)."""
    new = res["new"]
    for lab, r in res.items():
        # relative as well as absolute: an inactive target's 1e12-m sentinel puts Q-values
        # near -2e10, where one rounding step is 2e-6
        same = sum(int(np.allclose(a, b, rtol=1e-12, atol=1e-9))
                   for a, b in zip(new["q"], r["q"], strict=True))
        dq = max(float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))
                 for a, b in zip(new["q"], r["q"], strict=True))
        s50 = np.percentile(r["search"], 50) / np.percentile(new["search"], 50)
        s95 = np.percentile(r["search"], 95) / np.percentile(new["search"], 95)
        note = ""
        if r["bound"].max() > 0:
            adq = np.array([np.max(np.abs(a - b)) for a, b in zip(new["q"], r["q"], strict=True)])
            # within the bound up to float rounding (relative 1e-12, as "same Q-values")
            tol = np.array([1e-12 * max(1.0, float(np.max(np.abs(a)))) for a in new["q"]])
            inside = int(np.sum(adq <= r["bound"] + tol))
            note = (f"; max abs. dQ {adq.max():.3g}, max bound {r['bound'].max():.3g}, within "
                    f"its bound on {inside}; chosen action changed on "
                    f"{int(np.sum(r['action'] != new['action']))}")
        print(f"| {name} | {depth} | {lab} | {np.percentile(r['wall'], 50):.1f} / "
              f"{np.percentile(r['wall'], 95):.1f} | {np.percentile(r['cpu'], 50):.1f} / "
              f"{np.percentile(r['cpu'], 95):.1f} | {np.percentile(r['search'], 50):.1f} / "
              f"{np.percentile(r['search'], 95):.1f} | {np.median(r['nodes']):.0f} | "
              f"x{s50:.2f} / x{s95:.2f} | {same}/{len(r['q'])} (max rel. dQ {dq:.0e}{note}) |")


def reference_baseline(name: str, probs: list, n: int) -> None:
    """Node-by-node expectimax against the search, depth 3, on ``n`` problems."""
    fs = ForwardSearch(max_depth=3, budget_ms=None, params=SearchParams(max_branches=3))
    tv, tr, agree = [], [], 0
    for pb in probs[:n]:
        a, _, cv = timed(fs.plan, pb)
        ref, _, cr = timed(expectimax_reference, pb, 3, SearchParams(max_branches=3))
        tv.append(cv)
        tr.append(cr)
        agree += int(np.allclose(ref, a.q_values, atol=1e-6))
    print(f"{name}: baseline 'reference' (node-by-node expectimax), depth 3: cpu median "
          f"{np.median(tr):.1f} ms vs {np.median(tv):.2f} ms -> speed-up "
          f"x{np.median(tr) / np.median(tv):.1f} (same Q-values on {agree}/{n})")


def lockstep_speed(n_ep: int) -> None:
    """Simulated steps per second with the pursuit planner and the naive policy."""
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


def planners(geo) -> list:
    """(name, planner) of DPGP (fitted on 30 BLOCKS tracks) and pursuit, depth 4 forecasts."""
    tracks, _ = get_scenario("blocks").generate(30, seed=5)
    t0 = time.perf_counter()
    dp = make_planner("dpgp", geo, depth=4, budget_ms=80.0)   # forecasts 4 steps ahead
    dp.predictor.model.fit(tracks)
    dp.predictor.n_learned_ = len(tracks)
    print(f"DPGP fitted on 30 tracks in {time.perf_counter() - t0:.1f} s, "
          f"{dp.n_patterns} patterns")
    return [("dpgp", dp), ("pursuit", make_planner("pursuit", geo, depth=4, budget_ms=80.0))]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer problems")
    ap.add_argument("--baseline-rev", default=None,
                    help="also time ground/planner/search.py (+ fringe kernel) of this revision")
    ap.add_argument("--busy", action="store_true",
                    help="pin to CPU 0 and keep CPU 1 busy with a spinning process")
    args = ap.parse_args()
    n_prob = 30 if args.quick else 80
    old = load_search_at(args.baseline_rev) if args.baseline_rev else None
    impls = [("new", ForwardSearch), ("all-outcomes fringe", AllOutcomesFringe),
             ("numpy fringe", NumpyFringe)] + (
        [(f"rev {args.baseline_rev}", old.ForwardSearch)] if old is not None else [])
    env = MissionEnv("blocks", seed=11)
    env.reset(0)
    geo = geometry_from_config(env.config)
    print(f"BLOCKS: {env.config.n_targets} targets, {len(env.actions())} actions at the start; "
          f"load average {os.getloadavg()[0]:.1f}; busy other core: {args.busy}")
    with other_core_busy(args.busy):
        for name, pl in planners(geo):
            probs, fc = record_problems(pl, MissionEnv("blocks", seed=11), 2, n_prob)
            print(f"{name}: forecast (3 targets, 4 steps) wall {pct(fc[:, 0])} | "
                  f"cpu {pct(fc[:, 1])}  (n={len(probs)})")
            print("| predictor | depth | search | decision wall p50 / p95 ms | decision cpu "
                  "p50 / p95 ms | search cpu p50 / p95 ms | nodes p50 | search cpu of it "
                  "/ new, p50 / p95 | same Q-values as new |")
            print("|---" * 9 + "|")
            for depth in (3, 4):
                n_eval = len(probs) if depth == 3 else min(len(probs), 10 if args.quick else 25)
                sub = list(zip(probs, fc, strict=True))[:n_eval]
                print_rows(name, depth, time_impls(sub, impls, depth))
            reference_baseline(name, probs, 5 if args.quick else 10)
        lockstep_speed(3 if args.quick else 10)
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()

"""kestrel's forward search against pomdp_py's POUCT and POMCP, same model, same missions.

For each scenario: ``--runs`` runs (world seed ``--seed + r``, a motion model fitted on 30
scenario tracks per run, then frozen) × budgets (ms per decision) × ``--episodes`` episodes,
the solvers interleaved episode by episode (:mod:`harness.experiments.pomdp_compare`). Prints,
per budget and solver, the mean episode reward ± 95 % CI over runs, decision latency
(forecast + search) p50 / p95, search-only p50 / p95, nodes (kestrel) or simulations
(pomdp_py) per decision, and the latency ratio against kestrel at the same budget measured in
the same run. ``--sims`` adds pomdp_py at kestrel's own simulation count (``solver@sims``).

Needs the ``pomdp`` extra (``pip install 'kestrel[pomdp]'``).

Run: ``nice -n 10 .venv/bin/python benchmarks/bench_pomdp_py.py --scenario blocks
[--runs 5] [--episodes 1] [--max-steps 30] [--budgets 10,30,100[,none]] [--depth 3]
[--solvers kestrel,pouct,pomcp] [--sims] [--json OUT]`` (``none``: no time limit, kestrel
only; solver ``kestrel-all``: kestrel with the all-outcomes fringe)
"""

from __future__ import annotations

import argparse
import sys
import time

from harness.experiments.pomdp_compare import CompareSettings, run_compare, summarise
from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError


def table(summary: list[dict]) -> str:
    """Markdown table of :func:`summarise` rows with latency ratios against kestrel."""
    base = {r["budget_ms"]: r for r in summary if r["solver"] == "kestrel"}
    ref = base.get("None") or next(iter(base.values()), None)
    lines = ["| budget ms | solver | reward ± 95 % CI | decision p50 / p95 ms | "
             "search p50 / p95 ms | ratio p50 / p95 vs kestrel | nodes or sims p50 | depth |",
             "|---|---|---|---|---|---|---|---|"]
    for r in summary:
        k = base.get(r["budget_ms"], ref)
        ratio = (f"{r['decision_p50'] / k['decision_p50']:.2f} / "
                 f"{r['decision_p95'] / k['decision_p95']:.2f}") if k else "–"
        lines.append(
            f"| {r['budget_ms']} | {r['solver']} | {r['reward']:.1f} ± {r['ci95']:.1f} | "
            f"{r['decision_p50']:.1f} / {r['decision_p95']:.1f} | "
            f"{r['search_p50']:.1f} / {r['search_p95']:.1f} | {ratio} | "
            f"{r['nodes_p50']:.0f} | {r['depth_mean']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="blocks", choices=("blocks", "corridor", "city"))
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--budgets", default="10,30,100", help="ms per decision; 'none' = no limit")
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--predictor", default="markov", choices=("markov", "dpgp"))
    ap.add_argument("--sims", action="store_true", help="also pomdp_py at kestrel's sim count")
    ap.add_argument("--solvers", default="kestrel,pouct,pomcp")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    try:
        budgets = tuple(None if v == "none" else float(v) for v in a.budgets.split(",") if v)
    except ValueError:
        print(f"error: --budgets takes numbers separated by commas, got {a.budgets!r}",
              file=sys.stderr)
        return 2
    solvers = tuple(a.solvers.split(",")) + (("pouct@sims", "pomcp@sims") if a.sims else ())
    s = CompareSettings(scenario=a.scenario, solvers=solvers, budgets_ms=budgets, runs=a.runs,
                        episodes=a.episodes, max_steps=a.max_steps, depth=a.depth,
                        predictor=a.predictor, seed=a.seed)
    t0 = time.perf_counter()
    try:
        res = run_compare(s, log=lambda m: print(m, flush=True))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = summarise(res)
    res["summary"] = summary
    print(f"\n{a.scenario}: {a.runs} runs x {a.episodes} episodes, predictor {a.predictor}, "
          f"depth {a.depth}, {time.perf_counter() - t0:.0f} s")
    print(table(summary))
    if a.json:
        write_json_atomic(a.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

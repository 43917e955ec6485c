"""Plot of the solver comparison: mean episode reward ± 95 % CI against the decision budget,
one panel per scenario, from the results JSON of ``benchmarks/bench_pomdp_py.py``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from harness.experiments.pomdp_compare import summarise  # noqa: E402


def plot_compare(results: dict[str, dict], out: str | Path) -> Path:
    """``results`` = scenario -> results JSON (with budgets); writes ``out`` (PNG)."""
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.4), squeeze=False)
    for ax, (scenario, res) in zip(axes[0], results.items(), strict=True):
        rows = [r for r in summarise(res) if r["budget_ms"] != "None"]
        for solver in sorted({r["solver"] for r in rows}):
            sel = sorted((r for r in rows if r["solver"] == solver),
                         key=lambda r: float(r["budget_ms"]))
            x = [float(r["budget_ms"]) for r in sel]
            ax.errorbar(x, [r["reward"] for r in sel], yerr=[r["ci95"] for r in sel],
                        marker="o", capsize=3, label=solver)
        ax.set_xscale("log")
        ax.set_xlabel("budget per decision (ms)")
        ax.set_title(scenario)
    axes[0][0].set_ylabel("mean episode reward ± 95 % CI")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def main(argv: list[str] | None = None) -> int:
    """``python -m harness.experiments.pomdp_compare_plot OUT.png RESULTS.json ...``."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("results", nargs="+", help="results JSON of bench_pomdp_py.py")
    a = ap.parse_args(argv)
    res = {}
    for p in a.results:
        r = json.loads(Path(p).read_text())
        res[r["settings"]["scenario"]] = r
    plot_compare(res, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

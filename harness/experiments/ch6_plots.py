"""Figures of the chapter-6 experiments (after thesis Fig. 6-1): true return against N for SRM
and MR with 95 % intervals, the chosen class k̂ against N, and the bound against the true
return of SRM's chosen policy."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_results(result: dict, out_dir: Path) -> list[Path]:
    """Write ``<domain>_return.png``, ``<domain>_class.png`` and ``<domain>_bound.png``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    name = result["settings"]["domain"]
    rows = result["summary"]["per_n"]
    ns = [r["n_data"] for r in rows]
    paths = []

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for key, colour in (("srm", "tab:red"), ("mr", "tab:blue")):
        mean = [r[key]["mean"] for r in rows]
        err = [[m - r[key]["lo"] for m, r in zip(mean, rows, strict=True)],
               [r[key]["hi"] - m for m, r in zip(mean, rows, strict=True)]]
        ax.errorbar(ns, mean, yerr=err, color=colour, marker="o", capsize=3,
                    label=key.upper())
    ax.set(xscale="log", xlabel="data episodes N", ylabel="true return",
           title=f"{name}: SRM vs MR (95 % CI)")
    ax.legend()
    paths.append(_save(fig, out_dir / f"{name}_return.png"))

    fig, ax = plt.subplots(figsize=(5, 3.5))
    k = [r["k_hat"]["mean"] for r in rows]
    n_classes = len(result["settings"]["structure"]["caps"])
    ax.plot(ns, k, "r--o", label="SRM k̂ (mean)")
    ax.plot(ns, [n_classes - 1] * len(ns), "b--", label="MR (largest class)")
    ax.set(xscale="log", xlabel="data episodes N", ylabel="class index k",
           title=f"{name}: chosen class")
    ax.legend()
    paths.append(_save(fig, out_dir / f"{name}_class.png"))

    fig, ax = plt.subplots(figsize=(5, 3.5))
    cells = result["cells"]
    tr = [c["srm_true"] for c in cells]
    bd = [c["srm_bound"] for c in cells]
    ax.scatter(tr, bd, s=10, c="tab:red")
    lo, hi = min(tr + bd), max(tr + bd)
    ax.plot([lo, hi], [lo, hi], "k:", label="bound = true return")
    ax.set(xlabel="true return of SRM's policy", ylabel="bound (eq. 6.7)",
           title=f"{name}: bound vs true return")
    ax.legend()
    paths.append(_save(fig, out_dir / f"{name}_bound.png"))
    return paths


def _save(fig, path: Path) -> Path:
    for ax in fig.axes:
        if ax.get_xscale() == "log":
            ticks = sorted({int(x) for line in ax.get_lines() for x in line.get_xdata()})
            ax.set_xticks(ticks, [str(t) for t in ticks])
            ax.minorticks_off()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

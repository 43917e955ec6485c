"""Plots of the chapter-5 panels: mean ± one standard error per method, as in Figs. 5-3 to 5-5."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLORS = {"rbms": "goldenrod", "ml": "tab:blue", "ml_trimmed": "gray", "tabular": "tab:green",
          "true": "tab:red"}


def plot_panel(panel: dict, path: Path, title: str) -> None:
    """Write one panel as a PNG (atomic enough for a plot: written once, at the end)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    for method, cis in panel["summary"].items():
        ax.errorbar(panel["xs"], [c["mean"] for c in cis], yerr=[c["se"] for c in cis],
                    label=method, color=COLORS.get(method), marker="o", capsize=3)
    ax.set_xlabel(panel["x_label"])
    ax.set_ylabel(panel["metric"])
    if panel["x_label"] == "episodes":
        ax.set_xscale("log")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

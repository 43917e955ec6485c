"""PNG plots like thesis Figs. 4-5, 4-6 and 4-7 (matplotlib, Agg backend, no display)."""

from __future__ import annotations

import os
import warnings
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from onboard.health.report import CURVE_EDGES  # noqa: E402

METHODS = ("dp", "dp_per_cycle", "naive", "linear", "knn", "kmeans")


def _binned(x: np.ndarray, y: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray]:
    """Mean and standard error of y in bins of x of the given width (empty bins dropped)."""
    b = np.floor(x / width).astype(int)
    centres, means, ses = [], [], []
    for k in np.unique(b):
        m = b == k
        centres.append((k + 0.5) * width)
        means.append(y[m].mean())
        ses.append(y[m].std(ddof=1) / np.sqrt(m.sum()) if m.sum() > 1 else 0.0)
    return np.array(centres), np.array(means), np.array(ses)


def _label(name: str, summary: dict[str, Any]) -> str:
    k = summary["methods"].get(name, {}).get("k")
    return f"{name} (k={k})" if k is not None else name


def plot_all(pred: dict[str, np.ndarray], summary: dict[str, Any], out_dir: str,
             w: int = 50) -> list[str]:
    """Write fig4_5_mae.png, fig4_6_replacement.png, fig4_7_roc.png into ``out_dir``."""
    os.makedirs(out_dir, exist_ok=True)
    true = pred["true"]
    paths = []
    # Fig. 4-5: MAE vs true remaining life (bins of 50 cycles, ± 1 s.e.)
    fig, ax = plt.subplots(figsize=(8, 5))
    for name in METHODS:
        c, m, s = _binned(true, np.abs(pred[name] - true), 50)
        ax.errorbar(c, m, yerr=s, label=_label(name, summary), capsize=2)
    ax.set_xlabel("true remaining cycles")
    ax.set_ylabel("mean absolute error (cycles)")
    ax.set_title("Leave-one-pack-out MAE (cf. thesis Fig. 4-5)")
    ax.legend()
    paths.append(os.path.join(out_dir, "fig4_5_mae.png"))
    fig.savefig(paths[-1], dpi=100, bbox_inches="tight")
    plt.close(fig)
    # Fig. 4-6: (a) P(pred < w) vs true remaining; (b) P(true < w) vs predicted remaining
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for name in METHODS:
        c, m, _ = _binned(true, (pred[name] < w).astype(float), 25)
        axes[0].plot(c, m, label=_label(name, summary))
        c, m, _ = _binned(pred[name], (true < w).astype(float), 25)
        axes[1].plot(c, m, label=_label(name, summary))
    axes[0].set_xlabel("true remaining cycles")
    axes[0].set_ylabel(f"fraction predicted < {w}")
    axes[1].set_xlabel("predicted remaining cycles")
    axes[1].set_ylabel(f"fraction truly < {w}")
    axes[0].set_title("early replacement risk (cf. Fig. 4-6a)")
    axes[1].set_title("late replacement risk (cf. Fig. 4-6b)")
    axes[0].legend()
    paths.append(os.path.join(out_dir, "fig4_6_replacement.png"))
    fig.savefig(paths[-1], dpi=100, bbox_inches="tight")
    plt.close(fig)
    # Fig. 4-7: ROC points over thresholds w
    fig, ax = plt.subplots(figsize=(6, 6))
    for name in METHODS:
        roc = [r for r in summary["methods"][name]["roc"]
               if r["tpr"] is not None and r["fpr"] is not None]
        ax.plot([r["fpr"] for r in roc], [r["tpr"] for r in roc], "o-",
                label=_label(name, summary))
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xlabel("false positive rate (replaced too early)")
    ax.set_ylabel("true positive rate (replaced in time)")
    ax.set_title("Replacement trade-off over w (cf. Fig. 4-7)")
    ax.legend()
    paths.append(os.path.join(out_dir, "fig4_7_roc.png"))
    fig.savefig(paths[-1], dpi=100, bbox_inches="tight")
    plt.close(fig)
    return paths


CALIBRATED = ("dp", "dp_hmm_agefree_0.997", "dp_per_cycle", "naive", "linear", "knn", "kmeans")


def plot_pit(stand_summary: dict[str, Any], out_path: str) -> str:
    """PIT histograms (all cycles and remaining < 100) of each method of one stand's nested
    evaluation, beside the thesis's Figs. 4-5 to 4-7 (flat = calibrated)."""
    methods = [m for m in CALIBRATED if m in stand_summary["methods"]]
    fig, axes = plt.subplots(2, len(methods), figsize=(2.6 * len(methods), 5), sharey=True)
    for col, name in enumerate(methods):
        for row, key in enumerate(("pit_all", "pit_lt100")):
            h = stand_summary["methods"][name][key]
            ax = axes[row][col]
            ax.bar(np.arange(len(h)) / len(h), h, width=1 / len(h), align="edge")
            ax.axhline(1 / len(h), color="k", lw=0.8, ls=":")
            ax.set_title(f"{name}\n{'all' if row == 0 else 'remaining < 100'}", fontsize=8)
    fig.suptitle("PIT of the remaining-life distribution (flat = calibrated)")
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    fig.savefig(out_path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return out_path


NESTED = ("dp", "dp_hmm_agefree_0.997", "dp_per_cycle", "naive", "linear", "knn", "kmeans")


def _mean_curve(stands: list[dict[str, Any]], name: str, key: str) -> np.ndarray:
    rows = np.array([[np.nan if v is None else v for v in s["methods"][name][key]]
                     for s in stands], float)
    return np.nanmean(rows, axis=0) if np.isfinite(rows).any() else rows[0]


def plot_nested(out: dict[str, Any], out_dir: str, w: int = 50) -> list[str]:
    """Figs. 4-5, 4-6 and 4-7 of the nested evaluation, each curve the mean over stands of
    the per-stand curves (``report.binned_curves`` and the ROC points)."""
    os.makedirs(out_dir, exist_ok=True)
    stands = list(out["stands"].values())
    names = [m for m in NESTED if m in stands[0]["methods"]]
    paths = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # bins empty on every stand
        fig, ax = plt.subplots(figsize=(8, 5))
        for name in names:
            y = _mean_curve(stands, name, "mae_by_remaining")
            ax.plot(CURVE_EDGES["mae_by_remaining"] * (np.arange(len(y)) + 0.5), y, "o-",
                    ms=3, label=name)
        ax.set_xlabel("true remaining cycles")
        ax.set_ylabel("mean absolute error (cycles)")
        ax.set_title(f"Nested leave-one-pack-out MAE, mean of {len(stands)} stands "
                     "(cf. thesis Fig. 4-5)")
        ax.legend(fontsize=8)
        paths.append(os.path.join(out_dir, "fig4_5_mae_nested.png"))
        fig.savefig(paths[-1], dpi=100, bbox_inches="tight")
        plt.close(fig)
        fig, axes = plt.subplots(1, 2, figsize=(12, 5))
        for name in names:
            for ax, key in zip(axes, ("alarm_by_remaining", "truth_by_prediction"), strict=True):
                y = _mean_curve(stands, name, key)
                ax.plot(CURVE_EDGES[key] * (np.arange(len(y)) + 0.5), y, label=name)
        axes[0].set_xlabel("true remaining cycles")
        axes[0].set_ylabel(f"fraction predicted < {w}")
        axes[1].set_xlabel("predicted remaining cycles")
        axes[1].set_ylabel(f"fraction truly < {w}")
        axes[0].set_title("early replacement risk (cf. Fig. 4-6a)")
        axes[1].set_title("late replacement risk (cf. Fig. 4-6b)")
        axes[0].legend(fontsize=8)
        paths.append(os.path.join(out_dir, "fig4_6_replacement_nested.png"))
        fig.savefig(paths[-1], dpi=100, bbox_inches="tight")
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 6))
    for name in names:
        ws = [r["w"] for r in stands[0]["methods"][name]["roc"]]
        pts = np.array([[np.mean([next(r[k] for r in s["methods"][name]["roc"] if r["w"] == x)
                                  or 0.0 for s in stands]) for k in ("fpr", "tpr")]
                        for x in ws])
        ax.plot(pts[:, 0], pts[:, 1], "o-", label=name)
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xscale("symlog", linthresh=0.01)
    ax.set_xlabel("false positive rate (replaced too early)")
    ax.set_ylabel("true positive rate (replaced in time)")
    ax.set_title("Replacement trade-off over w, mean of stands (cf. Fig. 4-7)")
    ax.legend(fontsize=8)
    paths.append(os.path.join(out_dir, "fig4_7_roc_nested.png"))
    fig.savefig(paths[-1], dpi=100, bbox_inches="tight")
    plt.close(fig)
    return paths

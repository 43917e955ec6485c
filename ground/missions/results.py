"""Mission results: the JSON summary and the sliding-window plot (thesis Figs. 3-8, 3-13).

JSON (issue contract)::

    {"planner": ..., "scenario": ..., "runs": [[episode rewards...], ...],
     "mean_reward": ..., "ci95": ..., "decision_ms_p50": ..., "decision_ms_p95": ...,
     "patterns": [[n patterns after each episode...], ...],
     "calibration": {"horizon_steps": [...], "final_scale": [per run {"horizons_s",
                     "scale", "n"} or null, ...]}}

``mean_reward`` is the mean episode reward over all runs and episodes; ``ci95`` the half-width
of the 95% confidence interval of that mean from the run means (Student t, R − 1 degrees of
freedom — the thesis's "95% confidence interval of the mean from five repeated runs"); with a
single run it is computed from the episodes instead. ``patterns`` entries are ``null`` for
models without patterns. ``calibration``: the horizons (in steps) a DPGP planner's online
split-conformal scale is scored at (:mod:`ground.missions.calibration`) and each run's scale
after its last episode (null: none fitted, or not a DPGP planner). Written atomically.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from ground.missions.calibration import HORIZON_STEPS
from ground.missions.runner import EpisodeResult
from kestrel.atomic import write_json_atomic as _write_json_atomic


def ci95_halfwidth(values: Sequence[float]) -> float:
    """Half-width of the 95% t-interval of the mean of ``values`` (0 for fewer than 2)."""
    v = np.asarray(values, float)
    if len(v) < 2:
        return 0.0
    return float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))


def summarise(planner: str, scenario: str, runs: list[list[EpisodeResult]]) -> dict[str, Any]:
    """The JSON summary (module docstring)."""
    rewards = [[float(e.total) for e in run] for run in runs]
    flat = np.concatenate([np.asarray(r, float) for r in rewards])
    run_means = [float(np.mean(r)) for r in rewards]
    ci = ci95_halfwidth(run_means) if len(runs) > 1 else ci95_halfwidth(flat)
    dms = np.concatenate([np.asarray(e.decision_ms, float) for run in runs for e in run]
                         or [np.zeros(0)])
    return {
        "planner": planner,
        "scenario": scenario,
        "runs": rewards,
        "mean_reward": float(flat.mean()),
        "ci95": ci,
        "decision_ms_p50": float(np.percentile(dms, 50)) if len(dms) else None,
        "decision_ms_p95": float(np.percentile(dms, 95)) if len(dms) else None,
        "patterns": [[e.n_patterns for e in run] for run in runs],
        "calibration": {"horizon_steps": list(HORIZON_STEPS),
                        "final_scale": [run[-1].calibration if run else None
                                        for run in runs]},
        "steps": int(sum(e.steps for run in runs for e in run)),
        "wall_s": float(sum(e.wall_s for run in runs for e in run)),
    }


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """Write JSON to ``path`` atomically."""
    _write_json_atomic(path, obj, indent=1)


def sliding_window(rewards: np.ndarray, window: int) -> np.ndarray:
    """(R, E) → (R, E) trailing-window means (shorter windows at the start)."""
    r = np.asarray(rewards, float)
    c = np.cumsum(np.pad(r, ((0, 0), (1, 0))), axis=1)
    idx = np.arange(1, r.shape[1] + 1)
    lo = np.maximum(idx - window, 0)
    return (c[:, idx] - c[:, lo]) / (idx - lo)


def plot_sliding(summaries: Sequence[dict[str, Any]], out_png: str | Path,
                 window: int = 10, title: str | None = None) -> Path:
    """Sliding-window mean episode reward, mean over runs with 95% CI bands (Fig. 3-13)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for s in summaries:
        runs = s["runs"]
        n = min(len(r) for r in runs)
        R = sliding_window(np.array([r[:n] for r in runs]), window)
        m = R.mean(axis=0)
        ci = np.array([ci95_halfwidth(R[:, k]) for k in range(n)])
        x = np.arange(1, n + 1)
        opts = ", ".join(f"{k}={v}" for k, v in (s.get("planner_options") or {}).items()
                         if v is not None)
        name = f"{s['planner']} ({opts})" if opts else s["planner"]
        ax.plot(x, m, label=f"{name}: mean {s['mean_reward']:.1f} ± {s['ci95']:.1f}")
        ax.fill_between(x, m - ci, m + ci, alpha=0.25)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"episode reward ({window}-episode sliding mean)")
    ax.set_title(title or f"{summaries[0]['scenario']}: {len(summaries[0]['runs'])} runs")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out

"""Compare planners' mission results (thesis Figs. 3-8 and 3-13): one plot, one table.

Input: the JSON documents that ``ground mission --json`` writes (one per planner, same
scenario). For each planner the table gives the runs × episodes, the mean episode reward with
the 95% CI from the run means (Student t, R − 1 degrees of freedom, as
:mod:`ground.missions.results`), the mean over the first ``first`` episodes, and the
*episodes to plateau*; against the first planner given (the reference) it gives the paired
per-run difference of the mean rewards over the episodes both flew, with its 95% CI.

Plateau (the learning-speed claim of §3.2.3, Fig. 3-8). The plateau level is the mean reward
over the second half of the episodes (all runs); the episodes to plateau are the smallest
``e`` such that the mean of episodes ``e … e+W−1`` over all runs (a *leading* window of
``W`` episodes) is within ``tol`` of the plateau level, with ``tol = tol_frac·|plateau|``
(default 5 %). A planner that starts at its plateau scores 1. *Episodes to the best
plateau* uses the highest plateau level among the planners compared instead of the
planner's own (a planner that learns quickly to a worse level never gets there: "-").
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ground.missions.results import ci95_halfwidth
from kestrel.cli import InputError


def load_summary(path: str | Path) -> dict[str, Any]:
    """One ``ground mission`` JSON document, validated (one-line :class:`InputError`)."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: not a mission results JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{p}: not a mission results JSON (top level is not an object)")
    for key in ("planner", "scenario", "runs"):
        if key not in doc:
            raise InputError(f"{p}: not a mission results JSON (no {key!r})")
    runs = doc["runs"]
    if (not isinstance(runs, list) or not runs
            or not all(isinstance(r, list) and r for r in runs)):
        raise InputError(f"{p}: 'runs' must be a non-empty list of non-empty reward lists")
    try:
        doc["runs"] = [[float(v) for v in r] for r in runs]
    except (TypeError, ValueError):
        raise InputError(f"{p}: 'runs' holds a non-numeric reward") from None
    return doc


def episodes_to_level(runs: Sequence[Sequence[float]], window: int, level: float,
                      tol: float) -> int | None:
    """Smallest episode e (1-based) whose leading window of ``window`` episodes, averaged
    over runs, is ≥ ``level − tol``; None if no window gets there."""
    n = min(len(r) for r in runs)
    per_ep = np.array([r[:n] for r in runs], float).mean(axis=0)
    w = max(1, min(window, n))
    lead = np.convolve(per_ep, np.ones(w) / w, mode="valid")     # (n − w + 1,)
    hit = np.flatnonzero(lead >= level - tol)
    return int(hit[0]) + 1 if len(hit) else None


def plateau_level(runs: Sequence[Sequence[float]]) -> float:
    """Mean reward over the second half of the episodes (all runs)."""
    n = min(len(r) for r in runs)
    return float(np.array([r[:n] for r in runs], float)[:, n // 2:].mean())


def episodes_to_plateau(runs: Sequence[Sequence[float]], window: int,
                        tol_frac: float = 0.05) -> tuple[float, int | None]:
    """(plateau level, episodes to reach it) per the module docstring; None if never."""
    plateau = plateau_level(runs)
    return plateau, episodes_to_level(runs, window, plateau, tol_frac * abs(plateau))


def label(doc: dict[str, Any]) -> str:
    """Planner name plus the options recorded in its results (``planner_options``)."""
    opts = doc.get("planner_options") or {}
    shown = ", ".join(f"{k}={v}" for k, v in opts.items() if v is not None)
    return f"{doc['planner']} ({shown})" if shown else str(doc["planner"])


def pool_runs(docs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Documents of the same planner (same :func:`label`) and scenario pooled into one,
    their runs concatenated in the order given — e.g. one ``ground mission --runs 1 --seed
    r`` process per run (run r of ``--runs R --seed 0`` uses seed r for the world and the
    planner, so the pooled runs are those of one ``--runs R`` call)."""
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for d in docs:
        key = (label(d), str(d["scenario"]))
        if key in out:
            out[key]["runs"] = out[key]["runs"] + list(d["runs"])
        else:
            out[key] = {**d, "runs": list(d["runs"])}
    return list(out.values())


def compare(docs: Sequence[dict[str, Any]], window: int = 5, first: int = 5,
            tol_frac: float = 0.05) -> dict[str, Any]:
    """The comparison document (module docstring); ``docs[0]`` is the reference. Documents
    of the same planner are pooled first (:func:`pool_runs`)."""
    if not docs:
        raise InputError("give at least one results JSON")
    docs = pool_runs(docs)
    scen = {d["scenario"] for d in docs}
    if len(scen) > 1:
        raise InputError(f"results are from different scenarios: {', '.join(sorted(scen))}")
    ref = docs[0]
    best = max(plateau_level(d["runs"]) for d in docs)
    rows = []
    for d in docs:
        runs = d["runs"]
        run_means = [float(np.mean(r)) for r in runs]
        plateau, reach = episodes_to_plateau(runs, window, tol_frac)
        row: dict[str, Any] = {
            "planner": label(d), "runs": len(runs),
            "episodes": [len(r) for r in runs],
            "mean_reward": float(np.mean(np.concatenate([np.asarray(r) for r in runs]))),
            "ci95": ci95_halfwidth(run_means) if len(runs) > 1 else ci95_halfwidth(
                runs[0]),
            "run_means": run_means,
            "first_episodes_mean": float(np.mean([np.mean(r[:first]) for r in runs])),
            "plateau": plateau, "episodes_to_plateau": reach,
            "episodes_to_best_plateau": episodes_to_level(runs, window, best,
                                                          tol_frac * abs(best)),
        }
        k = min(len(runs), len(ref["runs"]))
        if d is not ref and k:
            diffs = []
            for a, b in zip(runs[:k], ref["runs"][:k], strict=True):
                m = min(len(a), len(b))
                diffs.append(float(np.mean(a[:m]) - np.mean(b[:m])))
            row["minus_reference"] = {"reference": label(ref), "per_run": diffs,
                                      "mean": float(np.mean(diffs)),
                                      "ci95": ci95_halfwidth(diffs)}
        rows.append(row)
    return {"scenario": ref["scenario"], "window": window, "first": first,
            "tol_frac": tol_frac, "best_plateau": best, "planners": rows}


def format_table(doc: dict[str, Any]) -> str:
    """Plain-text table of :func:`compare`'s document."""
    w = max(10, max(len(r["planner"]) for r in doc["planners"]) + 1)
    lines = [f"{doc['scenario']}: mean episode reward ± 95% CI over runs; first "
             f"{doc['first']} episodes; episodes to plateau (window {doc['window']}, "
             f"within {100 * doc['tol_frac']:.0f}%)",
             f"{'planner':<{w}}{'runs×eps':>10}{'mean ± CI':>18}{'first':>9}{'plateau':>9}"
             f"{'reach':>7}{'best':>6}   vs {doc['planners'][0]['planner']} (paired per run)"]
    for r in doc["planners"]:
        eps = min(r["episodes"])
        reach = "-" if r["episodes_to_plateau"] is None else str(r["episodes_to_plateau"])
        rb = r["episodes_to_best_plateau"]
        best = "-" if rb is None else str(rb)
        d = r.get("minus_reference")
        vs = "" if d is None else f"{d['mean']:+.1f} ± {d['ci95']:.1f}"
        lines.append(f"{r['planner']:<{w}}{r['runs']:>4}×{eps:<5}"
                     f"{r['mean_reward']:>11.1f} ± {r['ci95']:<5.1f}"
                     f"{r['first_episodes_mean']:>9.1f}{r['plateau']:>9.1f}{reach:>7}{best:>6}"
                     f"   {vs}")
    return "\n".join(lines)

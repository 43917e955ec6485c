"""Calibrated mission beliefs: a split-conformal covariance scale for the planner's online
DPGP (kestrel deviation; the thesis does not calibrate its predictions).

:meth:`DPGP.fit` holds out a tenth of its tracks and stores a split-conformal scale
(:mod:`ground.motion.dpgp.conformal`) that :meth:`DPGP.propagate` applies. A mission's model
learns online and never calls ``fit``, so it had no scale. Here the split is in time
(prequential): at the end of an episode, *before* the model learns the episode's tracks,
:func:`episode_scores` scores each track's observed span with the current model at the
cuts of :func:`~ground.motion.dpgp.conformal.holdout_scores` (a quarter, half and three
quarters of the way along; only where the target was seen, at the cut and at the horizon).
The model has not seen these tracks, so they are held-out scores, and no track is withheld
from learning (an offline-style random hold-out would withhold a tenth of a mission's few
tracks from the model; no seed is needed, the split is the order of the episodes). After
the model has learned the episode, :func:`store_scale` fits the scale on the scores of the
last ``prediction.calibration_max_tracks`` tracks for coverage
``prediction.calibration_level`` and stores it, with the score window, in the model's state
(``state_.calibration``): it is in the model file the mission state keeps
(:mod:`ground.missions.model_state`), so a restarted ground station reloads it, and
``DPGP.propagate`` applies it to the planner's beliefs and forecasts.

The forecast scored is the planner's: :meth:`DPGP.propagate` from the last observed fix
(initial covariance ``START_VAR`` I: an exact fix) with the pattern posterior of the history
(eqs. 3.8–3.9), the weights the planner uses, at ``HORIZON_STEPS`` mission steps (the search
looks 1–4 steps ahead; kestrel's choice). The scale multiplies the model's covariance; the
planner's process noise is added on top of it. Scores made by earlier, weaker models are
larger than the current model's would be, so a window of them errs on the wide side; the
window bounds how old they are.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ground.motion.base import Prediction
from ground.motion.dpgp import DPGP
from ground.motion.dpgp.conformal import fit_scores, holdout_scores, to_json
from ground.motion.partial import PartialTrajectory, observed_span
from kestrel.tracks.trajectory import Trajectory

HORIZON_STEPS = (1, 2, 3, 4, 6, 8)   # scored horizons, in mission steps (kestrel's choice)
START_VAR = 1e-6                     # m², the propagation's initial covariance (a fix)


def mission_model(planner: Any) -> DPGP | None:
    """The planner's online DPGP once it has patterns, unless calibration is off for it
    (``prediction.calibration_fraction`` = 0, as for :meth:`DPGP.fit`); else None (another
    planner, or nothing learned yet)."""
    model = getattr(getattr(planner, "predictor", None), "model", None)
    if (isinstance(model, DPGP) and getattr(model, "n_patterns_", 0) > 0
            and model.prediction.calibration_fraction > 0):
        return model
    return None


def _planner_forecast(model: DPGP, step: float):
    """``predict(history, horizons)`` as the planner forecasts: propagate from the last
    observed fix with the history's pattern posterior (the stored scale not applied)."""
    def predict(history: Trajectory, horizons: np.ndarray) -> Prediction:
        obs = history.observed_part()
        k = np.rint(np.asarray(horizons, float) / step).astype(int)
        means, covs = model.propagate(obs.xy[-1], START_VAR * np.eye(2),
                                      model.pattern_posterior(history), step, int(k.max()))
        return Prediction(means[k - 1], covs[k - 1])
    return predict


def episode_scores(planner: Any, step: float) -> list[dict[float, np.ndarray]]:
    """Before the planner learns its episode: per target track (observed span, at least 3
    fixes), the Mahalanobis² scores of the current model's forecasts by horizon (s). Empty
    when the planner has no DPGP with patterns."""
    model = mission_model(planner)
    if model is None:
        return []
    horizons = step * np.asarray(HORIZON_STEPS, float)
    doc = model.state_.calibration
    model.state_.calibration = None          # score the model's own covariances
    try:
        out = []
        for tid, b in planner.tracker.beliefs.items():
            tr = b.log.trajectory(tid)
            if int(tr.observed.sum()) < 3:
                continue
            span = observed_span(PartialTrajectory(tr, np.zeros((len(tr), 2)), 0.0))
            out.append(holdout_scores(_planner_forecast(model, step), [span.trajectory],
                                      horizons))
    finally:
        model.state_.calibration = doc
    return out


def store_scale(planner: Any, scores: list[dict[float, np.ndarray]], step: float) -> bool:
    """After the planner learned its episode: append the episode's ``scores`` to the window
    kept in the model state, keep the last ``prediction.calibration_max_tracks`` tracks,
    fit the scale on them and store both (``state_.calibration``). Returns whether a scale
    is stored (False until some horizon has enough scores)."""
    model = mission_model(planner)
    if model is None:
        return False
    p = model.prediction
    old = model.state_.calibration or {}
    window = list(old.get("online", {}).get("scores", []))
    window += [{str(h): v.tolist() for h, v in s.items()} for s in scores]
    window = window[-p.calibration_max_tracks:] if p.calibration_max_tracks else []
    pooled: dict[float, list[float]] = {}
    for rec in window:
        for h, v in rec.items():
            pooled.setdefault(float(h), []).extend(v)
    cal = fit_scores({h: np.asarray(v) for h, v in pooled.items()}, p.calibration_level)
    doc = to_json(cal, len(window)) or {}
    doc["online"] = {"step_s": float(step), "scores": window}
    model.state_.calibration = doc
    return cal is not None


def scale_record(planner: Any) -> dict[str, list[float]] | None:
    """The stored scale for a results JSON: ``{"horizons_s", "scale", "n"}`` (None: none)."""
    model = mission_model(planner)
    cal = None if model is None else model.calibration_
    if cal is None:
        return None
    return {"horizons_s": cal.horizons_s.tolist(), "scale": cal.scale.tolist(),
            "n": cal.n.astype(int).tolist()}

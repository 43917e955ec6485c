"""Saving and reloading a planner's learned motion model between ground-station runs.

Online learning (thesis §3.3.3) makes the model part of a mission's state: a ground station
killed after episode e must, when restarted, plan episode e + 1 with the model learned from
episodes 0 … e. After each episode :func:`save_planner_model` writes the model next to the
mission progress file (``ground.link.progress.MissionProgress``) and the progress names it;
:func:`load_planner_model` restores it into a fresh planner.

Formats (never pickle):

* ``dpgp`` — :func:`ground.motion.model_io.save_model` (NPZ with a JSON header; the loaded
  model predicts exactly as the saved one and keeps learning), and next to it
  ``…-partial.json``, the partial tracks whose completions online Algorithm 2 redraws at
  every refit (:func:`ground.motion.partial.add_partial`).
* ``markov`` — the Markov model is a deterministic function of its training trajectories
  (``MarkovModel.add_trajectory`` refits on all of them), so its file is those trajectories:
  versioned JSON ``{"format": "kestrel-markov-tracks", "version": 1, "params": {...},
  "trajectories": [{"track_id", "t", "xy", "observed"}, ...]}``; loading refits on them.
* ``pursuit`` / ``naive`` — stationary predictor, nothing learned, nothing saved (None).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from kestrel.atomic import write_atomic
from kestrel.cli import InputError

MARKOV_FORMAT = "kestrel-markov-tracks"
PARTIAL_FORMAT = "kestrel-dpgp-partial-tracks"
MARKOV_VERSION = 1


def _learned_model(planner: Any) -> Any | None:
    pred = getattr(planner, "predictor", None)
    if pred is None or getattr(pred, "n_learned_", 0) == 0:
        return None
    return getattr(pred, "model", None)


def save_planner_model(planner: Any, state_dir: str | os.PathLike[str],
                       episodes: int | None = None) -> Path | None:
    """Write ``planner``'s learned model into ``state_dir`` atomically; return its path, or
    None when the planner has nothing learned (pursuit, naive, or no usable track yet).
    With ``episodes`` the file name carries it (``model_dpgp-e3.npz``), so a new model never
    replaces the one the progress file still names."""
    model = _learned_model(planner)
    if model is None:
        return None
    d = Path(state_dir)
    tag = "" if episodes is None else f"-e{int(episodes)}"
    if planner.name == "dpgp":
        from ground.motion.model_io import save_model

        path = save_model(model, d / f"model_dpgp{tag}.npz")
        _write_atomic(_partials_path(path), json.dumps(_partials_doc(model)))
        return path
    if planner.name == "markov":
        trs = [{"track_id": str(tr.track_id), "t": np.asarray(tr.t, float).tolist(),
                "xy": np.asarray(tr.xy, float).tolist(),
                "observed": np.asarray(tr.observed, bool).tolist()}
               for tr in getattr(model, "trajectories_", [])]
        doc = {"format": MARKOV_FORMAT, "version": MARKOV_VERSION,
               "params": {"cell_size": model.cell_size, "n_cells": model.n_cells,
                          "n_velocity_bins": model.n_velocity_bins,
                          "self_transition_prior": model.self_transition_prior,
                          "dt": model.dt, "prune": model.prune},
               "trajectories": trs}
        return _write_atomic(d / f"model_markov{tag}.json", json.dumps(doc))
    raise ValueError(f"planner {planner.name!r} has a learned model of unknown kind "
                     f"{type(model).__name__}; it cannot be saved")


def persist_learning(planner: Any, prog: Any, state_dir: str | os.PathLike[str],
                     episodes: int) -> Path | None:
    """After an episode: save the model under a new name, then the progress naming it
    (``prog``: :class:`ground.link.progress.MissionProgress`), then remove older model files.

    A kill between the two writes leaves the progress naming the previous model with the
    counts that belong to it, so the restart reloads a consistent pair (the last episode's
    learning is then not in it: the restart resumes from the state before it); a kill after
    the progress write leaves an unused old file, removed the next time."""
    path = save_planner_model(planner, state_dir, episodes=episodes)
    if path is None:
        return None
    prog.model_path = path.name
    prog.extra["model_n_learned"] = int(planner.predictor.n_learned_)
    prog.extra["model_episodes"] = int(episodes)
    prog.save()
    keep = {path.name, _partials_path(path).name}
    for old in Path(state_dir).glob("model_*"):
        if old.name not in keep and old.suffix in (".npz", ".json"):
            old.unlink(missing_ok=True)
    return path


def load_planner_model(planner: Any, path: str | os.PathLike[str], n_learned: int) -> None:
    """Put the model saved at ``path`` into ``planner`` (built by ``make_planner`` with the
    same name); ``n_learned`` = episodes' tracks it had learned. :class:`InputError` on a
    missing or malformed file."""
    p = Path(path)
    if planner.name == "dpgp":
        from ground.motion.model_io import load_model

        planner.predictor.model = load_model(p)
        _load_partials(planner.predictor.model, _partials_path(p))
    elif planner.name == "markov":
        from ground.motion.baselines import MarkovModel
        from kestrel.tracks.trajectory import Trajectory

        try:
            doc = json.loads(p.read_text())
            if not isinstance(doc, dict) or doc.get("format") != MARKOV_FORMAT \
                    or doc.get("version") != MARKOV_VERSION:
                raise ValueError(f"not a {MARKOV_FORMAT} file (version {MARKOV_VERSION})")
            trs = [Trajectory(d["track_id"], np.asarray(d["t"], float),
                              np.asarray(d["xy"], float).reshape(-1, 2),
                              np.asarray(d["observed"], bool)) for d in doc["trajectories"]]
            model = MarkovModel(**doc["params"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise InputError(f"{p}: {exc}") from None
        planner.predictor.model = model.fit(trs) if trs else model
    else:
        raise InputError(f"{p}: planner {planner.name!r} has no learned model to load")
    planner.predictor.n_learned_ = int(n_learned)
    cache = getattr(planner.predictor, "_w_cache", None)
    if isinstance(cache, dict):  # pattern weights cached per target belong to the old model
        cache.clear()


def _write_atomic(path: Path, text: str) -> Path:
    return write_atomic(path, text)


def _partials_path(model_path: Path) -> Path:
    """The file next to a DPGP model file that keeps its partial tracks."""
    return model_path.with_name(model_path.stem + "-partial.json")


def _partials_doc(model: Any) -> dict[str, Any]:
    """The partial tracks online Algorithm 2 keeps with the model
    (``model.partial_tracks_``, :func:`ground.motion.partial.add_partial`), which the model
    file does not hold: versioned JSON ``{"format": PARTIAL_FORMAT, "version": 1,
    "tracks": [{"index", "track_id", "t", "xy", "observed", "observer_xy", "r_obs"}, ...]}``."""
    tracks = [{"index": int(i), "track_id": str(pt.trajectory.track_id),
               "t": pt.trajectory.t.tolist(), "xy": pt.trajectory.xy.tolist(),
               "observed": pt.trajectory.observed.tolist(),
               "observer_xy": pt.observer_xy.tolist(), "r_obs": float(pt.r_obs)}
              for i, pt in sorted(getattr(model, "partial_tracks_", {}).items())]
    return {"format": PARTIAL_FORMAT, "version": 1, "tracks": tracks}


def _load_partials(model: Any, path: Path) -> None:
    """Restore ``model.partial_tracks_`` from :func:`_partials_doc`'s file (none: a model
    saved without partial tracks). :class:`InputError` on a malformed file."""
    if not path.exists():
        return
    from ground.motion.partial import PartialTrajectory
    from kestrel.tracks.trajectory import Trajectory

    try:
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict) or doc.get("format") != PARTIAL_FORMAT:
            raise ValueError(f"not a {PARTIAL_FORMAT} file")
        model.partial_tracks_ = {
            int(r["index"]): PartialTrajectory(
                Trajectory(r["track_id"], np.asarray(r["t"], float),
                           np.asarray(r["xy"], float).reshape(-1, 2),
                           np.asarray(r["observed"], bool)),
                np.asarray(r["observer_xy"], float).reshape(-1, 2), float(r["r_obs"]))
            for r in doc["tracks"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: {exc}") from None

"""Versioned, self-describing model file for a fitted :class:`~ground.motion.dpgp.DPGP`.

Format: an uncompressed-or-compressed NumPy ``.npz`` archive (no pickle: every member is a
plain numeric or unicode array, loaded with ``allow_pickle=False``) whose member ``header``
is a JSON document::

    {"format": "kestrel-dpgp", "version": 1, "params": {...constructor arguments...},
     "alpha": ..., "dt": ..., "scale": {"extent": ..., "rms": [..]}, "track_ids": [...],
     "history_n_patterns": [...], "next_label": ..., "prior_median": [[..]],
     "rng_state": {...numpy PCG64 state...}, "arrays": {"X": "(P, 2) positions", ...}}

and the arrays hold the flow tuples of every training trajectory (concatenated, with their
lengths), the internal pattern label of each trajectory, each pattern's hyperparameters and
the eq. 3.9 Monte Carlo draws, so that a loaded model predicts exactly as the saved one and
can keep learning online. Writes are atomic (temporary file in the same directory, fsync,
``os.replace``). Any problem reading a file raises :class:`kestrel.cli.InputError`
naming the file. Retained partial-observability completion models
(``completion_models_``) are not stored; the saved model is the final Gibbs sample.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from ground.motion.dpgp import DPGP, N_DESC, _Pattern, descriptor
from ground.motion.dpgp_prior import DataScale, HyperPrior
from kestrel.atomic import write_npz_atomic
from kestrel.cli import InputError

FORMAT = "kestrel-dpgp"
OPTIONAL_ARRAYS = {"speeds"}
VERSION = 1

ARRAY_DOC = {
    "X": "(P, 2) float: positions of all flow tuples, trajectories concatenated",
    "Y": "(P, 2) float: trajectory derivatives (Δx/Δt, Δy/Δt) at X, divided by the "
         "trajectory's speed scale",
    "speeds": "(N,) float: speed scale s_i of each trajectory (1 unless normalise_speed; "
              "optional, files before it have none)",
    "lengths": "(N,) int: number of flow tuples of each trajectory",
    "z": "(N,) int: internal pattern label of each trajectory (-1: unusable)",
    "dts": "(Q,) float: sampling intervals of all trajectories, concatenated",
    "dt_lengths": "(N,) int: number of intervals of each trajectory",
    "pattern_labels": "(K,) int: internal labels of the patterns",
    "pattern_log_hyp": "(K, 2, 4) float: log (sigma_x, sigma_n, w_x, w_y) per output",
    "pattern_fitted_size": "(K,) int: pattern size at its last hyperparameter fit",
    "mc_hyp": "(n_mc, 2, 4) float: eq. 3.9 Monte Carlo hyperparameter draws",
    "lnew_s": "(N, n_mc) float: log-likelihood of each trajectory under each draw",
}


def _params(model: DPGP) -> dict:
    return {
        "alpha_prior": list(model.alpha_prior), "n_sweeps": model.n_sweeps,
        "n_mc": model.n_mc, "n_max": model.n_max, "dt": model.dt,
        "hyper_prior": None if model.hyper_prior is None else model.hyper_prior.to_dict(),
        "refit_every": model.refit_every, "random_state": model.random_state,
        "max_cond_points": model.max_cond_points, "max_fit_points": model.max_fit_points,
        "max_support": model.max_support, "support_spacing": model.support_spacing,
        "min_noise_rel": model.min_noise_rel,
        "include_noise": model.include_noise, "likelihood": model.likelihood,
        "shared_noise": model.shared_noise, "noise_model": model.noise_model,
        "history_points": model.history_points, "n_split_merge": model.n_split_merge,
        "track_effect": model.track_effect,
        "normalise_speed": model.normalise_speed, "min_speed": model.min_speed,
        "prediction_support": model.prediction_support, "n_nearest": model.n_nearest,
        "complete_tails": model.complete_tails,
        "min_length_resolution": model.min_length_resolution,
    }


def save_model(model: DPGP, path: str | os.PathLike) -> Path:
    """Write ``model`` (fitted) to ``path`` atomically; returns the path."""
    if not hasattr(model, "patterns_"):
        raise ValueError("cannot save an unfitted DPGP")
    path = Path(path)
    labels = sorted(model._patterns)
    N = len(model._X)
    header = {
        "format": FORMAT, "version": VERSION, "params": _params(model),
        "alpha": model.alpha_, "dt": model.dt_,
        "scale": {"extent": model.scale_.extent, "rms": list(map(float, model.scale_.rms)),
                  "resolution": model.scale_.resolution},
        "track_ids": list(model._ids), "history_n_patterns": list(model.history_n_patterns_),
        "next_label": model._next_label,
        "prior_median": np.asarray(model._prior_median).tolist(),
        "rng_state": model._rng.bit_generator.state, "arrays": ARRAY_DOC,
        "log_sn": None if model._log_sn is None else list(map(float, model._log_sn)),
    }
    arrays = {
        "header": np.array(json.dumps(header)),
        "X": np.concatenate(model._X) if N else np.zeros((0, 2)),
        "Y": np.concatenate(model._Y) if N else np.zeros((0, 2)),
        "lengths": np.array([len(x) for x in model._X], dtype=np.int64),
        "speeds": np.asarray(model._speeds, float).reshape(N),
        "z": np.array(model._z, dtype=np.int64),
        "dts": np.concatenate(model._dts) if N else np.zeros(0),
        "dt_lengths": np.array([len(d) for d in model._dts], dtype=np.int64),
        "pattern_labels": np.array(labels, dtype=np.int64),
        "pattern_log_hyp": (np.stack([model._patterns[k].log_hyp for k in labels])
                            if labels else np.zeros((0, 2, 4))),
        "pattern_fitted_size": np.array([model._patterns[k].fitted_size for k in labels],
                                        dtype=np.int64),
        "mc_hyp": model._mc_hyp,
        "lnew_s": model._lnew_s,
    }
    write_npz_atomic(path, arrays)
    return path


def _need(cond: bool, path: Path, what: str) -> None:
    if not cond:
        raise InputError(f"{path}: not a valid {FORMAT} model file: {what}")


def load_model(path: str | os.PathLike) -> DPGP:
    """Read a model written by :func:`save_model`; :class:`InputError` on any bad file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such model file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{path}: not a readable {FORMAT} model file ({exc})") from None
    _need("header" in data, path, "no header")
    try:
        header = json.loads(str(data["header"]))
    except (json.JSONDecodeError, TypeError) as exc:
        raise InputError(f"{path}: model header is not JSON ({exc})") from None
    _need(isinstance(header, dict) and header.get("format") == FORMAT, path, "wrong format")
    _need(header.get("version") == VERSION, path,
          f"unsupported version {header.get('version')!r} (this kestrel reads {VERSION})")
    for k in ARRAY_DOC:
        if k in OPTIONAL_ARRAYS:
            continue
        _need(k in data, path, f"missing array {k!r}")
    try:
        params = dict(header["params"])
        hp = params.pop("hyper_prior")
        params["alpha_prior"] = tuple(params["alpha_prior"])
        params.setdefault("track_effect", 0.0)   # files written before the parameter existed
        params.setdefault("min_length_resolution", 0.0)   # likewise: no resolution bound
        model = DPGP(**params, hyper_prior=None if hp is None else HyperPrior.from_dict(hp))
        model._reset()
        X, Y, lengths = data["X"], data["Y"], data["lengths"].astype(int)
        N = len(lengths)
        _need(X.ndim == 2 and X.shape[1] == 2 and X.shape == Y.shape, path, "bad X/Y shape")
        _need(int(lengths.sum()) == len(X) and np.all(lengths >= 0), path, "bad lengths")
        _need(np.all(np.isfinite(X)) and np.all(np.isfinite(Y)), path, "non-finite data")
        z = data["z"].astype(int)
        dtl = data["dt_lengths"].astype(int)
        _need(len(z) == N and len(dtl) == N and int(dtl.sum()) == len(data["dts"]), path,
              "inconsistent per-trajectory arrays")
        ids = list(header["track_ids"])
        _need(len(ids) == N, path, "track_ids length")
        labels = data["pattern_labels"].astype(int)
        lh = data["pattern_log_hyp"]
        fs = data["pattern_fitted_size"].astype(int)
        _need(lh.shape == (len(labels), 2, 4) and len(fs) == len(labels), path,
              "bad pattern arrays")
        _need(bool(np.all(np.isfinite(lh))), path, "non-finite hyperparameters")
        _need(set(z[z >= 0].tolist()) <= set(labels.tolist()), path,
              "trajectory assigned to an unknown pattern")
        mc = data["mc_hyp"]
        _need(mc.shape == (model.n_mc, 2, 4) and np.all(mc > 0), path, "bad mc_hyp")
        lnew_s = data["lnew_s"]
        _need(lnew_s.shape == (N, model.n_mc), path, "bad lnew_s")
        speeds = data["speeds"] if "speeds" in data else np.ones(N)
        _need(speeds.shape == (N,) and bool(np.all(speeds > 0)), path, "bad speeds")
        model._speeds = [float(v) for v in speeds]
        o = 0
        od = 0
        for i in range(N):
            model._X.append(X[o:o + lengths[i]].copy())
            model._Y.append(Y[o:o + lengths[i]].copy())
            model._dts.append(data["dts"][od:od + dtl[i]].copy())
            o += lengths[i]
            od += dtl[i]
        model._ids = [str(s) for s in ids]
        model._desc = (np.stack([descriptor(x) for x in model._X]) if N
                       else np.zeros((0, N_DESC, 2)))
        model._z = [int(v) for v in z]
        for lab, lhk, fk in zip(labels, lh, fs, strict=True):
            members = [i for i in range(N) if z[i] == lab]
            _need(len(members) > 0, path, f"pattern {lab} has no members")
            model._patterns[int(lab)] = _Pattern(members, lhk.copy(), fitted_size=int(fk))
        model._next_label = int(header["next_label"])
        model.alpha_ = float(header["alpha"])
        model.dt_ = float(header["dt"])
        sc = header["scale"]
        model.scale_ = DataScale(float(sc["extent"]), np.asarray(sc["rms"], float),
                                 float(sc.get("resolution", 0.0)))
        model._mc_hyp = mc.copy()
        model._lnew_s = lnew_s.copy()
        from scipy.special import logsumexp

        model._lnew = (logsumexp(lnew_s, axis=1) - np.log(model.n_mc)) if N else np.zeros(0)
        model._prior_median = np.asarray(header["prior_median"], float).reshape(2, 4)
        model.history_n_patterns_ = [int(v) for v in header["history_n_patterns"]]
        model._rng.bit_generator.state = header["rng_state"]
        model._log_sn = (None if header["log_sn"] is None
                         else np.asarray(header["log_sn"], float).reshape(2))
        _need(model.alpha_ > 0 and model.dt_ > 0, path, "alpha and dt must be > 0")
    except InputError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(f"{path}: not a valid {FORMAT} model file ({exc})") from None
    model._publish()
    return model

"""Versioned, self-describing model file for a fitted :class:`~ground.motion.dpgp.DPGP`.

Format (version 2): a NumPy ``.npz`` archive (no pickle: every member is a plain numeric or
unicode array, loaded with ``allow_pickle=False``) whose member ``header`` is a JSON
document::

    {"format": "kestrel-dpgp", "version": 2,
     "params": {"alpha_prior": [shape, rate], "dt": ..., "hyper_prior": {...} or null,
                "random_state": ..., "kernel": {...}, "sampler": {...},
                "approximations": {...}, "prediction": {...}},
     "state": {...the JSON-valued fields of DPGPState...}, "arrays": {name: description}}

The other members are the array-valued fields of :class:`~ground.motion.dpgp.state.DPGPState`
(ragged per-trajectory arrays concatenated, with ``<name>_lengths``) and the patterns
(``pattern_labels``, ``pattern_log_hyp``, ``pattern_fitted_size``; members follow from
``z``). Writing and reading iterate the state's fields by their declared storage kind, so a
loaded model predicts exactly as the saved one and can keep learning online. Writes are
atomic (:func:`kestrel.atomic.write_npz_atomic`). Retained partial-observability
completion models (``completion_models_``) are not stored; the saved model is the final Gibbs
sample.

Version 1 files (flat constructor parameters, state under other names) are converted on
reading; a version 1 file that used an option this kestrel no longer has
(``normalise_speed=True``, ``prediction_support="pattern"``, ``noise_model="white"``) is
refused. Any problem reading a file raises :class:`kestrel.cli.InputError`, one line naming
the file.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ground.motion.dpgp import DPGP
from ground.motion.dpgp.options import GROUPS
from ground.motion.dpgp.state import DPGPState, Pattern
from ground.motion.dpgp_prior import DataScale, HyperPrior
from kestrel.atomic import write_npz_atomic
from kestrel.cli import InputError
from kestrel.dirichlet import GammaPrior

FORMAT = "kestrel-dpgp"
VERSION = 2

ARRAY_DOC = {
    "X": "(P, 2) float: positions of all flow tuples, trajectories concatenated",
    "Y": "(P, 2) float: trajectory derivatives (dx/dt, dy/dt) at X",
    "dts": "(Q,) float: sampling intervals of all trajectories, concatenated",
    "<name>_lengths": "(N,) int: rows of each trajectory in the ragged array <name>",
    "z": "(N,) int: internal pattern label of each trajectory (-1: unusable)",
    "pattern_labels": "(K,) int: internal labels of the patterns",
    "pattern_log_hyp": "(K, 2, 4) float: log (sigma_x, sigma_n, w_x, w_y) per output",
    "pattern_fitted_size": "(K,) int: pattern size at its last hyperparameter fit",
    "mc_hyp": "(n_mc, 2, 4) float: eq. 3.9 Monte Carlo hyperparameter draws",
    "lnew_s": "(N, n_mc) float: log-likelihood of each trajectory under each draw",
    "prior_median": "(2, 4) float: hyperparameters at the prior median",
}


def _params(model: DPGP) -> dict[str, Any]:
    prior = GammaPrior.of(model.alpha_prior)
    out: dict[str, Any] = {
        "alpha_prior": [prior.shape, prior.rate], "dt": model.dt,
        "hyper_prior": None if model.hyper_prior is None else model.hyper_prior.to_dict(),
        "random_state": None if model.random_state is None else int(model.random_state)}
    for name in GROUPS:
        out[name] = getattr(model, name).to_dict()
    return out


def _encode(st: DPGPState, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Every stored field of ``st`` into the header's ``state`` and the arrays."""
    js: dict[str, Any] = {}
    for f in dataclasses.fields(st):
        kind, v = f.metadata["io"], getattr(st, f.name)
        if kind == "rng":
            js[f.name] = v.bit_generator.state
        elif kind == "ragged":
            tail = f.metadata["tail"]
            arrays[f.name] = (np.concatenate(v) if v else np.zeros((0, *tail))).astype(float)
            arrays[f"{f.name}_lengths"] = np.array([len(a) for a in v], dtype=np.int64)
        elif kind in ("strings", "json"):
            js[f.name] = [str(s) for s in v] if kind == "strings" else v
        elif kind == "ints":
            arrays[f.name] = np.array(v, dtype=np.int64)
        elif kind == "patterns":
            labels = sorted(v)
            arrays["pattern_labels"] = np.array(labels, dtype=np.int64)
            arrays["pattern_log_hyp"] = (np.stack([v[k].log_hyp for k in labels])
                                         if labels else np.zeros((0, 2, 4)))
            arrays["pattern_fitted_size"] = np.array([v[k].fitted_size for k in labels],
                                                     dtype=np.int64)
        elif kind == "scale":
            js[f.name] = None if v is None else {"extent": v.extent,
                                                 "rms": list(map(float, v.rms)),
                                                 "resolution": v.resolution}
        elif kind == "array":
            arrays[f.name] = np.asarray(v, float)
        elif kind == "optional_array":
            js[f.name] = None if v is None else list(map(float, v))
        elif kind != "derived":
            raise TypeError(f"DPGPState.{f.name}: no model-file encoding for kind {kind!r}")
    header["state"] = js


def save_model(model: DPGP, path: str | os.PathLike) -> Path:
    """Write ``model`` (fitted) to ``path`` atomically; returns the path."""
    if not hasattr(model, "patterns_"):
        raise ValueError("cannot save an unfitted DPGP")
    path = Path(path)
    header: dict[str, Any] = {"format": FORMAT, "version": VERSION, "params": _params(model),
                              "arrays": ARRAY_DOC}
    arrays: dict[str, np.ndarray] = {}
    _encode(model.state_, header, arrays)
    arrays["header"] = np.array(json.dumps(header))
    write_npz_atomic(path, arrays)
    return path


class _Bad(Exception):
    """A malformed file (turned into an InputError naming the file)."""


def _need(cond: bool, what: str) -> None:
    if not cond:
        raise _Bad(what)


def _model_from_params(params: dict[str, Any]) -> DPGP:
    hp = params.get("hyper_prior")
    kw: dict[str, Any] = {
        "alpha_prior": tuple(params["alpha_prior"]), "dt": params.get("dt"),
        "hyper_prior": None if hp is None else HyperPrior.from_dict(hp),
        "random_state": params.get("random_state")}
    for name, cls in GROUPS.items():
        kw[name] = cls.from_dict(dict(params[name]))
    return DPGP(**kw)


def _ragged(data: dict[str, np.ndarray], name: str, n: int | None) -> list[np.ndarray]:
    flat, lengths = data[name], data[f"{name}_lengths"].astype(int)
    _need(n is None or len(lengths) == n, f"{name}: {len(lengths)} trajectories")
    _need(bool(np.all(lengths >= 0)) and int(lengths.sum()) == len(flat), f"bad {name} lengths")
    _need(bool(np.all(np.isfinite(flat))), f"non-finite {name}")
    ends = np.cumsum(lengths)
    return [flat[e - k:e].copy() for k, e in zip(lengths, ends, strict=True)]


def _patterns(data: dict[str, np.ndarray], z: list[int]) -> dict[int, Pattern]:
    labels = data["pattern_labels"].astype(int)
    lh, fs = data["pattern_log_hyp"], data["pattern_fitted_size"].astype(int)
    _need(lh.shape == (len(labels), 2, 4) and len(fs) == len(labels), "bad pattern arrays")
    _need(bool(np.all(np.isfinite(lh))), "non-finite hyperparameters")
    _need({k for k in z if k >= 0} <= set(labels.tolist()),
          "trajectory assigned to an unknown pattern")
    out = {}
    for lab, lhk, fk in zip(labels, lh, fs, strict=True):
        members = [i for i, k in enumerate(z) if k == lab]
        _need(len(members) > 0, f"pattern {lab} has no members")
        out[int(lab)] = Pattern(members, lhk.copy(), fitted_size=int(fk))
    return out


def _decode_field(kind: str, name: str, js: dict[str, Any], data: dict[str, np.ndarray],
                  kw: dict[str, Any]) -> Any:
    """One stored field of the state from the file."""
    if kind == "rng":
        rng = np.random.default_rng()
        rng.bit_generator.state = js[name]
        return rng
    if kind == "ragged":
        return _ragged(data, name, len(kw["X"]) if "X" in kw else None)
    if kind == "strings":
        return [str(s) for s in js[name]]
    if kind == "json":
        return js[name]
    if kind == "ints":
        return [int(v) for v in data[name]]
    if kind == "patterns":
        return _patterns(data, kw["z"])
    if kind == "scale":
        sc = js[name]
        return None if sc is None else DataScale(float(sc["extent"]),
                                                 np.asarray(sc["rms"], float),
                                                 float(sc.get("resolution", 0.0)))
    if kind == "array":
        return np.asarray(data[name], float).copy()
    if kind == "optional_array":
        return None if js[name] is None else np.asarray(js[name], float)
    raise TypeError(f"DPGPState.{name}: no model-file decoding for kind {kind!r}")


def _decode(header: dict[str, Any], data: dict[str, np.ndarray]) -> DPGP:
    model = _model_from_params(dict(header["params"]))
    js = header["state"]
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(DPGPState):
        if f.metadata["io"] == "json" and f.name not in js:
            continue   # a field added after the file was written: its default
        if f.metadata["io"] != "derived":
            kw[f.name] = _decode_field(f.metadata["io"], f.name, js, data, kw)
    st = DPGPState(**kw)
    n, n_mc = len(st.X), model.sampler.n_mc
    _need(len(st.Y) == n and all(len(x) == len(y) and x.shape[1:] == (2,) == y.shape[1:]
                                 for x, y in zip(st.X, st.Y, strict=True)), "bad X/Y shape")
    _need(len(st.z) == n and len(st.dts) == n and len(st.ids) == n,
          "inconsistent per-trajectory arrays")
    _need(st.mc_hyp.shape == (n_mc, 2, 4) and bool(np.all(st.mc_hyp > 0)), "bad mc_hyp")
    _need(st.lnew_s.shape == (n, n_mc), "bad lnew_s")
    _need(st.prior_median.shape == (2, 4), "bad prior_median")
    _need(st.alpha > 0 and st.dt > 0, "alpha and dt must be > 0")
    st.alpha, st.dt, st.next_label = float(st.alpha), float(st.dt), int(st.next_label)
    st.history_n_patterns = [int(v) for v in st.history_n_patterns]
    st.rebuild_derived()
    model.state_ = st
    model.completion_models_ = []
    model.publish()
    return model


# -- version 1 ------------------------------------------------------------------------------
_V1_GROUPS = {"kernel": ("track_effect", "shared_noise", "min_noise_rel",
                         "min_length_resolution"),
              "sampler": ("n_sweeps", "refit_every", "n_split_merge", "n_mc"),
              "approximations": ("n_max", "max_cond_points", "max_fit_points", "likelihood"),
              "prediction": ("history_points", "n_nearest", "max_support", "support_spacing",
                             "include_noise")}
#: version-1 options this kestrel no longer has: name → the only value it can convert
_V1_REMOVED = {"normalise_speed": False, "prediction_support": "nearest",
               "noise_model": "persistent"}


def _convert_v1(header: dict[str, Any], data: dict[str, np.ndarray]
                ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A version-1 file as a version-2 (header, arrays) pair; ``_Bad`` if it used an
    option that no longer exists."""
    old = dict(header["params"])
    for name, value in _V1_REMOVED.items():
        if name in old and old[name] != value:
            raise _Bad(f"version 1 model with {name}={old[name]!r}, an option this kestrel "
                       f"no longer has; refit it")
    old.setdefault("track_effect", 0.0)            # files written before it existed
    old.setdefault("min_length_resolution", 0.0)   # likewise: no resolution bound
    params: dict[str, Any] = {k: old[k] for k in ("alpha_prior", "dt", "hyper_prior",
                                                   "random_state")}
    for group, names in _V1_GROUPS.items():
        params[group] = {k: old[k] for k in names}
    state = {"rng": header["rng_state"], "ids": header["track_ids"],
             "next_label": header["next_label"], "alpha": header["alpha"],
             "dt": header["dt"], "history_n_patterns": header["history_n_patterns"],
             "scale": header["scale"], "log_sn": header["log_sn"]}
    arrays = dict(data)
    for name, lengths in (("X", "lengths"), ("Y", "lengths"), ("dts", "dt_lengths")):
        arrays[f"{name}_lengths"] = data[lengths]
    arrays["prior_median"] = np.asarray(header["prior_median"], float).reshape(2, 4)
    return {"params": params, "state": state}, arrays


def _read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not path.is_file():
        raise InputError(f"{path}: no such model file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{path}: not a readable {FORMAT} model file ({exc})") from None
    if "header" not in data:
        raise InputError(f"{path}: not a valid {FORMAT} model file: no header")
    try:
        header = json.loads(str(data["header"]))
    except (json.JSONDecodeError, TypeError) as exc:
        raise InputError(f"{path}: model header is not JSON ({exc})") from None
    if not (isinstance(header, dict) and header.get("format") == FORMAT):
        raise InputError(f"{path}: not a valid {FORMAT} model file: wrong format")
    return header, data


def load_model(path: str | os.PathLike) -> DPGP:
    """Read a model written by :func:`save_model` (version 2, or version 1 converted);
    :class:`InputError` (one line, naming the file) on any bad or unsupported file."""
    path = Path(path)
    header, data = _read(path)
    version = header.get("version")
    if version not in (1, VERSION):
        raise InputError(f"{path}: {FORMAT} model file version {version!r} is not supported "
                         f"(this kestrel reads versions 1 and {VERSION})")
    try:
        if version == 1:
            header, data = _convert_v1(header, data)
        return _decode(header, data)
    except _Bad as exc:
        raise InputError(f"{path}: {FORMAT} model file version {version}: {exc}") from None
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(f"{path}: not a valid {FORMAT} model file version {version} "
                         f"({type(exc).__name__}: {exc})") from None

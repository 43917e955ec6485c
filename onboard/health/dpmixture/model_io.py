"""The cooling-behaviour model file: JSON, versioned, validated on load (never pickled).

Version 2 (written)::

    {"format": "kestrel-cooling-behaviour-model", "version": 2, "description": ...,
     "params": {"alpha_prior": {"shape": a, "rate": b},
                "prior": {"gamma_v": {"shape", "scale"}, "gamma_e": {"shape", "scale"},
                          "mu_v", "prec_v", "mu_e", "prec_e", "b3_grid"},
                "n_sweeps", "n_mc", "sigma_l", "random_state"},
     "normalisation": {...}, "alpha", "n_train", "mc_draws": [n_mc],
     "behaviours": [{"count", "b0", "c", "b3_index", "s_v", "d": [4], "s_e",
                     "train_remaining": [count]}, ...],
     "train_lives": [...], "life": {"grid_max", "pmf": [[...]], "initial_pmf": [...]}}

Version 1 (read) had the same content with the priors as flat ``params`` keys and
``alpha_prior`` as ``[shape, scale]``; it is read as the prior G(shape, rate = 1/scale),
the same distribution. Every problem is an :class:`~kestrel.cli.InputError` with a one-line
reason; :meth:`CoolingBehaviourModel.load` prefixes the file name.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

from kestrel.cli import InputError
from kestrel.dirichlet import GammaPrior
from onboard.health.curves import Normalisation
from onboard.health.dpmixture.prior import BehaviourPrior

FORMAT_NAME = "kestrel-cooling-behaviour-model"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
_NORM_KEYS = ("t_mean", "t_scale", "v_mean", "v_scale", "e_mean", "e_scale")


def _need(cond: bool, msg: str) -> None:
    if not cond:
        raise InputError(msg)


def _finite(x: Any, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    _need(bool(np.all(np.isfinite(a))), f"{what} must be finite numbers")
    return a


def read_json(path: str | os.PathLike[str]) -> Any:
    """The parsed JSON of ``path``; unreadable or malformed files → one-line InputError."""
    name = os.fspath(path)
    try:
        with open(name, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{name}: cannot read model: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{name}:{exc.lineno}: not a JSON model file ({exc.msg})") from exc


def encode_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """The ``params`` block of the file: constructor arguments (as from ``get_params``) in JSON
    form, every prior with its parameterisation spelled out (results files record it too)."""
    alpha_prior: GammaPrior = settings["alpha_prior"]
    prior: BehaviourPrior = settings["prior"]
    return {"alpha_prior": {"shape": alpha_prior.shape, "rate": alpha_prior.rate},
            "prior": prior.to_dict(),
            "n_sweeps": int(settings["n_sweeps"]), "n_mc": int(settings["n_mc"]),
            "sigma_l": float(settings["sigma_l"]), "random_state": settings["random_state"]}


def encode(settings: dict[str, Any], learned: dict[str, Any]) -> dict[str, Any]:
    """The version-2 JSON object of a fitted model (``settings`` as from ``get_params``)."""
    p = learned["params_"]
    counts, rems = learned["counts_"], learned["train_remaining_"]
    ages = learned.get("train_ages_")
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "description": "DP mixture of battery cooling behaviours (Joseph 2014, ch. 4); "
                       "parameters in normalised units x_n = (x - mean)/scale",
        "params": encode_settings(settings),
        "normalisation": learned["norm_"].to_dict(),
        "alpha": float(learned["alpha_"]),
        "n_train": int(learned["n_train_"]),
        "mc_draws": [float(x) for x in learned["mc_draws_"]],
        "behaviours": [
            {"count": int(counts[j]), "b0": float(p["b0"][j]), "c": float(p["c"][j]),
             "b3_index": int(p["g"][j]), "s_v": float(p["s_v"][j]),
             "d": [float(x) for x in p["d"][j]], "s_e": float(p["s_e"][j]),
             "train_remaining": [int(x) for x in rems[j]],
             **({} if ages is None else {"train_ages": [int(x) for x in ages[j]]})}
            for j in range(len(counts))],
        "train_lives": [int(x) for x in learned["train_lives_"]],
        "life": {"grid_max": int(learned["life_grid_"][-1]),
                 "pmf": [[float(x) for x in row] for row in learned["life_pmf_"]],
                 "initial_pmf": [float(x) for x in learned["initial_pmf_"]]},
    }


def _pair(value: Any, keys: tuple[str, str], what: str) -> tuple[float, float]:
    if isinstance(value, dict):
        return float(value[keys[0]]), float(value[keys[1]])
    _need(isinstance(value, list) and len(value) == 2, f"{what} must be a pair of numbers")
    return float(value[0]), float(value[1])


def _settings_v2(prm: dict[str, Any]) -> tuple[GammaPrior, BehaviourPrior]:
    pr = prm["prior"]
    prior = BehaviourPrior(
        gamma_v=_pair(pr["gamma_v"], ("shape", "scale"), "prior.gamma_v"),
        gamma_e=_pair(pr["gamma_e"], ("shape", "scale"), "prior.gamma_e"),
        mu_v=tuple(pr["mu_v"]), prec_v=tuple(pr["prec_v"]), mu_e=tuple(pr["mu_e"]),
        prec_e=tuple(pr["prec_e"]),
        b3_grid=tuple(_finite(pr["b3_grid"], "params.prior.b3_grid")))
    return GammaPrior.of(_pair(prm["alpha_prior"], ("shape", "rate"), "alpha_prior")), prior


def _settings_v1(prm: dict[str, Any]) -> tuple[GammaPrior, BehaviourPrior]:
    """Version 1: ``alpha_prior = [shape, scale]`` → G(shape, rate = 1/scale)."""
    shape, scale = _pair(prm["alpha_prior"], ("shape", "scale"), "alpha_prior")
    rate = 1.0 / scale if scale > 0 else math.inf
    _need(math.isfinite(rate) and rate > 0 and math.isfinite(shape) and shape > 0,
          f"version-1 alpha_prior (shape, scale) = ({shape}, {scale}) has no (shape, rate) "
          "equivalent")
    prior = BehaviourPrior(
        gamma_v=_pair(prm["gamma_v"], ("shape", "scale"), "gamma_v"),
        gamma_e=_pair(prm["gamma_e"], ("shape", "scale"), "gamma_e"),
        mu_v=tuple(prm["mu_v"]), prec_v=tuple(prm["prec_v"]), mu_e=tuple(prm["mu_e"]),
        prec_e=tuple(prm["prec_e"]), b3_grid=tuple(_finite(prm["b3_grid"], "params.b3_grid")))
    return GammaPrior(shape, rate), prior


def decode_settings(data: Any) -> dict[str, Any]:
    """Check format and version; the constructor arguments the file was fitted with."""
    _need(isinstance(data, dict), "model file must hold a JSON object")
    _need(data.get("format") == FORMAT_NAME,
          f"format is {data.get('format')!r}, expected {FORMAT_NAME!r}")
    version = data.get("version")
    _need(version in READABLE_VERSIONS,
          f"unsupported model version {version!r} (this reader: "
          f"{', '.join(map(str, READABLE_VERSIONS))})")
    prm = data["params"]
    try:
        alpha_prior, prior = (_settings_v1 if version == 1 else _settings_v2)(prm)
        n_sweeps, n_mc, sigma_l = int(prm["n_sweeps"]), int(prm["n_mc"]), float(prm["sigma_l"])
        _need(n_sweeps >= 1 and n_mc >= 1, "bad params: n_sweeps and n_mc must be >= 1")
        _need(sigma_l > 0 and math.isfinite(sigma_l), "bad params: sigma_l must be > 0")
    except ValueError as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"bad params: {exc}") from None
    return {"alpha_prior": alpha_prior, "prior": prior, "n_sweeps": n_sweeps, "n_mc": n_mc,
            "sigma_l": sigma_l, "random_state": prm.get("random_state")}


def _decode_ages(beh: list[Any], counts: np.ndarray) -> list[np.ndarray] | None:
    """Each behaviour's training ages (cycles survived), or None for files without them."""
    if not all(isinstance(b, dict) and "train_ages" in b for b in beh):
        return None
    ages = [np.asarray(b["train_ages"], dtype=np.int64) for b in beh]
    for j, (a, n) in enumerate(zip(ages, counts, strict=True)):
        _need(a.ndim == 1 and len(a) == n and bool(np.all(a >= 0)),
              f"behaviour {j}: train_ages must be {n} non-negative integers")
    return ages


def _decode_behaviours(beh: Any, g_len: int) -> tuple[dict[str, np.ndarray], np.ndarray,
                                                      list[np.ndarray]]:
    _need(isinstance(beh, list) and len(beh) >= 1, "behaviours must be a non-empty list")
    params: dict[str, list[Any]] = {k: [] for k in ("b0", "c", "g", "s_v", "d", "s_e")}
    counts, rems = [], []
    for j, b in enumerate(beh):
        _need(isinstance(b, dict), f"behaviour {j} is not an object")
        cnt, gi = int(b["count"]), int(b["b3_index"])
        _need(cnt >= 1, f"behaviour {j}: count must be >= 1")
        _need(0 <= gi < g_len, f"behaviour {j}: b3_index out of range")
        d = _finite(b["d"], f"behaviour {j}: d")
        _need(d.shape == (4,), f"behaviour {j}: d must have 4 numbers")
        s_v, s_e = float(b["s_v"]), float(b["s_e"])
        _need(math.isfinite(s_v) and s_v > 0 and math.isfinite(s_e) and s_e > 0,
              f"behaviour {j}: precisions must be > 0")
        rem = np.asarray(b["train_remaining"], dtype=np.int64)
        _need(rem.ndim == 1 and len(rem) == cnt and bool(np.all(rem >= 0)),
              f"behaviour {j}: train_remaining must be {cnt} non-negative integers")
        for key in ("b0", "c"):
            _finite(b[key], f"behaviour {j}: {key}")
            params[key].append(float(b[key]))
        params["g"].append(gi)
        params["s_v"].append(s_v)
        params["s_e"].append(s_e)
        params["d"].append(d)
        counts.append(cnt)
        rems.append(rem)
    out = {k: np.asarray(v) for k, v in params.items()}
    out["g"] = out["g"].astype(np.int64)
    return out, np.asarray(counts, dtype=np.int64), rems


def _decode_life(life: Any, n_behaviours: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    gmax = int(life["grid_max"])
    _need(gmax >= 1, "life.grid_max must be >= 1")
    pmf = _finite(life["pmf"], "life.pmf")
    _need(pmf.shape == (n_behaviours + 1, gmax + 1),
          f"life.pmf must be {n_behaviours + 1}x{gmax + 1}")
    _need(bool(np.all(pmf >= 0)) and bool(np.allclose(pmf.sum(axis=1), 1.0, atol=1e-6)),
          "life.pmf rows must be non-negative and sum to 1")
    init = _finite(life["initial_pmf"], "life.initial_pmf")
    _need(init.shape == (gmax + 1,) and bool(np.all(init >= 0))
          and abs(float(init.sum()) - 1.0) < 1e-6, "life.initial_pmf must be a pmf on grid")
    return np.arange(gmax + 1), pmf, init


def decode_learned(data: dict[str, Any], settings: dict[str, Any]) -> dict[str, Any]:
    """The learned attributes (names ending in ``_``) stored in a checked model file."""
    nd = data["normalisation"]
    vals = {k: float(nd[k]) for k in _NORM_KEYS}
    _finite(list(vals.values()), "normalisation")
    _need(all(vals[k] > 0 for k in ("t_scale", "v_scale", "e_scale")),
          "normalisation scales must be > 0")
    alpha = float(data["alpha"])
    _need(math.isfinite(alpha) and alpha > 0, "alpha must be > 0")
    mc_draws = _finite(data["mc_draws"], "mc_draws")
    _need(mc_draws.ndim == 1 and len(mc_draws) == settings["n_mc"],
          "mc_draws must have n_mc entries")
    params, counts, rems = _decode_behaviours(data["behaviours"], len(settings["prior"].grid))
    n_train = int(data["n_train"])
    _need(n_train == int(counts.sum()), "n_train != sum of behaviour counts")
    lives = np.asarray(data["train_lives"], dtype=np.int64)
    _need(lives.ndim == 1 and len(lives) >= 1, "train_lives must be a non-empty list")
    grid, pmf, init = _decode_life(data["life"], len(counts))
    return {"norm_": Normalisation(**vals), "alpha_": alpha, "mc_draws_": mc_draws,
            "params_": params, "counts_": counts, "n_behaviours_": len(counts),
            "n_train_": n_train, "train_remaining_": rems, "train_lives_": lives,
            "train_ages_": _decode_ages(data["behaviours"], counts),
            "life_grid_": grid, "life_pmf_": pmf, "initial_pmf_": init,
            "assignments_": None}  # training cycles are not part of the model

"""Prediction benchmark: every method predicts held-out tracks from cut points.

Protocol (``ground predict-eval``):

- every method is fitted once on the training tracks (``fit_s`` is that wall time);
- for every test track, ``n_cuts`` cut points at fractions ``i/(n_cuts+1)``, i = 1…n_cuts, of
  its duration, each moved back to the last fix at or before it (a history ends at a fix);
  a cut needs ≥ 2 fixes of history and at least the shortest horizon of future;
- the method sees the track up to the cut (``Trajectory.until``) and predicts positions at
  ``τ`` seconds after the cut; truth is the test track linearly interpolated at ``t_cut + τ``;
  a horizon ``h`` is scored at a cut only when ``t_cut + h ≤`` the track's last time;
- all methods are scored on the same (track, cut, horizon) triples.

Metrics per horizon ``h`` (metres; means over the scored cuts):

- **FDE** (final displacement error): ``‖x̂(h) − x(h)‖``;
- **ADE** (average displacement error): the mean of ``‖x̂(τ) − x(τ)‖`` over the evaluation
  grid ``τ ∈ {Δ, 2Δ, …} ∪ {h}`` with ``τ ≤ h`` (``Δ = ade_step_s``, default 30 s) — the
  error averaged over the predicted path up to the horizon;
- **NLL** (methods with a covariance): ``−log N(x(h); x̂(h), Σ(h))``
  ``= log 2π + ½ log|Σ| + ½ m²`` with ``m² = dᵀΣ⁻¹d`` (Σ regularised by 10⁻⁶ m² I);
  also its median (``nll_median``; the mean is sensitive to a few over-confident cuts);
- **inside95**: the fraction of cuts with ``m² ≤ χ²₂(0.95) = 5.991`` (true position inside the
  95 % ellipse); 0.95 when calibrated;
- ``predict_ms``: mean wall time of one ``predict`` call (all τ of one cut at once).

Method names (``--methods``): ``dpgp``, ``markov`` (40 cells across the data),
``markov:coarse`` (20), ``markov:fine`` (60), ``markov:<metres>`` (cell size), ``knn``,
``knnv``, ``gp`` (single-trajectory GP), ``pursuit``, ``cv``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ground.motion.calibration import CovarianceCalibration, chi2_2_ppf
from kestrel.cli import InputError
from kestrel.executor import Executor
from kestrel.tracks.trajectory import Trajectory

log = logging.getLogger(__name__)

CHI2_2_95 = chi2_2_ppf(0.95)   # 5.991
DEFAULT_METHODS = ("dpgp", "markov", "knn", "knnv", "gp", "pursuit", "cv")


def model_facts(model: object) -> dict:
    """What a fitted DPGP (or each chain of a :class:`~ground.motion.chains.DPGPChains`)
    chose from the data, for the results JSON: the resampling step (``resample_dt_s``, None
    for raw fixes), the integration step and the stored split-conformal scales
    (:mod:`ground.motion.dpgp.conformal`); empty for other methods."""
    chains = getattr(model, "chains_", None)
    models = list(chains) if chains else [model]
    if not all(hasattr(m, "resample_dt_") for m in models):
        return {}
    out = {"resample_dt_s": [m.resample_dt_ for m in models],
           "integration_dt_s": [m.dt_ for m in models],
           "stored_calibration": [m.state_.calibration for m in models]}
    return out if chains else {k: v[0] for k, v in out.items()}


def make_method(name: str, seed: int | None = None, dpgp_kwargs: dict | None = None):
    """A fresh, unfitted model for method ``name`` (see module docstring)."""
    from ground.motion import baselines as b

    base, _, arg = name.partition(":")
    if base == "markov":
        cells = {"": 40, "coarse": 20, "fine": 60}
        if arg in cells:
            return b.MarkovModel(n_cells=cells[arg])
        try:
            size = float(arg)
        except ValueError:
            raise InputError(f"unknown Markov resolution {arg!r} (coarse, fine or metres)"
                             ) from None
        if size <= 0:
            raise InputError(f"Markov cell size must be > 0, got {arg}")
        return b.MarkovModel(cell_size=size)
    if arg:
        raise InputError(f"method {base!r} takes no ':' option")
    if base == "dpgp":
        from ground.motion.dpgp import DPGP

        return DPGP(random_state=seed, **(dpgp_kwargs or {}))
    table: dict[str, Callable[[], object]] = {
        "knn": lambda: b.KNNFlow(),
        "knnv": lambda: b.KNNVelocityFlow(),
        "gp": lambda: b.SingleTrajectoryGP(),
        "pursuit": lambda: b.Pursuit(),
        "cv": lambda: b.ConstantVelocity(),
    }
    if base not in table:
        raise InputError(f"unknown method {name!r}; choose from dpgp, markov[:coarse|fine|M], "
                         f"{', '.join(table)}")
    return table[base]()


@dataclass(frozen=True)
class Cut:
    """One scored history: test track index, cut time, evaluation times, scored horizons."""

    track: int
    t_cut: float
    taus: np.ndarray
    horizons: np.ndarray


def make_cuts(tracks: Sequence[Trajectory], horizons: np.ndarray, n_cuts: int = 3,
              ade_step_s: float = 30.0) -> list[Cut]:
    """The cut points of the module docstring."""
    cuts = []
    h_all = np.sort(np.asarray(horizons, float))
    for ti, tr in enumerate(tracks):
        if len(tr) < 3:
            continue
        t0, t1 = tr.t[0], tr.t[-1]
        seen: set[float] = set()
        for i in range(1, n_cuts + 1):
            target = t0 + (t1 - t0) * i / (n_cuts + 1)
            k = int(np.searchsorted(tr.t, target, side="right")) - 1
            if k < 1:
                continue
            tc = float(tr.t[k])
            if tc in seen:
                continue
            seen.add(tc)
            hs = h_all[tc + h_all <= t1 + 1e-9]
            if len(hs) == 0:
                continue
            grid = np.arange(1, int(hs.max() // ade_step_s) + 1) * ade_step_s
            taus = np.unique(np.concatenate([grid, hs]))
            cuts.append(Cut(ti, tc, taus, hs))
    return cuts


def _gauss_scores(d: np.ndarray, cov: np.ndarray) -> tuple[float, float]:
    """(NLL, Mahalanobis²) of displacement ``d`` (2,) under N(0, cov)."""
    s = cov + 1e-6 * np.eye(2)
    det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
    if not np.isfinite(det) or det <= 0:
        return float("inf"), float("inf")
    inv = np.array([[s[1, 1], -s[0, 1]], [-s[1, 0], s[0, 0]]]) / det
    m2 = float(d @ inv @ d)
    return float(np.log(2 * np.pi) + 0.5 * np.log(det) + 0.5 * m2), m2


@dataclass
class MethodResult:
    """Per-method accumulators (one list per horizon)."""

    ade: dict[float, list[float]] = field(default_factory=dict)
    fde: dict[float, list[float]] = field(default_factory=dict)
    nll: dict[float, list[float]] = field(default_factory=dict)
    m2: dict[float, list[float]] = field(default_factory=dict)
    disp: dict[float, list[np.ndarray]] = field(default_factory=dict)   # x̂ − x (2,)
    cov: dict[float, list[np.ndarray]] = field(default_factory=dict)    # Σ (2, 2)
    fit_s: float = 0.0
    predict_s: list[float] = field(default_factory=list)
    has_cov: bool = False


def evaluate_method(model, train: Sequence[Trajectory], test: Sequence[Trajectory],
                    cuts: Sequence[Cut], prefitted: bool = False,
                    progress_cb: Callable | None = None) -> MethodResult:
    """Fit ``model`` on ``train`` (unless ``prefitted``) and score it on ``cuts``."""
    res = MethodResult()
    if not prefitted:
        t0 = time.perf_counter()
        model.fit(list(train))
        res.fit_s = time.perf_counter() - t0
    it = progress_cb(cuts) if progress_cb else cuts
    for c in it:
        tr = test[c.track]
        hist = tr.until(c.t_cut)
        s = time.perf_counter()
        pred = model.predict(hist, c.taus)
        res.predict_s.append(time.perf_counter() - s)
        truth = tr.position_at(c.t_cut + c.taus)
        err = np.linalg.norm(pred.mean - truth, axis=1)
        for h in c.horizons:
            j = int(np.searchsorted(c.taus, h))
            res.fde.setdefault(h, []).append(float(err[j]))
            res.ade.setdefault(h, []).append(float(err[: j + 1].mean()))
            if pred.cov is not None:
                res.has_cov = True
                d = pred.mean[j] - truth[j]
                nll, m2 = _gauss_scores(d, pred.cov[j])
                res.nll.setdefault(h, []).append(nll)
                res.m2.setdefault(h, []).append(m2)
                res.disp.setdefault(h, []).append(np.array(d, float))
                res.cov.setdefault(h, []).append(np.array(pred.cov[j], float))
    return res


def calibrated_summary(test: MethodResult, calibration: MethodResult, level: float = 0.95
                       ) -> dict:
    """Scores of ``test`` with covariances scaled by the split-conformal calibration
    (:mod:`ground.motion.calibration`) fitted on the ``calibration`` cuts' Mahalanobis²
    scores: ``{"level", "scale", "n_calibration", "inside", "nll", "nll_median"}`` by
    horizon. ``inside`` is the fraction of test cuts inside the scaled ``level`` ellipse
    (near ``level`` when calibration and test cuts are alike)."""
    cal = CovarianceCalibration.fit({h: np.asarray(v) for h, v in calibration.m2.items()},
                                    level)
    out: dict = {"level": level, "scale": {}, "n_calibration": {}, "inside": {},
                 "nll": {}, "nll_median": {}}
    thr = chi2_2_ppf(level)
    for h, c, n in zip(cal.horizons_s, cal.scale, cal.n, strict=True):
        if h not in test.disp:
            continue
        scored = [_gauss_scores(d, c * S) for d, S in zip(test.disp[h], test.cov[h],
                                                           strict=True)]
        nll = np.array([a for a, _ in scored])
        m2 = np.array([b for _, b in scored])
        k = _key(h)
        out["scale"][k], out["n_calibration"][k] = float(c), int(n)
        out["inside"][k] = float(np.mean(m2 <= thr))
        out["nll"][k], out["nll_median"][k] = float(np.mean(nll)), float(np.median(nll))
    return out


def _key(h: float) -> str:
    return str(int(h)) if float(h).is_integer() else repr(float(h))


def summarise(res: MethodResult) -> dict:
    """JSON-ready summary of one method (keys of the ``predict-eval`` contract)."""
    out: dict = {
        "ade": {_key(h): float(np.mean(v)) for h, v in sorted(res.ade.items())},
        "fde": {_key(h): float(np.mean(v)) for h, v in sorted(res.fde.items())},
        "n": {_key(h): len(v) for h, v in sorted(res.fde.items())},
        "fit_s": res.fit_s,
        "predict_ms": 1e3 * float(np.mean(res.predict_s)) if res.predict_s else 0.0,
    }
    if res.has_cov:
        out["nll"] = {_key(h): float(np.mean(v)) for h, v in sorted(res.nll.items())}
        out["nll_median"] = {_key(h): float(np.median(v)) for h, v in sorted(res.nll.items())}
        out["inside95"] = {_key(h): float(np.mean(np.asarray(v) <= CHI2_2_95))
                           for h, v in sorted(res.m2.items())}
    return out


@dataclass(frozen=True)
class EvalConfig:
    """Settings of :func:`run_predict_eval` (the ``ground predict-eval`` options).

    ``methods``: method names (:func:`make_method`); ``seed``: seeds every method;
    ``n_cuts`` / ``ade_step_s``: cut points per test track and the ADE step
    (:func:`make_cuts`); ``quiet``: no progress bars; ``dpgp_kwargs``: DPGP constructor
    arguments (e.g. :func:`ground.motion.dpgp.presets.preset_params` of a preset and its
    overrides); ``dpgp_chains`` > 1: "dpgp" is the average of that many independent chains
    (:class:`~ground.motion.chains.DPGPChains`, fitted in ``n_jobs`` processes, or on
    ``executor`` when given, e.g. a Ray cluster: one task per chain);
    ``calibration_level``: the coverage the calibrated covariances aim at.
    """

    methods: Sequence[str] = DEFAULT_METHODS
    seed: int | None = 0
    n_cuts: int = 3
    ade_step_s: float = 30.0
    quiet: bool = True
    dpgp_kwargs: dict | None = None
    dpgp_chains: int = 1
    n_jobs: int = 1
    calibration_level: float = 0.95
    executor: Executor | None = None


def run_predict_eval(
    train: Sequence[Trajectory],
    test: Sequence[Trajectory],
    horizons: Sequence[float],
    config: EvalConfig | None = None,
    *,
    models: dict[str, object] | None = None,
    calibration: Sequence[Trajectory] | None = None,
) -> dict:
    """The whole benchmark; returns the JSON document of ``ground predict-eval``.

    ``config``: the settings (:class:`EvalConfig`; default ``EvalConfig()``).
    ``models`` may supply already fitted models by method name (e.g. a DPGP loaded from a
    model file); those are not refitted, their ``fit_s`` is 0 and ``prefitted`` is true.
    ``calibration``: held-out tracks; every method with a covariance is also scored with
    its covariances calibrated on their cuts (:func:`calibrated_summary`, key
    ``"calibrated"``).
    """
    cfg = config if config is not None else EvalConfig()
    methods, seed, n_cuts, ade_step_s = cfg.methods, cfg.seed, cfg.n_cuts, cfg.ade_step_s
    quiet, dpgp_kwargs, dpgp_chains, n_jobs = (cfg.quiet, cfg.dpgp_kwargs, cfg.dpgp_chains,
                                               cfg.n_jobs)
    calibration_level = cfg.calibration_level
    from kestrel.progress import progress

    h = np.asarray(sorted(set(float(x) for x in horizons)))
    if len(h) == 0 or np.any(h <= 0):
        raise InputError("horizons must be positive")
    cuts = make_cuts(test, h, n_cuts=n_cuts, ade_step_s=ade_step_s)
    if not cuts:
        raise InputError("no test track is long enough for any horizon")
    cal_cuts = []
    if calibration is not None:
        cal_cuts = make_cuts(calibration, h, n_cuts=n_cuts, ade_step_s=ade_step_s)
        if not cal_cuts:
            raise InputError("no calibration track is long enough for any horizon")
    out: dict = {"methods": {}, "n_tracks": len({c.track for c in cuts}),
                 "n_test_tracks": len(test), "n_train_tracks": len(train), "n_cuts": len(cuts),
                 "horizons_s": [float(x) for x in h], "ade_step_s": ade_step_s, "seed": seed}
    for name in methods:
        pre = models is not None and name in models
        if pre:
            model = models[name]
        elif name == "dpgp" and dpgp_chains > 1:
            from ground.motion.chains import DPGPChains

            model = DPGPChains(dpgp_chains, seed, dpgp_kwargs, n_jobs, cfg.executor)
        else:
            model = make_method(name, seed, dpgp_kwargs)
        log.info("evaluating %s", name)
        res = evaluate_method(
            model, train, test, cuts, prefitted=pre,
            progress_cb=lambda it, name=name: progress(it, total=len(cuts), desc=name,
                                                       quiet=quiet))
        out["methods"][name] = summarise(res)
        out["methods"][name]["prefitted"] = pre
        out["methods"][name].update(model_facts(model))
        if cal_cuts and res.has_cov:
            log.info("calibrating %s", name)
            cres = evaluate_method(
                model, train, calibration, cal_cuts, prefitted=True,
                progress_cb=lambda it, name=name: progress(
                    it, total=len(cal_cuts), desc=f"{name} (calibration)", quiet=quiet))
            try:
                out["methods"][name]["calibrated"] = calibrated_summary(
                    res, cres, calibration_level)
            except ValueError as exc:
                raise InputError(f"--calibration: {exc}") from None
    if cal_cuts:
        out["n_calibration_cuts"] = len(cal_cuts)
    return out


def plot_results(doc: dict, out_dir: str) -> list[str]:
    """ADE and FDE vs horizon per method, PNG files in ``out_dir``; returns their paths."""
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for metric in ("ade", "fde"):
        fig, ax = plt.subplots(figsize=(6, 4))
        for name, m in doc["methods"].items():
            hs = [float(k) for k in m[metric]]
            ax.plot(hs, list(m[metric].values()), marker="o", label=name)
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel(f"{metric.upper()} (m)")
        ax.set_title(f"{metric.upper()} vs horizon ({doc['n_cuts']} cuts, "
                     f"{doc['n_tracks']} tracks)")
        ax.grid(alpha=0.3)
        ax.legend()
        p = os.path.join(out_dir, f"{metric}_vs_horizon.png")
        fig.tight_layout()
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths

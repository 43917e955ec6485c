"""The estimator facade :class:`DPGP` (scikit-learn conventions: ``__init__`` stores the
parameters, ``fit`` returns self, learned attributes end in ``_``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.special import logsumexp

from ground.motion.base import Prediction
from ground.motion.calibration import CovarianceCalibration
from ground.motion.dpgp.conformal import (
    HOLDOUT_SEED,
    fit_calibration,
    from_json,
    holdout_split,
    to_json,
)
from ground.motion.dpgp.hyperparameters import finish_ingest
from ground.motion.dpgp.likelihoods import loglik, new_loglik, new_loglik_samples
from ground.motion.dpgp.options import (
    DEFAULT_APPROXIMATIONS,
    DEFAULT_KERNEL,
    DEFAULT_PREDICTION,
    DEFAULT_SAMPLER,
    GROUPS,
    ApproximationOptions,
    KernelOptions,
    PredictionOptions,
    SamplerOptions,
    Settings,
)
from ground.motion.dpgp.prediction import (
    at_horizons,
    components,
    nearest_supports,
    predict_grid,
    propagate_grid,
    sample_paths,
    supports,
    time_grid,
)
from ground.motion.dpgp.presets import preset_params
from ground.motion.dpgp.proposal import SummaryStack
from ground.motion.dpgp.recent import own_tuples, recent_posterior
from ground.motion.dpgp.sampler import assign_sequential, sweep
from ground.motion.dpgp.state import DPGPState
from ground.motion.dpgp.step import AUTO, choose_dt
from ground.motion.dpgp.tuples import descriptor, observed, observed_runs, prepare
from ground.motion.dpgp_prior import DataScale, HyperPrior
from ground.motion.gp_threads import single_threaded
from ground.motion.moment_matching import PatternSupport, mix_gaussians
from kestrel.dirichlet import GammaPrior
from kestrel.tracks.trajectory import Trajectory


class DPGP:
    """Dirichlet-process mixture of GP motion patterns (thesis §3.1–3.2, Algorithm 1).

    Parameters
    ----------
    alpha_prior : GammaPrior or (shape, rate)
        Gamma prior on the DP concentration α (eqs. 3.6–3.7), shape ``a`` and **rate**
        ``b``: density ∝ α^(a−1) e^(−bα), mean a/b; α is resampled after every sweep
        (:func:`kestrel.dirichlet.resample_concentration`). The thesis gives no prior;
        Gamma(1, 1) is kestrel's choice.
    dt : "auto", float or None
        A number: tracks are resampled to this interval before their flow tuples are formed
        (a fixed Δt of the derivatives, §3.1.1, footnote 3) and prediction integrates with
        it. None: raw fixes, and the integration step is the median sampling interval of
        the training data. ``"auto"`` (default): chosen from the training data when the
        first trajectories are seen (:func:`ground.motion.dpgp.step.choose_dt`: raw fixes
        when they are regular, else a third of the median interval), stored as
        ``resample_dt_``.
    hyper_prior : HyperPrior or None
        Prior of a new pattern's hyperparameters in eq. 3.9 (default :class:`HyperPrior()`,
        scaled to the data; :mod:`ground.motion.dpgp_prior`).
    kernel : KernelOptions
        The kernel of eq. 3.4 (per-trajectory flow deviation ρ, pooled σ_n) and the bounds
        of its ML-II hyperparameters.
    sampler : SamplerOptions
        Sweeps per fit and online refit, the refit schedule, split–merge moves per sweep and
        the Monte Carlo size of eq. 3.9.
    approximations : ApproximationOptions
        N_max (§3.2.2, footnote 7), point caps, joint or marginal eq. 3.3.
    prediction : PredictionOptions
        History points, nearest members, support size and noise of :meth:`predict`.
    random_state : int or None
        Seed (``numpy.random.default_rng``); every draw of the sampler comes from it.

    Named configurations: :meth:`from_preset` (:data:`ground.motion.dpgp.PRESETS`).

    Attributes
    ----------
    state_ : DPGPState, everything learned (:mod:`ground.motion.dpgp.state`)
    patterns_ : list of dict ``{"members": int array, "hyperparameters": (2, 4)}``, largest
        pattern first
    assignments_ : (N,) pattern index of each training trajectory (−1: too short to use)
    n_patterns_ : int
    track_ids_ : list[str], the training trajectories' ids
    alpha_ : float, the current α
    history_n_patterns_ : list[int], pattern count after each added trajectory
    dt_ : float, integration step
    resample_dt_ : float or None, the resampling step in use (``dt``, or the one ``"auto"``
        chose; None: raw fixes)
    scale_ : DataScale
    calibration_ : CovarianceCalibration or None, the split-conformal scale :meth:`fit`
        stored (:mod:`ground.motion.dpgp.conformal`)
    completion_models_ : list of (weight, DPGP), retained Algorithm-2 states averaged by
        :meth:`predict` (set by :func:`ground.motion.partial.fit_partial`; empty otherwise)
    """

    def __init__(self, alpha_prior: GammaPrior | tuple[float, float] = (1.0, 1.0),
                 dt: float | str | None = AUTO,
                 hyper_prior: HyperPrior | None = None,
                 kernel: KernelOptions = DEFAULT_KERNEL,
                 sampler: SamplerOptions = DEFAULT_SAMPLER,
                 approximations: ApproximationOptions = DEFAULT_APPROXIMATIONS,
                 prediction: PredictionOptions = DEFAULT_PREDICTION,
                 random_state: int | None = None) -> None:
        self.alpha_prior = alpha_prior
        self.dt = dt
        self.hyper_prior = hyper_prior
        self.kernel = kernel
        self.sampler = sampler
        self.approximations = approximations
        self.prediction = prediction
        self.random_state = random_state
        self.settings()

    # ------------------------------------------------------------------ configuration
    @classmethod
    def from_preset(cls, name: str = "default", overrides: Mapping[str, Any] | None = None,
                    random_state: int | None = None) -> DPGP:
        """A DPGP configured by preset ``name`` (:data:`~ground.motion.dpgp.PRESETS`) with
        ``overrides`` on top, written with the constructor's names, dotted for the grouped
        options (``{"kernel.track_effect": 0.0, "sampler.n_sweeps": 2}``). ``ValueError`` on an
        unknown preset or name, or an invalid value."""
        return cls(random_state=random_state, **preset_params(name, overrides))

    def get_params(self) -> dict[str, Any]:
        """The constructor arguments (scikit-learn convention)."""
        return {"alpha_prior": self.alpha_prior, "dt": self.dt,
                "hyper_prior": self.hyper_prior, "kernel": self.kernel,
                "sampler": self.sampler, "approximations": self.approximations,
                "prediction": self.prediction, "random_state": self.random_state}

    def settings(self) -> Settings:
        """The parameters validated and resolved; ``ValueError`` naming a bad one."""
        if self.dt is not None and self.dt != AUTO and not (
                isinstance(self.dt, (int, float)) and np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be > 0, None (raw fixes) or {AUTO!r}, got {self.dt!r}")
        if self.hyper_prior is not None and not isinstance(self.hyper_prior, HyperPrior):
            raise ValueError("hyper_prior must be a HyperPrior or None")
        for name, cls in GROUPS.items():
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name} must be a {cls.__name__}")
        try:
            alpha_prior = GammaPrior.of(self.alpha_prior)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"alpha_prior must be (shape > 0, rate > 0): {exc}") from None
        return Settings(alpha_prior, self.hyper_prior or HyperPrior(), self._resolved_dt(),
                        self.kernel, self.sampler, self.approximations, self.prediction)

    def _resolved_dt(self) -> float | None:
        """The resampling step: ``dt``, or for ``"auto"`` the one chosen at the first fit
        (None before it)."""
        if self.dt == AUTO:
            st = getattr(self, "state_", None)
            return None if st is None else st.resample_dt
        return None if self.dt is None else float(self.dt)

    # ------------------------------------------------------------------ learned attributes
    @property
    def alpha_(self) -> float:
        return self.state_.alpha

    @property
    def dt_(self) -> float:
        return self.state_.dt

    @property
    def resample_dt_(self) -> float | None:
        return self.settings().dt

    @property
    def calibration_(self) -> CovarianceCalibration | None:
        """The stored split-conformal covariance scale (None: not calibrated)."""
        return from_json(self.state_.calibration)

    @property
    def scale_(self) -> DataScale | None:
        return self.state_.scale

    @property
    def history_n_patterns_(self) -> list[int]:
        return self.state_.history_n_patterns

    def _new_state(self, trajectories: Sequence[Trajectory]) -> Settings:
        """A fresh state (``dt="auto"``: the step chosen from ``trajectories``); returns the
        settings resolved with it."""
        cfg = self.settings()
        rdt = choose_dt(trajectories) if self.dt == AUTO else cfg.dt
        self.state_ = DPGPState.empty(self.random_state, cfg.alpha_prior.mean,
                                      rdt if rdt is not None else 1.0, cfg.sampler.n_mc)
        self.state_.resample_dt = rdt
        self.completion_models_: list[tuple[float, DPGP]] = []
        return self.settings()

    def _ingest(self, cfg: Settings, traj: Trajectory) -> int:
        """Append a trajectory's flow tuples (unassigned) to the state; returns its index."""
        st = self.state_
        X, Y = prepare(traj, cfg.dt)
        i = len(st.X)
        st.X.append(X)
        st.Y.append(Y)
        st.ids.append(str(traj.track_id))
        st.desc = np.concatenate([st.desc, descriptor(X)[None]], axis=0)
        st.dts.append(np.concatenate([np.diff(r.t) for r in observed_runs(traj)]))
        st.z.append(-1)
        if st.scale is not None:
            ls = new_loglik_samples(cfg, st, X, Y)
            st.lnew_s = np.vstack([st.lnew_s, ls[None]])
            st.lnew = np.append(st.lnew, new_loglik(cfg, ls))
        return i

    def publish(self) -> None:
        """Expose the learned attributes with patterns ordered by size (largest first)."""
        st = self.state_
        st.record_fits()
        labs = sorted(st.patterns, key=lambda k: (-len(st.patterns[k].members),
                                                  min(st.patterns[k].members)))
        st.order = labs
        pos = {lab: j for j, lab in enumerate(labs)}
        self.assignments_ = np.array([pos.get(z, -1) for z in st.z], dtype=int)
        self.patterns_ = [{"members": np.array(sorted(st.patterns[lab].members), dtype=int),
                           "hyperparameters": np.exp(st.patterns[lab].log_hyp)}
                          for lab in labs]
        self.n_patterns_ = len(labs)
        self.track_ids_ = list(st.ids)

    # ------------------------------------------------------------------ training
    @single_threaded
    def initialise(self, trajectories: Sequence[Trajectory]) -> DPGP:
        """Algorithm 1's initialisation: a fresh state, then every trajectory assigned in turn
        to its most likely pattern (the online rule of §3.2.3; with ``sampler.assignment=
        "mh"`` the most likely among the new pattern and the patterns a cheap approximation
        ranks first, :func:`~ground.motion.dpgp.mh.candidate_assign`); no sweeps."""
        cfg = self._new_state(trajectories)
        for tr in trajectories:
            self._ingest(cfg, tr)
        finish_ingest(cfg, self.state_)
        bank = SummaryStack.empty()
        for i in range(self.state_.n_trajectories):
            assign_sequential(cfg, self.state_, i, bank)
            self.state_.history_n_patterns.append(len(self.state_.patterns))
        self.publish()
        return self

    @single_threaded
    def fit(self, trajectories: Sequence[Trajectory]) -> DPGP:
        """Learn patterns from complete trajectories: :meth:`initialise`, then
        ``sampler.n_sweeps`` sweeps of Algorithm 1. With ``prediction.calibration_fraction``
        > 0 a random part of the trajectories (drawn with the fixed ``HOLDOUT_SEED``, so that
        chains of different seeds hold out the same ones) is held out of the fit and calibrates
        the predicted covariances (:mod:`ground.motion.dpgp.conformal`, stored as
        ``calibration_``)."""
        p = self.prediction
        # a fixed seed: chains fitted on the same tracks hold out the same ones
        fit_idx, held = holdout_split(len(trajectories), p.calibration_fraction,
                                      p.calibration_max_tracks, HOLDOUT_SEED)
        self.initialise([trajectories[i] for i in fit_idx])
        for _ in range(self.sampler.n_sweeps):
            self.sweep()
        if len(held):
            self._calibrate([trajectories[i] for i in held])
        return self

    def _calibrate(self, trajectories: Sequence[Trajectory]) -> bool:
        """Store the scale fitted on ``trajectories`` (none when they give too few scores);
        whether one was stored."""
        self.state_.calibration = None
        cal = fit_calibration(self._predict_raw, trajectories, self.state_.dt,
                              self.prediction.calibration_level)
        self.state_.calibration = to_json(cal, len(trajectories))
        return cal is not None

    def calibrate(self, trajectories: Sequence[Trajectory]) -> DPGP:
        """Fit and store the split-conformal covariance scale on ``trajectories``, which must
        be held out of the fit (:mod:`ground.motion.dpgp.conformal`; :meth:`fit` calls it on
        its own hold-out). ``ValueError`` if they give too few scores for
        ``prediction.calibration_level``."""
        self._check_fitted()
        if not self._calibrate(trajectories):
            raise ValueError(f"{len(trajectories)} calibration trajectories gave too few "
                             f"scores at every horizon")
        return self

    def sweep(self) -> DPGP:
        """One Gibbs sweep of Algorithm 1 (:func:`ground.motion.dpgp.sampler.sweep`)."""
        self._check_fitted()
        sweep(self.settings(), self.state_)
        self.publish()
        return self

    @single_threaded
    def add_trajectory(self, trajectory: Trajectory) -> DPGP:
        """Online update (§3.2.3): most-likely assignment; every ``sampler.refit_every``
        additions ``sampler.n_sweeps`` full sweeps (data scales and eq. 3.9 draws re-derived
        first)."""
        cfg = (self.settings() if hasattr(self, "state_")
               else self._new_state([trajectory]))
        st = self.state_
        self.completion_models_ = []   # retained partial-observability models are now stale
        i = self._ingest(cfg, trajectory)
        if st.scale is None or len(st.X) <= 2:
            finish_ingest(cfg, st)
        assign_sequential(cfg, st, i)
        st.history_n_patterns.append(len(st.patterns))
        n = len(st.X)
        if cfg.sampler.refit_every and n % cfg.sampler.refit_every == 0:
            finish_ingest(cfg, st)
            for _ in range(cfg.sampler.n_sweeps):
                sweep(cfg, st)
        self.publish()
        return self

    def snapshot(self) -> DPGP:
        """A copy of this fitted model with its own state (no completion models)."""
        self._check_fitted()
        snap = DPGP(**self.get_params())
        snap.state_ = self.state_.copy()
        snap.completion_models_ = []
        snap.publish()
        return snap

    # ------------------------------------------------------------------ queries
    def _check_fitted(self) -> None:
        if not hasattr(self, "patterns_"):
            raise RuntimeError("DPGP is not fitted; call fit() or add_trajectory() first")

    @single_threaded
    def log_likelihoods(self, history: Trajectory) -> np.ndarray:
        """log l(b_j; history) of eq. 3.3 for each pattern (K,) and the new-pattern integral
        of eq. 3.9 (last entry): (K+1,)."""
        self._check_fitted()
        cfg, st = self.settings(), self.state_
        X, Y = prepare(history, cfg.dt)
        desc = descriptor(X)
        out = [loglik(cfg, st, X, Y, desc, st.patterns[lab], None) for lab in st.order]
        out.append(new_loglik(cfg, new_loglik_samples(cfg, st, X, Y)))
        return np.asarray(out)

    @single_threaded
    def pattern_posterior(self, history: Trajectory) -> np.ndarray:
        """Eqs. 3.8–3.9 on a (partial) trajectory: posterior over the K patterns (in
        ``patterns_`` order) and a new pattern (last): (K+1,), sums to 1."""
        ll = self.log_likelihoods(history)
        lw = ll + np.log(np.append(self.state_.pattern_sizes(), self.state_.alpha))
        return np.exp(lw - logsumexp(lw))

    @single_threaded
    def prediction_weights(self, history: Trajectory) -> np.ndarray:
        """The mixture weights :meth:`predict` uses, (K+1,) with the new pattern last, sums
        to 1: with ``prediction.weight_window`` > 0 how well each pattern and the
        velocity-continuing new-pattern term explain the history's recent tuples
        (:mod:`ground.motion.dpgp.recent`, eqs. R.1–R.2); with 0, :meth:`pattern_posterior`
        (eqs. 3.8–3.9)."""
        self._check_fitted()
        cfg, st = self.settings(), self.state_
        if cfg.prediction.weight_window <= 0:
            return self.pattern_posterior(history)
        return recent_posterior(cfg, st, history)

    def pattern_support(self, j: int) -> PatternSupport:
        """The flow field of pattern ``j`` (``patterns_`` order) that :meth:`propagate` uses:
        its cached prediction support built from all members."""
        self._check_fitted()
        return supports(self.settings(), self.state_)[j]

    @single_threaded
    def flow(self, points: np.ndarray, weights: np.ndarray | None = None,
             include_noise: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Expected trajectory derivative at ``points (N, 2)`` weighted over patterns
        (§3.2.2): mean (N, 2) = Σ_j w_j μ_j and the mixture variance (N, 2) =
        Σ_j w_j (σ_j² + μ_j²) − mean² (eq. 3.5, with σ_n² when ``include_noise``, default
        ``prediction.include_noise``). ``weights`` (K,) or (K+1,) (last: new pattern, zero
        flow with the prior variance); default the DP prior weights."""
        self._check_fitted()
        cfg = self.settings()
        noise = cfg.prediction.include_noise if include_noise is None else include_noise
        pts = np.asarray(points, float).reshape(-1, 2)
        mean = np.zeros((len(pts), 2))
        second = np.zeros((len(pts), 2))
        for w, s in components(cfg, self.state_, weights):
            m, v = s.predict(pts, noise)
            mean += w * m
            second += w * (v + m * m)
        return mean, np.maximum(second - mean * mean, 0.0)

    def _history_tuples(self, cfg: Settings, obs: Trajectory
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The history's flow-tuple positions (all) and its last ``history_points`` tuples
        (eq. 3.3 conditions each derivative on the trajectory's own earlier points)."""
        X, Y = prepare(obs, cfg.dt)
        hp = cfg.prediction.history_points
        if hp <= 0:
            return X, np.zeros((0, 2)), np.zeros((0, 2))
        return X, X[-hp:], Y[-hp:]

    def _mode_weights(self, history: Trajectory, mode: str, weights: np.ndarray | None,
                      include_new: bool = True) -> np.ndarray:
        if mode not in ("average", "map"):
            raise ValueError(f"mode must be 'average' or 'map', got {mode!r}")
        w = self.prediction_weights(history) if weights is None else np.asarray(weights, float)
        K = self.n_patterns_
        if not include_new and K >= 1 and len(w) == K + 1:
            w = w[:K] if w[:K].sum() > 0 else np.ones(K)
        if mode == "map":
            w = np.eye(len(w))[int(np.argmax(w))]
        return w

    @single_threaded
    def predict(self, history: Trajectory, horizons_s: np.ndarray, mode: str = "average",
                weights: np.ndarray | None = None, include_new: bool | None = None
                ) -> Prediction:
        """Positions ``horizons_s`` seconds after the last observed point of ``history``:
        moment-matched Gaussians (one per pattern, L GP queries for L steps) mixed by
        :meth:`prediction_weights` (``mode="average"``; the recent-window weights of
        :mod:`ground.motion.dpgp.recent` or eqs. 3.8–3.9) or the most likely component
        only (``"map"``, footnote 8). The new-pattern component (``include_new``, default
        ``prediction.include_new``) continues the target's own velocity
        (``prediction.new_pattern_mean="velocity"``, :mod:`ground.motion.dpgp.fallback`) or
        stays where it is (``"zero"``, the thesis's prior). ``weights`` overrides the
        posterior. With completion models (Algorithm 2) their predictions are averaged
        (§3.3.2). Returns ``Prediction(mean (H, 2), cov (H, 2, 2))``."""
        pred = self._predict_raw(history, horizons_s, mode, weights, include_new)
        cal = self.calibration_
        if cal is None:
            return pred
        return Prediction(pred.mean, cal.apply(pred.cov, np.asarray(horizons_s, float)))

    def _predict_raw(self, history: Trajectory, horizons_s: np.ndarray, mode: str = "average",
                     weights: np.ndarray | None = None, include_new: bool | None = None
                     ) -> Prediction:
        """:meth:`predict` without the stored calibration."""
        self._check_fitted()
        if self.completion_models_:
            return self._predict_bma(history, horizons_s, mode, include_new)
        cfg, st = self.settings(), self.state_
        inc = cfg.prediction.include_new if include_new is None else bool(include_new)
        w = self._mode_weights(history, mode, weights, inc)
        obs = observed(history)
        if len(obs) == 0:
            raise ValueError("history has no observed point")
        x0 = obs.xy[-1]
        grid, h = time_grid(horizons_s, st.dt)
        X, hx, hy = self._history_tuples(cfg, history)
        own = own_tuples(history, cfg.prediction.velocity_fixes, cfg.dt)
        # x ← x + f(x) Δt, moment-matched
        mean, cov = predict_grid(cfg, st, x0, w, np.diff(grid, prepend=0.0), (hx, hy), X,
                                 own)
        return at_horizons(x0, grid, h, mean, cov)

    @single_threaded
    def propagate(self, mean: np.ndarray, cov: np.ndarray, weights: np.ndarray | None,
                  dt: float, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Planner interface: push ``N(mean (2,), cov (2, 2))`` through ``n_steps`` moment-
        matched steps of ``dt`` seconds per pattern, mixed with ``weights`` (K,) or (K+1,)
        (default DP prior weights). Returns means (n_steps, 2), covs (n_steps, 2, 2).

        Cost: components below the weight floor are dropped (renormalised); the others are
        propagated together in one batched pass per step
        (:func:`~ground.motion.moment_matching.propagate_stacked`) from padded per-pattern
        constants built once and cached until a pattern changes.

        With a stored calibration only the covariance the forecast adds is scaled,
        Σ̃(τ) = Σ(0) + c(τ)(Σ(τ) − Σ(0))
        (:meth:`~ground.motion.calibration.CovarianceCalibration.apply_increment`): the
        scales were fitted from a fix, and a filter that predicts step by step must not
        multiply its own covariance by c(Δt) at every step."""
        self._check_fitted()
        if not dt > 0 or n_steps < 0:
            raise ValueError("dt must be > 0 and n_steps >= 0")
        start = np.asarray(cov, float).reshape(2, 2)
        means, covs = propagate_grid(self.settings(), self.state_,
                                     np.asarray(mean, float).reshape(2), start, weights,
                                     np.full(int(n_steps), float(dt)))
        cal = self.calibration_
        if cal is not None and len(covs):
            covs = cal.apply_increment(covs, start, float(dt) * np.arange(1, len(covs) + 1))
        return means, covs

    @single_threaded
    def predict_samples(self, history: Trajectory, horizons_s: np.ndarray,
                        n_samples: int = 200, random_state: int | None = None,
                        mode: str = "average", weights: np.ndarray | None = None,
                        return_samples: bool = False, include_new: bool = False) -> Any:
        """Reference predictor of Joseph et al. (2010) (§3.1.1): a pattern per sample from
        the posterior, then repeatedly a derivative from the GP predictive at the current
        sampled position and a step ``x ← x + f Δt`` (N·L GP queries). Returns a
        :class:`Prediction` of the sample mean / covariance (and the samples (S, H, 2) if
        ``return_samples``)."""
        self._check_fitted()
        cfg, st = self.settings(), self.state_
        rng = np.random.default_rng(random_state)
        w = self._mode_weights(history, mode, weights, include_new)
        obs = observed(history)
        X, hx, hy = self._history_tuples(cfg, history)
        comps = components(cfg, st, w, nearest_supports(cfg, st, X, w))
        x0 = obs.xy[-1]
        grid, h = time_grid(horizons_s, st.dt)
        if len(hx):
            comps = [(wj, s.with_points(hx, hy)) for wj, s in comps]
        path = sample_paths(cfg, comps, x0, np.diff(grid, prepend=0.0), n_samples, rng)
        samples = np.empty((n_samples, len(h), 2))
        for j, hj in enumerate(h):
            if hj <= 0:
                samples[:, j] = x0
            else:
                samples[:, j] = path[int(np.searchsorted(grid, hj - 1e-9 * max(1.0, hj)))]
        mean = samples.mean(axis=0)
        dev = samples - mean
        cov = np.einsum("shi,shj->hij", dev, dev) / max(n_samples - 1, 1)
        pred = Prediction(mean, cov)
        return (pred, samples) if return_samples else pred

    def _predict_bma(self, history: Trajectory, horizons_s: np.ndarray, mode: str,
                     include_new: bool | None) -> Prediction:
        """Bayesian model average over retained completion models (§3.3.2)."""
        preds, ws = [], []
        for w, model in self.completion_models_:
            preds.append(model.predict(history, horizons_s, mode, include_new=include_new))
            ws.append(w)
        w = np.asarray(ws) / np.sum(ws)
        mean, cov = mix_gaussians(w, np.stack([p.mean for p in preds]),
                                  np.stack([p.cov for p in preds]))
        return Prediction(mean, cov)

"""DPGP: a Dirichlet-process mixture of Gaussian-process motion patterns (thesis §3.1–3.2).

Model (§3.1.1). Each trajectory ``tⁱ`` belongs to one motion pattern ``z_i``; a pattern is a
GP flow field (:mod:`ground.motion.gp`, eqs. 3.4–3.5) from positions to trajectory
derivatives; the patterns' prior weights come from a Dirichlet process with concentration α
(eqs. 3.2, 3.6–3.7), so the number of patterns is inferred.

Likelihood of a trajectory under a pattern (eq. 3.3). The product over the trajectory's points
of the predictive density of each derivative given the pattern's *other* trajectories and the
trajectory's own earlier points ``x_{1:t}``. By the chain rule this product is the *joint* GP
predictive density of all the trajectory's derivatives given the other trajectories,
computed exactly (:func:`ground.motion.gp.joint_log_predictive`); for a trajectory that is a
member of the pattern it is the leave-self-out density, which for patterns small enough to be
factorised once is read off the cached inverse (block leave-one-out, R&W §5.4.2)::

    log p(y_i | y_−i) = −½ α_iᵀ P_ii⁻¹ α_i + ½ log|P_ii| − m/2 log 2π,  P = K⁻¹, α = K⁻¹ y.

N_max approximation (§3.2.2, footnote 7). For a pattern with more than ``n_max`` other
trajectories, only the ``n_max`` trajectories nearest to the query (mean over the query's
descriptor points of the distance to the nearest descriptor point of the member) are
conditioned on. This bounds the cost of one likelihood by ``O((n_max·m)³)`` whatever the
pattern size. Deviation (cost bound on long tracks): if those trajectories hold more than
``max_cond_points`` points, each is thinned to every k-th point. A pattern whose points all
lie more than 7 length scales (per axis) from the query cannot influence it (kernel values
< 2·10⁻¹¹ σ²); its likelihood is then the GP prior predictive, computed without conditioning.

Inference (Algorithm 1, §3.2.2). Gibbs sweeps: each ``z_i`` is resampled from eq. 3.8 /
eq. 3.9; the new-pattern integral of eq. 3.9 is Monte Carlo over ``n_mc`` draws of the
hyperparameter prior (:class:`~ground.motion.dpgp_prior.HyperPrior`) using the GP prior
predictive (no data); a new pattern's hyperparameters are drawn from those samples weighted
by their likelihood (importance resampling, the posterior given that trajectory). After each
sweep every pattern's hyperparameters are set to maximum likelihood (gradient ascent, §3.2.2)
and α is resampled by the auxiliary-variable method of Escobar & West (1995, §6, eqs. 13–14),
the "standard Gibbs sampling technique" of Rasmussen (2000) the thesis cites, under a
Gamma(a, b) prior (shape a, rate b).

Online use (§3.2.3). :meth:`DPGP.add_trajectory` assigns a new trajectory to its most likely
pattern (eqs. 3.8–3.9; possibly a new one) and every ``refit_every`` additions runs
``n_sweeps`` full sweeps. ``fit`` uses the same sequential pass as its initialisation, then
``n_sweeps`` sweeps. A pattern's hyperparameters are also refitted when its size reaches a
power of two during the sequential pass (amortised O(1) refits per trajectory).

Prediction (§3.2.2 "Classification and Prediction"). :meth:`DPGP.pattern_posterior` applies
eqs. 3.8–3.9 to a partial trajectory; :meth:`DPGP.predict` integrates the flow forward from
the history's last point with moment matching (:mod:`ground.motion.moment_matching`), one
Gaussian per pattern mixed with the posterior weights (``mode="average"``) or only the most
likely pattern (``mode="map"``, footnote 8). Prediction uses, per pattern, at most
``max_support`` support points (greedy farthest-point subset, "subset of data", R&W §8.3.1)
so that one propagation step is cheap: by default (``prediction_support="nearest"``) taken
from the pattern's N_max members nearest to the history, as the likelihoods condition on
them; the planner's :meth:`DPGP.propagate` (no history) uses a cached subset of all members.

Speed (kestrel option, ``normalise_speed``). Derivatives may be divided by each track's own
speed scale before anything else sees them, so that patterns are speed-invariant paths;
prediction then multiplies the flow by the target's speed scale (see the class docstring).

Units: positions in metres, time in seconds (any consistent units work: every default is
scaled to the data, see :mod:`ground.motion.dpgp_prior`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cholesky, solve_triangular
from scipy.special import gammaln, logsumexp

from ground.motion.base import Prediction
from ground.motion.dpgp_prior import DataScale, HyperPrior
from ground.motion.gp import (
    JITTER,
    LOG_2PI,
    OutputFactor,
    joint_log_predictive,
    log_marginal_likelihood,
    log_predictive_from_kernels,
    marginal_log_predictive,
    optimize_output,
    prior_log_predictive_batch,
    se_from_d2,
    sq_diffs,
    track_effect_factor,
)
from ground.motion.gp_threads import single_threaded
from ground.motion.moment_matching import (
    PatternSupport,
    StackedSupports,
    mix_gaussians,
    propagate_stacked,
)
from kestrel.tracks.trajectory import Trajectory

log = logging.getLogger(__name__)

N_DESC = 8          # descriptor points per trajectory (nearest-trajectory distance)
# Mixture components whose normalised weight is below WEIGHT_FLOOR are dropped before
# prediction / propagation and the rest renormalised (the largest is always kept). With
# dropped mass ε ≤ K·1e-3 this moves the mixture mean by at most ε/(1−ε)·max_j |μ_j − μ| and
# saves one component's propagation each (a component of weight 1e-3 at 1 km from the rest
# shifts the mean by ~1 m).
WEIGHT_FLOOR = 1e-3
STACK_CACHE_SIZE = 16   # stacked-support sets kept for propagate (see _propagate_grid)


def prepare(traj: Trajectory, dt: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Flow-field tuples of one track: positions (m, 2) and derivatives (m, 2) from
    consecutive *observed* points (§3.1.1), after optional resampling to a fixed ``dt``."""
    tr = traj.observed_part() if not traj.observed.all() else traj
    if len(tr) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    if dt is not None:
        tt = np.arange(tr.t[0], tr.t[-1] + 1e-9 * max(1.0, dt), dt)
        if len(tt) < 2:
            tt = np.array([tr.t[0], tr.t[-1]])
        tr = Trajectory(tr.track_id, tt, tr.position_at(tt))
    return tr.derivatives()


def track_speed(Y: np.ndarray, floor: float) -> float | None:
    """A track's speed scale ``s = max(mean_k |y_k|, floor)`` from its derivative tuples
    ``Y (m, 2)`` (m/s), or None when it has none (:attr:`DPGP.normalise_speed`)."""
    if len(Y) == 0:
        return None
    return max(float(np.mean(np.sqrt((Y * Y).sum(axis=1)))), float(floor))


def _above_floor(w: np.ndarray) -> np.ndarray:
    """Mixture components kept for prediction, for normalised weights ``w``: those at or
    above ``WEIGHT_FLOOR`` (the most likely one always)."""
    return w >= min(WEIGHT_FLOOR, float(w.max()))


def descriptor(X: np.ndarray) -> np.ndarray:
    """``N_DESC`` points (N_DESC, 2) spread along a trajectory's positions (index order)."""
    if len(X) == 0:
        return np.zeros((N_DESC, 2))
    idx = np.round(np.linspace(0, len(X) - 1, N_DESC)).astype(int)
    return X[idx]


def traj_distance(q: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Distance from a query descriptor ``q (P, 2)`` to member descriptors ``D (M, P, 2)``:
    mean over the query points of the distance to the member's nearest point; (M,)."""
    diff = q[None, :, None, :] - D[:, None, :, :]          # (M, P, P, 2)
    d = np.sqrt((diff * diff).sum(-1)).min(axis=2)          # (M, P)
    return d.mean(axis=1)


@dataclass
class _Cache:
    """Exact factorisation of all of a small pattern's points (both outputs)."""

    X: np.ndarray
    facs: list[OutputFactor]
    P: list[np.ndarray]
    offsets: dict[int, tuple[int, int]]


@dataclass
class _Pattern:
    members: list[int]
    log_hyp: np.ndarray                 # (2, 4)
    cache: _Cache | None = None
    support: PatternSupport | None = None
    fitted_size: int = 0                # size at the last hyperparameter fit
    bbox: np.ndarray | None = None      # (4,) x0, y0, x1, y1 of all member points

    def invalidate(self) -> None:
        self.cache = None
        self.support = None
        self.bbox = None


class DPGP:
    """Dirichlet-process mixture of GP motion patterns (module docstring has the maths).

    Parameters
    ----------
    alpha_prior : (a, b)
        Gamma prior on α, shape ``a`` and rate ``b`` (mean a/b).
    n_sweeps : int
        Gibbs sweeps in :meth:`fit` and at every online refit (thesis: 5, "samples generally
        stopped changing after the first 2 sweeps").
    n_mc : int
        Monte Carlo draws of the hyperparameter prior for eq. 3.9.
    n_max : int
        N_max of §3.2.2: at most this many nearest trajectories of a pattern are conditioned on.
    dt : float or None
        If given, tracks are resampled to this interval and prediction integrates with it;
        otherwise the integration step is the median sampling interval of the training data.
    hyper_prior : HyperPrior or None
        Prior of a new pattern's hyperparameters (default :class:`HyperPrior()`, data-scaled).
    refit_every : int
        Online: run ``n_sweeps`` sweeps after every ``refit_every`` added trajectories
        (thesis: 10). 0 disables.
    random_state : int or None
        Seed (``numpy.random.default_rng``).
    max_cond_points : int
        Cap on conditioning points per likelihood (thinning, see module docstring).
    max_fit_points : int
        Cap on points used to fit one pattern's hyperparameters (random members, thinned).
    max_support : int
        At most this many support points per pattern for prediction / propagation ...
    support_spacing : float
        ... chosen by farthest-point selection until every pattern point is within
        ``support_spacing × min(w_x, w_y)`` of one (the flow varies little below that);
        moment matching then also skips support points more than ~4.5 length scales away,
        so a propagation step costs what the *local* support costs.
    min_noise_rel : float
        Lower bound of σ_n relative to the derivative RMS (numerical conditioning).
    include_noise : bool
        Add σ_n² to the derivative variance when propagating (the target's own variation).
    noise_model : "white" or "persistent"
        How σ_n enters multi-step prediction. ``"white"``: independent per step (the GP noise
        model; position variance from noise grows like t·Δt σ_n²). ``"persistent"``
        (default; kestrel deviation, for calibration on real tracks whose speed offsets last
        minutes): the noise-free moment-matched covariance plus ``t² σ_n²``; the sampling
        reference then draws one offset per path. On NY Harbor AIS (800 training trips, 92
        test cuts) it raised the 95 %-ellipse coverage at 5/10 min from 0.77 to 0.89 and
        lowered the NLL from 17.8 to 17.1 at unchanged ADE.
    history_points : int
        :meth:`predict` also conditions each pattern's flow on the last ``history_points``
        flow tuples of the history itself (the trajectory's own earlier points, as eq. 3.3
        conditions on ``x_{1:t}``), so the target's current velocity informs the flow near
        it; 0 disables. :meth:`propagate` (no history) is unaffected. On NY Harbor AIS
        (800 training trips of Dec 1–6, 92 cuts of Dec 7 trips; chosen on those same cuts)
        the 5/10-min errors were 1076/1893 m with 0 and 877/1604 m with 5 (1–10 all within
        ~10 %), constant velocity 972/2154 m.
    shared_noise : bool
        One σ_n per output for all patterns, pooled over the trajectory set after each
        sweep's fits (§3.2.3 "the noise parameter σ_n … was fit from the current trajectory
        set"); otherwise each pattern has its own.
    likelihood : "joint" or "marginal"
        ``"joint"`` (default): eq. 3.3 read literally — each derivative conditioned on the
        pattern's other trajectories *and* the query's own earlier points, i.e. the joint GP
        predictive. ``"marginal"``: the product of pointwise predictive densities given the
        other trajectories only (ignores within-trajectory correlation; merges more). On
        BLOCKS (100 tracks, resampled to dt = 30 s, ``track_effect=0``) joint gave 8
        patterns with co-clustering errors 0.32 / 0.02, marginal 4 patterns with
        0.00 / 0.22 (thesis: 0.26 / 0.16).
    n_split_merge : int
        Split–merge Metropolis–Hastings moves (Jain & Neal 2004) per sweep, after the Gibbs
        scan of the assignments (see :meth:`_split_merge`); 0 is the thesis's plain Gibbs
        sampler. Single-trajectory Gibbs moves rarely undo a pattern that mixes two flows
        (moving one trajectory out at a time is improbable); a split–merge move proposes
        the whole reassignment at once. Default 10 (since stop 11): on BLOCKS (100 tracks,
        ``ground clusters`` protocol, seeds 0–4) it takes the count from 3–4 to 5 on every
        seed with ``track_effect=0.01``. With the thesis's kernel (``track_effect=0``) it
        gave *more* patterns (10 vs 8, speed bands: the generator draws a per-target speed
        in 4–6 m/s, and the flow field with white noise σ_n scores a persistent speed
        offset as a different flow; ``track_effect`` models it).
    track_effect : float
        ρ ≥ 0, a per-trajectory flow deviation (kestrel deviation from eq. 3.4: a
        hierarchical GP). Trajectory i of a pattern follows ``f_i = f + g_i`` with
        ``g_i ~ GP(0, ρ k)`` independent per trajectory, so the signal kernel between
        points of trajectories i and j is ``k (1 + ρ δ_ij)``
        (:func:`ground.motion.gp.track_effect_factor`). It lets a target that drives a
        pattern's route ~10 % faster or slower than the others (√ρ = 0.1 at the default
        0.01) belong to it; with ρ = 0 (the thesis's kernel) and a small σ_n a steady speed
        offset costs hundreds of nats over a trajectory, so every speed band becomes a
        pattern of its own. A large ρ merges instead: at ρ = 0.04 (the default until stop
        10) BLOCKS destinations whose routes share their first two thirds merge (3–4
        patterns for 6). ρ enters every likelihood (eqs. 3.3, 3.9), the leave-one-out
        cache, the hyperparameter fits and split–merge. Prediction propagates the new
        target's own flow ``f + g_*``: prior variance (1 + ρ) σ², and covariance (1 + ρ) k
        with its own history points (:class:`~ground.motion.moment_matching.PatternSupport`);
        Algorithm-2 gap filling uses the population flow ``f``. Measurements are in the
        README (BLOCKS clustering, CORRIDOR learning speed, NY Harbor prediction). The
        mission planner keeps ρ = 0.04 without split–merge
        (:data:`ground.planner.policies.MISSION_DPGP_PARAMS`).
    normalise_speed : bool
        Speed-invariant patterns (kestrel deviation from §3.1.1, a change of variables, not
        of the kernel): trajectory i's derivatives are divided by its own speed scale
        ``s_i = max(mean_k |y_ik|, min_speed)`` (:func:`track_speed`), so a pattern is a
        field of *relative* velocity (direction and the route's speed profile) shared by
        targets that drive the route at different speeds. Every likelihood (eqs. 3.3,
        3.9) of trajectory i sees the same scaled data under every pattern, so the Gibbs
        conditionals compare patterns on a common footing (the Jacobian ``Π s_i⁻²`` is
        the same for all of them). Prediction and classification scale the history with
        its own ``s_*`` and integrate ``x ← x + s_* f(x) Δt``; :meth:`propagate` and
        :meth:`flow` use ``speed`` (default :attr:`speed_ref_`, the median training
        ``s_i``). Algorithm-2 gap filling walks the pattern at the track's own ``s_i``.
        With it the thesis's kernel (``track_effect=0``) no longer turns speed bands into
        patterns (README: BLOCKS clustering).
    min_speed : float
        Floor of the speed scale (m/s), so that a (nearly) stationary track does not blow
        up its scaled derivatives.
    prediction_support : "nearest" or "pattern"
        What :meth:`predict` conditions each pattern's flow on. ``"nearest"`` (default):
        the ``n_nearest`` members nearest to the history (the N_max approximation of
        §3.2.2 that the likelihoods use, applied to prediction), reduced to at most
        ``max_support`` points as the cached support is, and factorised per call (patterns
        whose weight is below the mixture floor are skipped). ``"pattern"``: the pattern's
        cached support, ``max_support`` farthest points of *all* its members. A pattern
        that spans a whole harbour then predicts from a coarse subset in which the
        target's own route is a few points, and the zero-mean flow between them shrinks;
        on NY Harbor AIS (1000 training trips, 135 cuts) "nearest" cut the 5/10-min ADE
        from 525/958 m to 476/901 m, on BLOCKS it changed 17.3/28.5/59.7/73.4 m to
        18.0/29.5/60.9/77.9 m at 30–240 s. :meth:`propagate` (the planner, no history)
        always uses the cached supports.
    n_nearest : int or None
        Members per pattern for ``prediction_support="nearest"`` (None: ``n_max``).
    complete_tails : bool
        Algorithm 2 (:mod:`ground.motion.partial`) also completes the unobserved fixes
        before the first and after the last observation (True, the thesis's Algorithm 2 as
        written), or learns a partial track over its observed span only, interior gaps
        completed (False, default; kestrel deviation). A tail has no observation to bridge
        to, so its draw walks out of the pattern's data, where eq. 3.5's variance is the
        prior's; such a completion fits no pattern and opens its own. BLOCKS missions
        (5 × 100 episodes): 13–31 patterns at the end (mean 20) instead of 35–72 (mean 60),
        mean reward 335.5 ± 2.9 against 334.4 ± 3.3 (paired +1.1 ± 1.4), decisions about
        1.5× faster.
    min_length_resolution : float
        Length scales are bounded below by this multiple of the data's resolution, the
        median nearest-neighbour distance between flow-tuple positions (default 1; 0: only
        the 10⁻³ × extent bound). Kestrel deviation, see :meth:`_bounds`.

    Attributes
    ----------
    patterns_ : list of dict ``{"members": int array, "hyperparameters": (2, 4)}``
    assignments_ : (N,) pattern index of each training trajectory (−1: too short to use)
    alpha_ : float
    n_patterns_ : int
    history_n_patterns_ : list[int], pattern count after each added trajectory
    dt_ : float, integration step
    scale_ : DataScale
    speed_ref_ : float, median speed scale of the training tracks (1 without
        ``normalise_speed``)
    """

    def __init__(self, alpha_prior: tuple[float, float] = (1.0, 1.0), n_sweeps: int = 5,
                 n_mc: int = 20, n_max: int = 10, dt: float | None = None,
                 hyper_prior: HyperPrior | None = None, refit_every: int = 10,
                 random_state: int | None = None, max_cond_points: int = 200,
                 max_fit_points: int = 300, max_support: int = 100,
                 support_spacing: float = 0.5,
                 min_noise_rel: float = 0.01, include_noise: bool = True,
                 likelihood: str = "joint", shared_noise: bool = True,
                 noise_model: str = "persistent", history_points: int = 5,
                 n_split_merge: int = 10, track_effect: float = 0.01,
                 normalise_speed: bool = False, min_speed: float = 0.1,
                 prediction_support: str = "nearest", n_nearest: int | None = None,
                 complete_tails: bool = False, min_length_resolution: float = 1.0) -> None:
        self.alpha_prior = alpha_prior
        self.n_sweeps = n_sweeps
        self.n_mc = n_mc
        self.n_max = n_max
        self.dt = dt
        self.hyper_prior = hyper_prior
        self.refit_every = refit_every
        self.random_state = random_state
        self.max_cond_points = max_cond_points
        self.max_fit_points = max_fit_points
        self.max_support = max_support
        self.support_spacing = support_spacing
        self.min_noise_rel = min_noise_rel
        self.include_noise = include_noise
        self.likelihood = likelihood
        self.shared_noise = shared_noise
        self.noise_model = noise_model
        self.history_points = history_points
        self.n_split_merge = n_split_merge
        self.track_effect = track_effect
        self.normalise_speed = normalise_speed
        self.min_speed = min_speed
        self.prediction_support = prediction_support
        self.n_nearest = n_nearest
        self.complete_tails = complete_tails
        self.min_length_resolution = min_length_resolution
        self._validate()

    # ------------------------------------------------------------------ configuration
    def _validate(self) -> None:
        a, b = self.alpha_prior
        if not (a > 0 and b > 0):
            raise ValueError("alpha_prior must be (shape > 0, rate > 0)")
        for name in ("n_sweeps", "refit_every"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0")
        for name in ("n_mc", "n_max", "max_cond_points", "max_fit_points", "max_support"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1")
        if int(self.history_points) < 0:
            raise ValueError("history_points must be >= 0")
        if int(self.n_split_merge) < 0:
            raise ValueError("n_split_merge must be >= 0")
        if not (np.isfinite(self.track_effect) and self.track_effect >= 0):
            raise ValueError("track_effect must be a finite number >= 0")
        if not (np.isfinite(self.min_speed) and self.min_speed > 0):
            raise ValueError("min_speed must be a finite number > 0")
        if not (np.isfinite(self.min_length_resolution) and self.min_length_resolution >= 0):
            raise ValueError("min_length_resolution must be a finite number >= 0")
        if not self.support_spacing >= 0:
            raise ValueError("support_spacing must be >= 0")
        if self.dt is not None and not self.dt > 0:
            raise ValueError("dt must be > 0 or None")
        if self.n_nearest is not None and int(self.n_nearest) < 1:
            raise ValueError("n_nearest must be >= 1 or None")
        if self.prediction_support not in ("pattern", "nearest"):
            raise ValueError("prediction_support must be 'pattern' or 'nearest'")
        if self.noise_model not in ("white", "persistent"):
            raise ValueError("noise_model must be 'white' or 'persistent'")
        if self.likelihood not in ("marginal", "joint"):
            raise ValueError("likelihood must be 'marginal' or 'joint'")
        if self.hyper_prior is not None and not isinstance(self.hyper_prior, HyperPrior):
            raise ValueError("hyper_prior must be a HyperPrior or None")

    @property
    def prior_(self) -> HyperPrior:
        return self.hyper_prior if self.hyper_prior is not None else HyperPrior()

    # ------------------------------------------------------------------ data bookkeeping
    def _reset(self) -> None:
        self._rng = np.random.default_rng(self.random_state)
        self._X: list[np.ndarray] = []
        self._Y: list[np.ndarray] = []
        self._speeds: list[float] = []   # speed scale s_i per trajectory (1: not scaled)
        self.speed_ref_ = 1.0
        self._desc = np.zeros((0, N_DESC, 2))
        self._ids: list[str] = []
        self._dts: list[np.ndarray] = []
        self._lnew = np.zeros(0)
        self._lnew_s = np.zeros((0, self.n_mc))
        self._z: list[int] = []          # pattern label per trajectory (−1: unusable)
        self._patterns: dict[int, _Pattern] = {}
        self._next_label = 0
        self.alpha_ = float(self.alpha_prior[0] / self.alpha_prior[1])
        self.history_n_patterns_: list[int] = []
        self.scale_: DataScale | None = None
        self._mc_hyp = np.zeros((0, 2, 4))
        self.dt_ = float(self.dt) if self.dt is not None else 1.0
        self.completion_models_: list[tuple[float, DPGP]] = []
        self._log_sn: np.ndarray | None = None
        self._stack_cache: dict[tuple[int, ...], StackedSupports] = {}

    def _ensure_init(self) -> None:
        if not hasattr(self, "_rng"):
            self._reset()

    def _bounds(self, d: int) -> np.ndarray:
        """Log-space bounds of ``(σ_x, σ_n, w_x, w_y)`` for output ``d`` in ML-II.

        Length scales are bounded below by the data's resolution (median nearest-neighbour
        distance between flow-tuple positions, :class:`DataScale`), not only by 10⁻³ of the
        extent: a length scale shorter than the spacing of the inputs makes ``K ≈ σ² I``,
        a signal indistinguishable from white noise, and with σ_n shared by all patterns
        (§3.2.3) ML-II then uses it as per-pattern extra noise. Measured: on two straight
        crossing flows (8 tracks each, 0.5 m position noise) such fits (w_x = 0.3–1.2 m)
        split one flow into 3–4 patterns and pooled σ_n at 0.085 m/s for a true 0.14;
        with the bound, 2 patterns on every seed and σ_n = 0.12–0.15 m/s."""
        s = self.scale_
        assert s is not None
        r, e = float(s.rms[d]), s.extent
        w_lo = max(1e-3 * e, self.min_length_resolution * s.resolution)
        return np.log(np.array([[1e-2 * r, 1e2 * r], [self.min_noise_rel * r, 1e1 * r],
                                [w_lo, 1e2 * e], [w_lo, 1e2 * e]]))

    def _set_scale(self, X: np.ndarray, Y: np.ndarray) -> None:
        """(Re)derive data scales and the eq. 3.9 Monte Carlo draws; recompute new-pattern
        likelihoods of all trajectories."""
        self.scale_ = DataScale.from_data(X, Y)
        self._mc_hyp = self.prior_.sample(self.n_mc, self.scale_, self._rng)
        lo = np.exp(self._bounds(0)[1, 0]), np.exp(self._bounds(1)[1, 0])
        self._mc_hyp[:, 0, 1] = np.maximum(self._mc_hyp[:, 0, 1], lo[0])
        self._mc_hyp[:, 1, 1] = np.maximum(self._mc_hyp[:, 1, 1], lo[1])
        self._prior_median = self.prior_.median(self.scale_)
        n = len(self._X)
        self._lnew_s = np.zeros((n, self.n_mc))
        for i in range(n):
            self._lnew_s[i] = self._new_loglik_samples(self._X[i], self._Y[i])
        self._lnew = logsumexp(self._lnew_s, axis=1) - np.log(self.n_mc) if n else np.zeros(0)

    def _new_loglik_samples(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """log l(b_new; t) for each prior draw (n_mc,) — the GP prior predictive, eq. 3.9."""
        out = np.zeros(self.n_mc)
        if len(X) == 0:
            return out
        s = 1.0 + float(self.track_effect)
        for d in range(2):
            out += prior_log_predictive_batch(X, Y[:, d], self._mc_hyp[:, d], s,
                                              self.likelihood == "joint")
        return out

    def _tuples(self, traj: Trajectory) -> tuple[np.ndarray, np.ndarray, float]:
        """Flow tuples of a track as the model sees them: positions, derivatives divided by
        the track's speed scale, and that scale (1 without ``normalise_speed``; the
        reference speed for a track with no tuples)."""
        X, Y = prepare(traj, self.dt)
        if not self.normalise_speed:
            return X, Y, 1.0
        s = track_speed(Y, self.min_speed)
        s = float(self.speed_ref_) if s is None else s
        return X, Y / s, s

    def history_speed(self, history: Trajectory) -> float:
        """Speed scale ``s_*`` that :meth:`predict` applies to ``history`` (observed part);
        1 without ``normalise_speed``."""
        obs = history.observed_part() if not history.observed.all() else history
        return self._tuples(obs)[2]

    def _update_speed_ref(self) -> None:
        s = [sp for sp, x in zip(self._speeds, self._X, strict=True) if len(x)]
        self.speed_ref_ = float(np.median(s)) if (self.normalise_speed and s) else 1.0

    def _ingest(self, traj: Trajectory) -> int:
        X, Y, sp = self._tuples(traj)
        i = len(self._X)
        self._X.append(X)
        self._Y.append(Y)
        self._speeds.append(sp)
        self._ids.append(str(traj.track_id))
        self._desc = np.concatenate([self._desc, descriptor(X)[None]], axis=0)
        tt = traj.observed_part().t if not traj.observed.all() else traj.t
        self._dts.append(np.diff(tt))
        self._z.append(-1)
        if self.scale_ is not None:
            ls = self._new_loglik_samples(X, Y)
            self._lnew_s = np.vstack([self._lnew_s, ls[None]])
            self._lnew = np.append(self._lnew, logsumexp(ls) - np.log(self.n_mc))
        return i

    def _set_track_data(self, i: int, X: np.ndarray, Y: np.ndarray) -> None:
        """Replace trajectory i's flow tuples (used by partial-trajectory completion); ``Y``
        in m/s, divided here by the trajectory's speed scale (kept from its ingestion)."""
        self._X[i], self._Y[i] = X, Y / self._speeds[i]
        self._desc[i] = descriptor(X)
        ls = self._new_loglik_samples(X, Y)
        self._lnew_s[i] = ls
        self._lnew[i] = logsumexp(ls) - np.log(self.n_mc)
        if self._z[i] >= 0:
            self._patterns[self._z[i]].invalidate()

    # ------------------------------------------------------------------ likelihoods
    def _gather(self, idx: Sequence[int], cap: int) -> tuple[np.ndarray, np.ndarray]:
        """Concatenate the points of trajectories ``idx``, thinned to about ``cap`` points."""
        X, Y, _ = self._gather_groups(idx, cap)
        return X, Y

    def _gather_groups(self, idx: Sequence[int], cap: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_gather` plus the trajectory index of every point (n,)."""
        total = sum(len(self._X[k]) for k in idx)
        stride = max(1, int(np.ceil(total / cap)))
        if not idx:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int)
        X = np.concatenate([self._X[k][::stride] for k in idx])
        Y = np.concatenate([self._Y[k][::stride] for k in idx])
        g = np.concatenate([np.full(len(self._X[k][::stride]), k) for k in idx])
        return X, Y, g

    def _mult(self, groups: np.ndarray) -> np.ndarray | None:
        """Signal-kernel multiplier of the per-trajectory flow deviation (``track_effect``
        ρ): ``1 + ρ [same trajectory]``; None when ρ = 0 (the thesis's kernel)."""
        if self.track_effect == 0:
            return None
        return track_effect_factor(groups, groups, float(self.track_effect))

    def _hyp(self, p: _Pattern) -> np.ndarray:
        return np.exp(p.log_hyp)

    def _build_cache(self, p: _Pattern) -> _Cache | None:
        total = sum(len(self._X[k]) for k in p.members)
        if len(p.members) > self.n_max + 1 or total > self.max_cond_points or total == 0:
            return None
        X, Y, g = self._gather_groups(p.members, 10 ** 9)
        hyp = self._hyp(p)
        mult = self._mult(g)
        facs = [OutputFactor.build(X, Y[:, d], hyp[d], mult) for d in range(2)]
        offsets, o = {}, 0
        for k in p.members:
            offsets[k] = (o, o + len(self._X[k]))
            o += len(self._X[k])
        return _Cache(X, facs, [f.inverse() for f in facs], offsets)

    FAR_W = 7.0   # kernel values below e^(−FAR_W²/2) ≈ 2e-11 of σ² are treated as zero

    def _far(self, X: np.ndarray, p: _Pattern, hyp: np.ndarray) -> bool:
        """True if every query point is more than ``FAR_W`` length scales (per axis) from
        the bounding box of the pattern's points — the pattern's data cannot influence the
        query, and its likelihood is the GP prior predictive (exact to ~1e-11)."""
        if p.bbox is None:
            pts = np.concatenate([self._X[k] for k in p.members])
            p.bbox = np.r_[pts.min(0), pts.max(0)]
        wx, wy = self.FAR_W * hyp[:, 2].max(), self.FAR_W * hyp[:, 3].max()
        lo, hi = X.min(0), X.max(0)
        return bool(lo[0] > p.bbox[2] + wx or hi[0] < p.bbox[0] - wx
                    or lo[1] > p.bbox[3] + wy or hi[1] < p.bbox[1] - wy)

    def _nearest(self, desc: np.ndarray, members: list[int], n: int | None = None
                 ) -> list[int]:
        n = self.n_max if n is None else int(n)
        if len(members) <= n:
            return members
        d = traj_distance(desc, self._desc[members])
        order = np.argsort(d, kind="stable")[:n]
        return [members[j] for j in order]

    def _loglik(self, X: np.ndarray, Y: np.ndarray, desc: np.ndarray, p: _Pattern,
                exclude: int | None) -> float:
        """log l(b_j; t) of eq. 3.3 for query tuples (X, Y) under pattern ``p``, leaving
        trajectory ``exclude`` out of the conditioning set."""
        if len(X) == 0:
            return 0.0
        hyp = self._hyp(p)
        others = [k for k in p.members if k != exclude]
        if not others or self._far(X, p, hyp):
            # no conditioning point within ~7 length scales: the GP prior predictive
            return sum(self._lp(X, None, hyp[d], X, Y[:, d]) for d in range(2))
        small = len(p.members) <= self.n_max + (1 if exclude in p.members else 0)
        if small:
            if p.cache is None:
                p.cache = self._build_cache(p)
            c = p.cache
            if c is not None:
                if exclude is not None and exclude in c.offsets:
                    return self._loo(c, exclude, hyp)
                return sum(self._lp(c.X, c.facs[d], hyp[d], X, Y[:, d]) for d in range(2))
        near = self._nearest(desc, others)
        Xc, Yc, gc = self._gather_groups(near, self.max_cond_points)
        mult = self._mult(gc)
        # squared differences shared by both outputs
        dcc, dcq, dqq = sq_diffs(Xc, Xc), sq_diffs(Xc, X), sq_diffs(X, X)
        joint = self.likelihood == "joint"
        tot = 0.0
        for d in range(2):
            Kcc = se_from_d2(dcc, hyp[d])
            if mult is not None:
                Kcc *= mult
            Kcc[np.diag_indices_from(Kcc)] += hyp[d, 1] ** 2 + JITTER
            fac = OutputFactor.from_kernel(Kcc, Yc[:, d], hyp[d])
            tot += log_predictive_from_kernels(fac, se_from_d2(dcq, hyp[d]),
                                               se_from_d2(dqq, self._self_hyp(hyp[d]),
                                                          noise=True), Y[:, d], joint)
        return tot

    def _self_hyp(self, hyp: np.ndarray) -> np.ndarray:
        """Hyperparameters (4,) of the kernel *within* one query trajectory: σ_x scaled by
        √(1 + ρ) (its own flow deviation, ``track_effect``)."""
        if self.track_effect == 0:
            return hyp
        h = np.array(hyp, float)
        h[0] *= np.sqrt(1.0 + self.track_effect)
        return h

    def _loo(self, c: _Cache, i: int, hyp: np.ndarray) -> float:
        """Block leave-one-out log p(y_i | y_−i) from the cached inverse (module docstring)."""
        a, b = c.offsets[i]
        m = b - a
        tot = 0.0
        for d in range(2):
            Pii = c.P[d][a:b, a:b]
            al = c.facs[d].alpha[a:b]
            try:
                Lp = cholesky(Pii, lower=True, check_finite=False)
            except np.linalg.LinAlgError:
                others = [k for k in c.offsets if k != i]
                Xc, Yc, gc = self._gather_groups(others, 10 ** 9)
                fac = OutputFactor.build(Xc, Yc[:, d], hyp[d], self._mult(gc))
                tot += self._lp(Xc, fac, hyp[d], self._X[i], self._Y[i][:, d])
                continue
            if self.likelihood == "joint":
                # α_iᵀ P_ii⁻¹ α_i = |L_p⁻¹ α_i|²,  log|P_ii| = 2 Σ log diag L_p
                u = solve_triangular(Lp, al, lower=True, check_finite=False)
                tot += float(-0.5 * u @ u + np.log(np.diag(Lp)).sum() - 0.5 * m * LOG_2PI)
            else:
                # Σ = P_ii⁻¹ (conditional covariance), residual y_i − μ = Σ α_i
                Li = solve_triangular(Lp, np.eye(m), lower=True, check_finite=False)
                Sig = Li.T @ Li
                r = Sig @ al
                var = np.diag(Sig)
                tot += float(-0.5 * np.sum(r * r / var + np.log(var)) - 0.5 * m * LOG_2PI)
        return tot

    def _lp(self, X: np.ndarray, fac: OutputFactor | None, hyp: np.ndarray, Xq: np.ndarray,
            yq: np.ndarray) -> float:
        """log predictive of one query trajectory's output ``yq`` given conditioning data
        that does not include it (its within-trajectory kernel carries ``1 + ρ``)."""
        s = 1.0 + float(self.track_effect)
        if self.likelihood == "joint":
            return joint_log_predictive(X, fac, hyp, Xq, yq, s)
        return marginal_log_predictive(X, fac, hyp, Xq, yq, s)

    def _log_weights(self, X: np.ndarray, Y: np.ndarray, desc: np.ndarray,
                     exclude: int | None, lnew: float) -> tuple[list[int], np.ndarray]:
        """Unnormalised log posterior of eqs. 3.8–3.9: (pattern labels, (K'+1,) with the
        new pattern last). Counts exclude ``exclude``; its singleton pattern is omitted
        (it is the new-pattern option)."""
        labels, lw = [], []
        for lab, p in self._patterns.items():
            n = len(p.members) - (1 if exclude in p.members else 0)
            if n == 0:
                continue
            labels.append(lab)
            lw.append(np.log(n) + self._loglik(X, Y, desc, p, exclude))
        lw.append(np.log(self.alpha_) + lnew)
        return labels, np.asarray(lw)

    # ------------------------------------------------------------------ assignments
    def _new_pattern(self, i: int, how: str) -> int:
        """Create a pattern for trajectory i with hyperparameters drawn from the eq. 3.9
        samples weighted by their likelihood (``how="sample"``) or the best one (``"max"``)."""
        ls = self._lnew_s[i]
        if how == "max":
            s = int(np.argmax(ls))
        else:
            w = np.exp(ls - ls.max())
            s = int(self._rng.choice(self.n_mc, p=w / w.sum()))
        lab = self._next_label
        self._next_label += 1
        lh = np.log(self._mc_hyp[s])
        if self.shared_noise and self._log_sn is not None:
            lh[:, 1] = self._log_sn
        self._patterns[lab] = _Pattern([], lh)
        return lab

    def _move(self, i: int, lab: int) -> None:
        old = self._z[i]
        if old == lab:
            return
        if old >= 0:
            p = self._patterns[old]
            p.members.remove(i)
            p.invalidate()
            if not p.members:
                del self._patterns[old]
        if lab >= 0:
            p = self._patterns[lab]
            p.members.append(i)
            p.invalidate()
        self._z[i] = lab

    def _gibbs_step(self, i: int) -> None:
        """Resample z_i from eqs. 3.8–3.9."""
        if len(self._X[i]) == 0:
            return
        labels, lw = self._log_weights(self._X[i], self._Y[i], self._desc[i], i,
                                       float(self._lnew[i]))
        w = np.exp(lw - lw.max())
        k = int(self._rng.choice(len(w), p=w / w.sum()))
        if k == len(labels):
            cur = self._z[i]
            if cur >= 0 and len(self._patterns[cur].members) == 1:
                return  # already alone: the new-pattern option is its own singleton
            lab = self._new_pattern(i, "sample")
        else:
            lab = labels[k]
        self._move(i, lab)

    def _sweep(self) -> None:
        """One Gibbs sweep (Algorithm 1): assignments, then hyperparameters, then α."""
        for i in self._rng.permutation(len(self._X)):
            self._gibbs_step(int(i))
        for _ in range(int(self.n_split_merge)):
            self._split_merge()
        for p in self._patterns.values():
            self._fit_hyper(p)
        if self.shared_noise:
            self._pool_noise()
        self._resample_alpha()

    SM_CAP = 600      # points per marginal likelihood in a split–merge move (thinning above)
    SM_EPS = 0.02     # anchor-proposal probabilities are kept in [ε, 1 − ε]

    def _cluster_logml(self, members: Sequence[int], log_hyp: np.ndarray, stride: int
                       ) -> float:
        """log p(Y_c | θ) of a set of trajectories as one pattern: the joint GP marginal
        likelihood of all their flow tuples (both outputs), eq. 3.3's product over the
        trajectories by the chain rule. With ``stride`` > 1 every ``stride``-th point of each
        trajectory is used and the result multiplied by ``stride`` (deviation, cost bound:
        a pseudo-likelihood for patterns of more than ``SM_CAP`` points)."""
        X = np.concatenate([self._X[k][::stride] for k in members])
        Y = np.concatenate([self._Y[k][::stride] for k in members])
        g = np.concatenate([np.full(len(self._X[k][::stride]), k) for k in members])
        mult = self._mult(g)
        return stride * sum(float(log_marginal_likelihood(log_hyp[d], X, Y[:, d], mult=mult))
                            for d in range(2))

    @single_threaded
    def _split_merge(self) -> bool:
        """One split–merge Metropolis–Hastings move (Jain & Neal 2004) on the assignments.

        Two distinct trajectories i, j are drawn uniformly; S = the other members of their
        pattern(s). If z_i = z_j a *split* is proposed: i starts a new pattern, j keeps its
        own, and every k ∈ S joins i's side with probability ``p_k`` (below); otherwise the
        *merge* of the two patterns is proposed. With the DP prior of eqs. 3.6–3.7
        (partition probability ∝ α^K Π_c Γ(n_c)) and the pattern marginal likelihoods
        ``L(c) = log p(Y_c | θ)`` of :meth:`_cluster_logml`, the acceptance probability of a
        split of c into (c_i, c_j) is min(1, r) with

            log r = log α + log Γ(n_ci) + log Γ(n_cj) − log Γ(n_c)
                    + L(c_i) + L(c_j) − L(c) − log q(split),

        q(split) = Π_{k∈S} p_k^{[k→i]} (1 − p_k)^{[k→j]}, and the merge is accepted with the
        reciprocal ratio, q evaluated at the current split (the merge proposal is
        deterministic). This leaves the DP posterior over partitions invariant.

        Proposal (deviation from Jain & Neal's restricted-Gibbs launch, same validity: any
        proposal whose probability can be evaluated in both directions gives a correct MH
        move): ``p_k`` = the posterior probability, clipped to [ε, 1 − ε], that trajectory k
        follows the flow of trajectory i rather than j, each anchor alone conditioning a GP
        with θ (eq. 3.3 likelihoods). It depends only on (i, j, k), so q of the reverse
        split is exact, and it costs two small GP solves per member instead of
        restricted-Gibbs scans over whole patterns.

        Hyperparameters. The move is conditional on one θ for the patterns involved: a split
        evaluates both halves under the parent's θ (the new pattern inherits it; the sweep's
        hyperparameter fit follows), a merge evaluates all three under the θ of the pattern
        with more points. When patterns share θ the move is exact for the DP posterior
        (tested against enumeration); with per-pattern maximum-likelihood θ it is the same
        empirical-Bayes approximation the Gibbs step makes. Returns True if accepted."""
        usable = [k for k, z in enumerate(self._z) if z >= 0]
        if len(usable) < 2:
            return False
        a, b = self._rng.choice(len(usable), size=2, replace=False)
        i, j = usable[int(a)], usable[int(b)]
        ci, cj = self._z[i], self._z[j]
        split = ci == cj
        if split:
            S = [k for k in self._patterns[ci].members if k != i and k != j]
            log_hyp = self._patterns[ci].log_hyp
        else:
            S = [k for k in self._patterns[ci].members + self._patterns[cj].members
                 if k != i and k != j]
            pts = [sum(len(self._X[k]) for k in self._patterns[c].members) for c in (ci, cj)]
            log_hyp = self._patterns[ci if pts[0] > pts[1] else cj].log_hyp
        hyp = np.exp(log_hyp)
        # anchor proposal probabilities p_k = P(k follows i's flow | anchors i, j)
        facs = {a_: [OutputFactor.build(self._X[a_], self._Y[a_][:, d],
                                        self._self_hyp(hyp[d])) for d in range(2)]
                for a_ in (i, j)}
        p = np.empty(len(S))
        for n_, k in enumerate(S):
            ll = [sum(self._lp(self._X[a_], facs[a_][d], hyp[d], self._X[k], self._Y[k][:, d])
                      for d in range(2)) for a_ in (i, j)]
            p[n_] = 1.0 / (1.0 + np.exp(np.clip(ll[1] - ll[0], -700.0, 700.0)))
        p = np.clip(p, self.SM_EPS, 1.0 - self.SM_EPS)
        if split:
            to_i = self._rng.random(len(S)) < p
        else:
            to_i = np.array([self._z[k] == ci for k in S], bool)
        log_q = float(np.log(np.where(to_i, p, 1.0 - p)).sum())
        side_i = [i] + [k for k, t in zip(S, to_i, strict=True) if t]
        side_j = [j] + [k for k, t in zip(S, to_i, strict=True) if not t]
        merged = side_i + side_j
        total = sum(len(self._X[k]) for k in merged)
        stride = max(1, int(np.ceil(total / self.SM_CAP)))
        # log [π(split) / π(merge)] (DP prior × marginal likelihoods)
        log_ratio = (np.log(self.alpha_) + gammaln(len(side_i)) + gammaln(len(side_j))
                     - gammaln(len(merged))
                     + self._cluster_logml(side_i, log_hyp, stride)
                     + self._cluster_logml(side_j, log_hyp, stride)
                     - self._cluster_logml(merged, log_hyp, stride))
        log_r = log_ratio - log_q if split else log_q - log_ratio
        if not np.log(self._rng.random()) < log_r:
            return False
        if split:
            lab = self._next_label
            self._next_label += 1
            self._patterns[lab] = _Pattern([], log_hyp.copy())
            for k in side_i:
                self._move(k, lab)
        else:
            self._patterns[cj].log_hyp = log_hyp.copy()
            for k in list(self._patterns[ci].members):
                self._move(k, cj)
        return True

    def _pool_noise(self) -> None:
        """§3.2.3: "the noise parameter σ_n … was fit from the current trajectory set": one
        σ_n per output shared by all patterns, the point-weighted geometric mean of the
        patterns' maximum-likelihood values (later fits keep it fixed)."""
        if not self._patterns:
            return
        w = np.array([sum(len(self._X[k]) for k in p.members)
                      for p in self._patterns.values()], float)
        lsn = np.array([p.log_hyp[:, 1] for p in self._patterns.values()])   # (K, 2)
        self._log_sn = (w[:, None] * lsn).sum(0) / max(w.sum(), 1.0)
        for p in self._patterns.values():
            p.log_hyp = p.log_hyp.copy()
            p.log_hyp[:, 1] = self._log_sn
            p.invalidate()

    def _fit_hyper(self, p: _Pattern) -> None:
        """Maximum-likelihood hyperparameters of one pattern (§3.2.2), warm-started from the
        current values (plus a data-driven start for patterns not fitted before)."""
        members = list(p.members)
        if sum(len(self._X[k]) for k in members) > self.max_fit_points and len(members) > 1:
            members = list(self._rng.permutation(members))
            keep, tot = [], 0
            for k in members:
                keep.append(int(k))
                tot += len(self._X[k])
                if tot >= self.max_fit_points:
                    break
            members = keep
        X, Y, g = self._gather_groups(members, self.max_fit_points)
        if len(X) < 2:
            return
        mult = self._mult(g)
        new_lh = np.empty((2, 4))
        assert self.scale_ is not None
        for d in range(2):
            b = self._bounds(d)
            if self.shared_noise and self._log_sn is not None:
                b[1] = self._log_sn[d]
            starts = [p.log_hyp[d]]
            if p.fitted_size == 0:
                s = self.scale_
                starts.append(np.log([s.rms[d], 0.3 * s.rms[d], 0.1 * s.extent,
                                      0.1 * s.extent]))
            new_lh[d], _ = optimize_output(X, Y[:, d], np.array(starts), b, maxiter=100,
                                           mult=mult)
        p.log_hyp = new_lh
        p.fitted_size = len(p.members)
        p.invalidate()

    def _resample_alpha(self) -> None:
        """Escobar & West (1995) auxiliary-variable update of α under Gamma(a, b)::

            η ~ Beta(α + 1, N);   π/(1 − π) = (a + K − 1) / (N (b − log η))
            α ~ π Gamma(a + K, b − log η) + (1 − π) Gamma(a + K − 1, b − log η)
        """
        N = sum(1 for z in self._z if z >= 0)
        K = len(self._patterns)
        if N == 0:
            return
        a, b = self.alpha_prior
        eta = self._rng.beta(self.alpha_ + 1.0, N)
        rate = b - np.log(eta)
        odds = (a + K - 1) / (N * rate)
        shape = a + K if self._rng.random() < odds / (1 + odds) else a + K - 1
        self.alpha_ = float(max(self._rng.gamma(max(shape, 1e-3), 1.0 / rate), 1e-6))

    def _assign_sequential(self, i: int) -> None:
        """Online assignment (§3.2.3): most likely pattern by eqs. 3.8–3.9."""
        if len(self._X[i]) == 0:
            return
        labels, lw = self._log_weights(self._X[i], self._Y[i], self._desc[i], None,
                                       float(self._lnew[i]))
        k = int(np.argmax(lw))
        lab = self._new_pattern(i, "max") if k == len(labels) else labels[k]
        self._move(i, lab)
        p = self._patterns[lab]
        n = len(p.members)
        if n >= 2 and (n & (n - 1)) == 0 and n > p.fitted_size:
            self._fit_hyper(p)

    # ------------------------------------------------------------------ public: training
    @single_threaded
    def fit(self, trajectories: Sequence[Trajectory]) -> DPGP:
        """Learn patterns from complete trajectories (sequential pass, then ``n_sweeps``)."""
        self._validate()
        self._reset()
        trajs = list(trajectories)
        for tr in trajs:
            self._ingest(tr)
        self._finish_ingest()
        for i in range(len(self._X)):
            self._assign_sequential(i)
            self.history_n_patterns_.append(len(self._patterns))
        for _ in range(self.n_sweeps):
            self._sweep()
        self._publish()
        return self

    def _finish_ingest(self) -> None:
        Xa = np.concatenate(self._X) if self._X else np.zeros((0, 2))
        Ya = np.concatenate(self._Y) if self._Y else np.zeros((0, 2))
        self._set_scale(Xa, Ya)
        if self.dt is None:
            dts = np.concatenate(self._dts) if self._dts else np.zeros(0)
            self.dt_ = float(np.median(dts)) if len(dts) else 1.0

    @single_threaded
    def add_trajectory(self, trajectory: Trajectory) -> DPGP:
        """Online update (§3.2.3): most-likely assignment; every ``refit_every`` additions
        ``n_sweeps`` full sweeps (data scales and eq. 3.9 draws re-derived first)."""
        self._ensure_init()
        self.completion_models_ = []   # retained partial-observability models are now stale
        i = self._ingest(trajectory)
        if self.scale_ is None or len(self._X) <= 2:
            self._finish_ingest()
        self._assign_sequential(i)
        self.history_n_patterns_.append(len(self._patterns))
        n = len(self._X)
        if self.refit_every and n % self.refit_every == 0:
            self._finish_ingest()
            for _ in range(self.n_sweeps):
                self._sweep()
        self._publish()
        return self

    partial_fit = add_trajectory

    def fit_partial(self, partial_trajectories: Sequence, n_completions: int = 3,
                    max_tries: int = 50, weighting: str = "likelihood") -> DPGP:
        """Algorithm 2 (§3.3.2) on :class:`~ground.motion.partial.PartialTrajectory` items;
        see :func:`ground.motion.partial.fit_partial`."""
        from ground.motion.partial import fit_partial

        return fit_partial(self, partial_trajectories, n_completions, max_tries, weighting)

    def add_partial(self, partial_trajectory, max_tries: int = 50) -> DPGP:
        """Online update with one partially observed track
        (:func:`ground.motion.partial.add_partial`)."""
        from ground.motion.partial import add_partial

        return add_partial(self, partial_trajectory, max_tries)

    def _publish(self) -> None:
        """Expose learned attributes with patterns ordered by size (largest first)."""
        labs = sorted(self._patterns, key=lambda k: (-len(self._patterns[k].members),
                                                     min(self._patterns[k].members)))
        # keep internal label order in sync with the published order
        self._order = labs
        pos = {lab: j for j, lab in enumerate(labs)}
        self.assignments_ = np.array([pos.get(z, -1) for z in self._z], dtype=int)
        self.patterns_ = [{"members": np.array(sorted(self._patterns[lab].members), dtype=int),
                           "hyperparameters": np.exp(self._patterns[lab].log_hyp)}
                          for lab in labs]
        self.n_patterns_ = len(labs)
        self.track_ids_ = list(self._ids)
        self._update_speed_ref()

    # ------------------------------------------------------------------ public: queries
    def _check_fitted(self) -> None:
        if not hasattr(self, "patterns_"):
            raise RuntimeError("DPGP is not fitted; call fit() or add_trajectory() first")

    @single_threaded
    def log_likelihoods(self, history: Trajectory) -> np.ndarray:
        """log l(b_j; history) of eq. 3.3 for each pattern (K,) and the new-pattern integral
        of eq. 3.9 (last entry): (K+1,)."""
        self._check_fitted()
        X, Y, _ = self._tuples(history)
        desc = descriptor(X)
        out = [self._loglik(X, Y, desc, self._patterns[lab], None) for lab in self._order]
        ls = self._new_loglik_samples(X, Y)
        out.append(float(logsumexp(ls) - np.log(self.n_mc)))
        return np.asarray(out)

    @single_threaded
    def pattern_posterior(self, history: Trajectory) -> np.ndarray:
        """Eqs. 3.8–3.9 on a (partial) trajectory: posterior over the K patterns (in
        ``patterns_`` order) and a new pattern (last): (K+1,), sums to 1."""
        ll = self.log_likelihoods(history)
        n = np.array([len(self._patterns[lab].members) for lab in self._order], float)
        lw = ll + np.log(np.append(n, self.alpha_))
        return np.exp(lw - logsumexp(lw))

    def _supports(self) -> list[PatternSupport]:
        """Per pattern (``patterns_`` order), the prediction support (cached)."""
        out = []
        for lab in self._order:
            p = self._patterns[lab]
            if p.support is None:
                p.support = self._support_of(p, p.members)
            out.append(p.support)
        return out

    def _support_of(self, p: _Pattern, members: Sequence[int]) -> PatternSupport:
        """Prediction support of pattern ``p`` from the points of ``members``: a greedy
        farthest-point subset of at most ``max_support`` points, stopping once every point
        is within ``support_spacing × min(w)`` of one."""
        X, Y, g = self._gather_groups(list(members), 10 ** 9)
        w_min = float(np.exp(p.log_hyp[:, 2:]).min())
        if len(X) > 16:
            sel = farthest_point_subset(X, self.max_support, self.support_spacing * w_min)
            X, Y, g = X[sel], Y[sel], g[sel]
        return PatternSupport.build(X, Y, self._hyp(p), g, float(self.track_effect))

    def _new_support(self) -> PatternSupport:
        return PatternSupport.build(np.zeros((0, 2)), np.zeros((0, 2)), self._prior_median)

    def _components(self, weights: np.ndarray | None,
                    sups: list[PatternSupport] | None = None
                    ) -> list[tuple[float, PatternSupport]]:
        sups = self._supports() if sups is None else sups
        K = len(sups)
        if weights is None:
            n = np.array([len(self._patterns[lab].members) for lab in self._order], float)
            weights = np.append(n, self.alpha_)
        w = np.asarray(weights, float).reshape(-1)
        if len(w) not in (K, K + 1):
            raise ValueError(f"weights must have length {K} or {K + 1}, got {len(w)}")
        if np.any(w < 0) or w.sum() <= 0:
            raise ValueError("weights must be non-negative and not all zero")
        w = w / w.sum()
        allsup = list(sups) + ([self._new_support()] if len(w) == K + 1 else [])
        keep = _above_floor(w)
        comps = [(float(wj), s) for wj, s, k in zip(w, allsup, keep, strict=True) if k]
        tot = sum(c[0] for c in comps)
        return [(wj / tot, s) for wj, s in comps]

    @single_threaded
    def flow(self, points: np.ndarray, weights: np.ndarray | None = None,
             include_noise: bool | None = None, speed: float | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """Expected trajectory derivative at ``points (N, 2)`` weighted over patterns
        (§3.2.2): mean (N, 2) = Σ_j w_j μ_j and the mixture variance (N, 2) =
        Σ_j w_j (σ_j² + μ_j²) − mean². ``weights`` (K,) or (K+1,) (last: new pattern, zero
        flow with the prior variance); default the DP prior weights. With
        ``normalise_speed`` the field is scaled by ``speed`` (default :attr:`speed_ref_`)."""
        self._check_fitted()
        noise = self.include_noise if include_noise is None else include_noise
        pts = np.asarray(points, float).reshape(-1, 2)
        mean = np.zeros((len(pts), 2))
        second = np.zeros((len(pts), 2))
        for w, s in self._components(weights):
            m, v = s.predict(pts, noise)
            mean += w * m
            second += w * (v + m * m)
        s = self._speed_arg(speed)
        return s * mean, s * s * np.maximum(second - mean * mean, 0.0)

    def _grid(self, horizons_s: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        h = np.asarray(horizons_s, float).reshape(-1)
        if np.any(h < 0) or not np.all(np.isfinite(h)):
            raise ValueError("horizons must be finite and >= 0")
        hmax = float(h.max()) if len(h) else 0.0
        base = np.arange(dt, hmax + 1e-9 * dt, dt) if hmax > 0 else np.zeros(0)
        grid = np.unique(np.concatenate([base, h[h > 0]]))
        return grid, h

    @single_threaded
    def predict(self, history: Trajectory, horizons_s: np.ndarray, mode: str = "average",
                weights: np.ndarray | None = None, include_new: bool = False) -> Prediction:
        """Positions ``horizons_s`` seconds after the last observed point of ``history``:
        moment-matched Gaussians (one per pattern, L GP queries for L steps) mixed by the
        pattern posterior (``mode="average"``) or the most likely pattern only (``"map"``,
        footnote 8). The new-pattern component (zero flow with the prior variance: "stays where
        it is") is dropped by default (``include_new=False``) when a pattern exists: §3.2.2
        averages over the *likely* existing patterns, and on NY Harbor AIS trips keeping it
        raised the 5-min ADE from 1162 m to 1341 m (800 training trips, this module's
        defaults). ``weights`` overrides the posterior. Returns
        ``Prediction(mean (H, 2), cov (H, 2, 2))``."""
        self._check_fitted()
        if self.completion_models_:
            return self._predict_bma(history, horizons_s, mode, include_new)
        w = self._mode_weights(history, mode, weights, include_new)
        obs = history.observed_part() if not history.observed.all() else history
        if len(obs) == 0:
            raise ValueError("history has no observed point")
        x0 = obs.xy[-1]
        grid, h = self._grid(horizons_s, self.dt_)
        X, hx, hy, s = self._history_tuples(obs)
        # x ← x + s_* f(x) Δt: the scaled flow integrated with steps s_* Δt
        mean, cov = self._propagate_grid(x0, np.zeros((2, 2)), w,
                                         s * np.diff(grid, prepend=0.0), (hx, hy),
                                         self._prediction_supports(X, w))
        return self._at_horizons(x0, grid, h, mean, cov)

    def _prediction_supports(self, X: np.ndarray, w: np.ndarray
                             ) -> list[PatternSupport] | None:
        """Supports for :meth:`predict` given the history's flow-tuple positions ``X``:
        None (the cached ones) unless ``prediction_support="nearest"``; then local ones for
        the patterns :meth:`_components` keeps (weight at or above its floor; the others
        keep their cached support as a placeholder, they are dropped there)."""
        if self.prediction_support == "pattern" or len(X) == 0:
            return None
        cached = self._supports()
        w = np.asarray(w, float)
        keep = _above_floor(w / w.sum()) if w.sum() > 0 else np.zeros(len(w), bool)
        desc = descriptor(X)
        out = []
        for j, lab in enumerate(self._order):
            if keep[j]:
                p = self._patterns[lab]
                near = self._nearest(desc, p.members, self.n_nearest)
                out.append(self._support_of(p, near))
            else:
                out.append(cached[j])
        return out

    def _history_tuples(self, obs: Trajectory
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The history's flow-tuple positions (all), its last ``history_points`` scaled
        tuples (eq. 3.3 conditions each derivative on the trajectory's own earlier points
        ``x_{1:t}`` as well) and its speed scale ``s_*``."""
        X, Y, s = self._tuples(obs)
        if self.history_points <= 0:
            return X, np.zeros((0, 2)), np.zeros((0, 2)), s
        return X, X[-self.history_points:], Y[-self.history_points:], s

    def _mode_weights(self, history: Trajectory, mode: str, weights: np.ndarray | None,
                      include_new: bool = True) -> np.ndarray:
        if mode not in ("average", "map"):
            raise ValueError(f"mode must be 'average' or 'map', got {mode!r}")
        w = self.pattern_posterior(history) if weights is None else np.asarray(weights, float)
        K = self.n_patterns_
        if not include_new and K >= 1 and len(w) == K + 1:
            w = w[:K] if w[:K].sum() > 0 else np.ones(K)
        if mode == "map":
            w = np.eye(len(w))[int(np.argmax(w))]
        return w

    @staticmethod
    def _at_horizons(x0: np.ndarray, grid: np.ndarray, h: np.ndarray, mean: np.ndarray,
                     cov: np.ndarray) -> Prediction:
        out_m = np.empty((len(h), 2))
        out_c = np.zeros((len(h), 2, 2))
        for j, hj in enumerate(h):
            if hj <= 0:
                out_m[j] = x0
            else:
                k = int(np.searchsorted(grid, hj - 1e-9 * max(1.0, hj)))
                out_m[j], out_c[j] = mean[k], cov[k]
        return Prediction(out_m, out_c)

    def _propagate_grid(self, mu0: np.ndarray, S0: np.ndarray, weights: np.ndarray | None,
                        dts: np.ndarray, extra: tuple[np.ndarray, np.ndarray] | None = None,
                        sups: list[PatternSupport] | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
        comps = self._components(weights, sups)
        if extra is not None and len(extra[0]):
            comps = [(w, s.with_points(*extra)) for w, s in comps]
        if len(dts) == 0:
            return np.zeros((0, 2)), np.zeros((0, 2, 2))
        persistent = self.include_noise and self.noise_model == "persistent"
        sups = [s for _, s in comps]
        # padded per-pattern constants, built once per set of supports: a pattern change
        # rebuilds its support object, so object identity is the cache key (the cached entry
        # holds the supports, so their ids cannot be reused while it lives); a few entries
        # are kept because the planner alternates between targets' weight vectors
        cache = getattr(self, "_stack_cache", None)
        if cache is None:
            cache = self._stack_cache = {}
        key = tuple(id(s) for s in sups)
        st = cache.get(key)
        if st is None or not st.matches(sups):
            st = StackedSupports.build(sups)
            if extra is None or not len(extra[0]):
                if len(cache) >= STACK_CACHE_SIZE:
                    cache.clear()
                cache[key] = st
        ms, cs = propagate_stacked(mu0, S0, st, dts, self.include_noise and not persistent)
        if persistent:
            # the target's own deviation from the flow persists: Δx_noise = ε·t
            elapsed = np.cumsum(dts)
            sn2 = st.hyp[:, :, 1] ** 2                                  # (K, 2)
            e2 = elapsed ** 2
            cs[:, :, 0, 0] += e2[None, :] * sn2[:, 0:1]
            cs[:, :, 1, 1] += e2[None, :] * sn2[:, 1:2]
        if len(comps) == 1:
            return ms[0], cs[0]
        return mix_gaussians(np.array([c[0] for c in comps]), ms, cs)

    @single_threaded
    def propagate(self, mean: np.ndarray, cov: np.ndarray, weights: np.ndarray | None,
                  dt: float, n_steps: int, speed: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Planner interface: push ``N(mean (2,), cov (2, 2))`` through ``n_steps`` moment-
        matched steps of ``dt`` seconds per pattern, mixed with ``weights`` (K,) or (K+1,)
        (default DP prior weights). Returns means (n_steps, 2), covs (n_steps, 2, 2).
        ``speed``: the target's speed scale (:meth:`history_speed`; default
        :attr:`speed_ref_`), used only with ``normalise_speed``.

        Cost: components below ``WEIGHT_FLOOR`` are dropped (renormalised); the remaining
        components are propagated together in one batched pass per step
        (:func:`~ground.motion.moment_matching.propagate_stacked`) from padded per-pattern
        constants that are built once and cached until a pattern changes."""
        self._check_fitted()
        if not dt > 0 or n_steps < 0:
            raise ValueError("dt must be > 0 and n_steps >= 0")
        s = self._speed_arg(speed)
        return self._propagate_grid(np.asarray(mean, float).reshape(2),
                                    np.asarray(cov, float).reshape(2, 2), weights,
                                    np.full(int(n_steps), float(dt) * s))

    def _speed_arg(self, speed: float | None) -> float:
        if not self.normalise_speed:
            return 1.0
        if speed is None:
            return float(self.speed_ref_)
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError("speed must be a finite number > 0")
        return float(speed)

    @single_threaded
    def predict_samples(self, history: Trajectory, horizons_s: np.ndarray,
                        n_samples: int = 200, random_state: int | None = None,
                        mode: str = "average", weights: np.ndarray | None = None,
                        return_samples: bool = False, include_new: bool = False):
        """Reference predictor of Joseph et al. (2010) (§3.1.1): draw a pattern per sample
        from the posterior, then repeatedly draw a derivative from the GP predictive at the
        current sampled position and step ``x ← x + f Δt`` (N·L GP queries). Returns a
        :class:`Prediction` of the sample mean / covariance (and the samples (S, H, 2) if
        ``return_samples``)."""
        self._check_fitted()
        rng = np.random.default_rng(random_state)
        w = self._mode_weights(history, mode, weights, include_new)
        obs = history.observed_part() if not history.observed.all() else history
        X, hx, hy, speed = self._history_tuples(obs)
        comps = self._components(w, self._prediction_supports(X, w))
        x0 = obs.xy[-1]
        grid, h = self._grid(horizons_s, self.dt_)
        dts = speed * np.diff(grid, prepend=0.0)      # x ← x + s_* f Δt
        if len(hx):
            comps = [(wj, s.with_points(hx, hy)) for wj, s in comps]
        cw = np.array([c[0] for c in comps])
        which = rng.choice(len(comps), size=n_samples, p=cw / cw.sum())
        x = np.tile(np.asarray(x0, float), (n_samples, 1))
        path = np.empty((len(grid), n_samples, 2))
        persistent = self.include_noise and self.noise_model == "persistent"
        # persistent noise: one offset ε ~ N(0, σ_n²) per sampled path, added at every step
        eps = np.zeros((n_samples, 2))
        if persistent:
            for j, (_, s) in enumerate(comps):
                sel = which == j
                eps[sel] = s.hyp[:, 1] * rng.standard_normal((int(sel.sum()), 2))
        for k, dtk in enumerate(dts):
            f = np.empty_like(x)
            for j, (_, s) in enumerate(comps):
                sel = which == j
                if sel.any():
                    m, v = s.predict(x[sel], self.include_noise and not persistent)
                    f[sel] = m + np.sqrt(v) * rng.standard_normal(m.shape) + eps[sel]
            x = x + f * dtk
            path[k] = x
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
                     include_new: bool) -> Prediction:
        """Bayesian model average over retained completion models (§3.3.2)."""
        preds, ws = [], []
        for w, model in self.completion_models_:
            preds.append(model.predict(history, horizons_s, mode, include_new=include_new))
            ws.append(w)
        w = np.asarray(ws) / np.sum(ws)
        mean, cov = mix_gaussians(w, np.stack([p.mean for p in preds]),
                                  np.stack([p.cov for p in preds]))
        return Prediction(mean, cov)

    @single_threaded
    def trajectory_log_likelihood(self, i: int) -> float:
        """log l(b_{z_i}; tⁱ) of training trajectory i under its own pattern, leave-self-out."""
        z = self._z[i]
        if z < 0:
            return 0.0
        return self._loglik(self._X[i], self._Y[i], self._desc[i], self._patterns[z], i)


def farthest_point_subset(X: np.ndarray, k: int, min_spacing: float = 0.0) -> np.ndarray:
    """Indices of at most ``k`` points of ``X (n, 2)`` chosen greedily to be far apart
    (k-centre), starting from the point nearest the centroid, stopping early once every
    point is within ``min_spacing`` of a chosen one; deterministic. O(n k)."""
    n = len(X)
    if k >= n and min_spacing <= 0:
        return np.arange(n)
    first = int(np.argmin(((X - X.mean(0)) ** 2).sum(1)))
    sel = [first]
    d = ((X - X[first]) ** 2).sum(1)
    ms2 = min_spacing * min_spacing
    for _ in range(min(k, n) - 1):
        j = int(np.argmax(d))
        if d[j] <= ms2:
            break
        sel.append(j)
        d = np.minimum(d, ((X - X[j]) ** 2).sum(1))
    return np.array(sel)


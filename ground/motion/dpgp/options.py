"""The grouped settings of :class:`~ground.motion.dpgp.DPGP`: small frozen dataclasses.

:class:`DPGP` takes the parameters a user sets most often directly; the rest come in four
groups, each validated when it is built:

- :class:`KernelOptions` — the flow-field kernel of eq. 3.4 and the bounds of its
  hyperparameters in the ML-II fits of §3.2.2;
- :class:`SamplerOptions` — the Gibbs sampler of Algorithm 1 (sweeps, the online refit
  schedule of §3.2.3, split–merge moves, the Monte Carlo size of the new-pattern integral of
  eq. 3.9);
- :class:`ApproximationOptions` — what bounds the cost of a likelihood (N_max of §3.2.2,
  footnote 7, and the point caps);
- :class:`PredictionOptions` — prediction and propagation (§3.2.2 "Classification and
  Prediction").

Each group converts to and from a plain ``dict`` (``to_dict`` / ``from_dict``) for model
files and results JSON.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any, TypeVar

from ground.motion.dpgp_prior import HyperPrior
from kestrel.dirichlet import GammaPrior

T = TypeVar("T")


def _finite_at_least(name: str, value: float, low: float) -> None:
    if not (isinstance(value, numbers.Real) and math.isfinite(value) and value >= low):
        raise ValueError(f"{name} must be a finite number >= {low:g}, got {value!r}")


def _int_at_least(name: str, value: int, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


def _from_dict(cls: type[T], group: str, d: dict[str, Any]) -> T:
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"unknown {group} option(s) {', '.join(unknown)} "
                         f"(known: {', '.join(sorted(names))})")
    return cls(**d)


@dataclass(frozen=True)
class KernelOptions:
    """The kernel of eq. 3.4 and the ML-II bounds of its hyperparameters (σ_x, σ_n, w_x, w_y).

    track_effect : float
        ρ ≥ 0, a per-trajectory flow deviation (kestrel deviation from eq. 3.4, a
        hierarchical GP). Trajectory i of a pattern follows ``f_i = f + g_i`` with
        ``g_i ~ GP(0, ρ k)`` independent per trajectory, so the signal kernel between
        points of trajectories i and j is ``k (1 + ρ δ_ij)``
        (:func:`ground.motion.gp.track_effect_factor`). With ρ = 0 (the thesis's kernel) a
        steady speed offset between targets on one route costs hundreds of nats over a
        trajectory, so each speed band becomes a pattern; a large ρ merges routes that share
        most of their path. ρ enters every likelihood (eqs. 3.3, 3.9), the leave-one-out
        cache, the hyperparameter fits and split–merge. Prediction propagates the target's
        own flow ``f + g_*`` (prior variance (1 + ρ) σ²); Algorithm-2 gap filling uses the
        population flow ``f``. The thesis's kernel is ρ = 0; the default 0.01 is kestrel's
        choice (docs/results/ch3.md compares values).
    shared_noise : bool
        One σ_n per output for all patterns, pooled over the trajectory set after each
        sweep's fits (§3.2.3: "the noise parameter σ_n … was fit from the current trajectory
        set"); False gives every pattern its own.
    min_noise_rel : float
        Lower bound of σ_n relative to the derivative RMS (numerical conditioning; the
        thesis gives no bounds, 0.01 is kestrel's choice).
    min_length_resolution : float
        Length scales are bounded below by this multiple of the data's resolution, the
        median nearest-neighbour distance between flow-tuple positions
        (:class:`~ground.motion.dpgp_prior.DataScale`); 0 keeps only the 10⁻³ × extent bound.
        Kestrel deviation: a length scale below the spacing of the inputs makes ``K ≈ σ² I``,
        a signal ML-II can use as per-pattern extra noise when σ_n is shared. Default 1.
    """

    track_effect: float = 0.01
    shared_noise: bool = True
    min_noise_rel: float = 0.01
    min_length_resolution: float = 1.0

    def __post_init__(self) -> None:
        _finite_at_least("kernel.track_effect", self.track_effect, 0.0)
        _finite_at_least("kernel.min_length_resolution", self.min_length_resolution, 0.0)
        if not (math.isfinite(self.min_noise_rel) and self.min_noise_rel > 0):
            raise ValueError(f"kernel.min_noise_rel must be a finite number > 0, "
                             f"got {self.min_noise_rel!r}")
        if not isinstance(self.shared_noise, bool):
            raise ValueError("kernel.shared_noise must be a boolean")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> KernelOptions:
        return _from_dict(cls, "kernel", d)


ASSIGNMENTS = ("mh", "gibbs")


@dataclass(frozen=True)
class SamplerOptions:
    """The Gibbs sampler of Algorithm 1 (§3.2.2) and its online schedule (§3.2.3).

    n_sweeps : int
        Gibbs sweeps in :meth:`DPGP.fit` and at every online refit (thesis: 5, "samples
        generally stopped changing after the first 2 sweeps").
    refit_every : int
        Online: run ``n_sweeps`` sweeps after every ``refit_every`` added trajectories
        (thesis: 10); 0 disables.
    n_split_merge : int
        Split–merge Metropolis–Hastings moves (Jain & Neal 2004) per sweep, after the Gibbs
        scan of the assignments (:func:`ground.motion.dpgp.sampler.split_merge`); 0 is the
        thesis's plain Gibbs sampler. Single-trajectory Gibbs moves rarely undo a pattern
        that mixes two flows; a split–merge move proposes the whole reassignment at once.
        Split–merge is not in the thesis; 10 per sweep is kestrel's choice.
    n_mc : int
        Monte Carlo draws of the hyperparameter prior for the new-pattern integral of
        eq. 3.9 (the thesis gives no number; 20 is kestrel's choice).
    assignment : "mh" or "gibbs"
        How a sweep resamples each ``z_i``. ``"gibbs"``: the thesis's Gibbs step, a draw from
        the exact conditional of eqs. 3.8–3.9, which evaluates eq. 3.3 under every pattern
        (O(N · K) per sweep). ``"mh"`` (default, kestrel's choice for cost): a
        Metropolis–Hastings step with the same target, proposing from a cheap approximation
        of that conditional and accepting with eq. 3.3 of only the current and the proposed
        pattern (:mod:`ground.motion.dpgp.mh`); the chain's stationary distribution is the
        same, only its mixing per sweep differs. With ``"mh"`` the initialisation's
        sequential assignment also evaluates eq. 3.3 only for the patterns the
        approximation ranks first.
    refit_change : float
        After a sweep the ML-II fit (§3.2.2, "always set to their maximum likelihood
        values") is rerun for a pattern whose members changed by at least this fraction since
        its last fit (and by one at least); 0 refits every pattern whose members changed at
        all. Kestrel deviation for cost: each fit is O(min(n, max_fit_points)³) per optimiser
        step, and with the number of patterns growing with the data the refits were the
        largest part of a sweep. Default 0.2, kestrel's choice (docs/results/ch3.md).
    """

    n_sweeps: int = 5
    refit_every: int = 10
    n_split_merge: int = 10
    n_mc: int = 20
    assignment: str = "mh"
    refit_change: float = 0.2

    def __post_init__(self) -> None:
        _int_at_least("sampler.n_sweeps", self.n_sweeps, 0)
        _int_at_least("sampler.refit_every", self.refit_every, 0)
        _int_at_least("sampler.n_split_merge", self.n_split_merge, 0)
        _int_at_least("sampler.n_mc", self.n_mc, 1)
        if not (isinstance(self.refit_change, numbers.Real) and 0.0 <= self.refit_change < 1.0):
            raise ValueError(f"sampler.refit_change must be in [0, 1), got {self.refit_change!r}")
        if self.assignment not in ASSIGNMENTS:
            raise ValueError(f"sampler.assignment must be 'mh' or 'gibbs', "
                             f"got {self.assignment!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SamplerOptions:
        return _from_dict(cls, "sampler", d)


LIKELIHOODS = ("joint", "marginal")


@dataclass(frozen=True)
class ApproximationOptions:
    """What bounds the cost of one likelihood (§3.2.2, footnote 7).

    n_max : int
        N_max (§3.2.2, footnote 7): at most this many trajectories of a pattern, the
        nearest to the query, are conditioned on. The thesis gives no number; 10 is
        kestrel's choice.
    max_cond_points : int
        Cap on conditioning points per likelihood; above it each conditioning trajectory is
        thinned to every k-th point (kestrel deviation, a cost bound on long tracks; 200).
    max_fit_points : int
        Cap on points used to fit one pattern's hyperparameters (random members, thinned).
    likelihood : "joint" or "marginal"
        ``"joint"``: eq. 3.3 read literally — each derivative conditioned on the pattern's
        other trajectories *and* the query's own earlier points ``x_{1:t}``, i.e. the joint
        GP predictive. ``"marginal"``: the product of pointwise predictive densities given
        the other trajectories only (ignores the correlation within a trajectory).
    """

    n_max: int = 10
    max_cond_points: int = 200
    max_fit_points: int = 300
    likelihood: str = "joint"

    def __post_init__(self) -> None:
        for name in ("n_max", "max_cond_points", "max_fit_points"):
            _int_at_least(f"approximations.{name}", getattr(self, name), 1)
        if self.likelihood not in LIKELIHOODS:
            raise ValueError(f"approximations.likelihood must be 'joint' or 'marginal', "
                             f"got {self.likelihood!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ApproximationOptions:
        return _from_dict(cls, "approximations", d)


@dataclass(frozen=True)
class PredictionOptions:
    """Prediction and propagation (§3.2.2 "Classification and Prediction").

    history_points : int
        :meth:`DPGP.predict` also conditions each pattern's flow on the last
        ``history_points`` flow tuples of the history itself (eq. 3.3 conditions each
        derivative on the trajectory's own earlier points ``x_{1:t}``), so the target's
        current velocity informs the flow near it; 0 disables. :meth:`DPGP.propagate` (no
        history) is unaffected.
    n_nearest : int or None
        :meth:`DPGP.predict` conditions each likely pattern on its ``n_nearest`` members
        nearest to the history (the N_max approximation of the likelihoods applied to
        prediction; None: ``approximations.n_max``). :meth:`DPGP.propagate` (no history)
        uses a cached support built from all members.
    max_support : int
        At most this many support points per pattern for prediction / propagation
        ("subset of data", R&W §8.3.1) ...
    support_spacing : float
        ... chosen by farthest-point selection until every pattern point is within
        ``support_spacing × min(w_x, w_y)`` of one (the flow varies little below that);
        moment matching then also skips support points more than ~4.5 length scales away.
    include_noise : bool
        Add the target's own deviation from the flow to the predicted covariance. Kestrel
        deviation: it enters as a *persistent* offset, the moment-matched covariance of the
        noise-free flow plus ``t² σ_n²`` (a real target's speed offset lasts minutes, so it
        does not average out step by step as independent per-step noise would); the sampling
        reference draws one offset per path.
    new_pattern_mean : str
        Prior mean of the new-pattern term of :meth:`DPGP.predict` (eq. 3.9's "none of the
        learned patterns"): ``"velocity"`` (default, kestrel deviation) a constant mean
        estimated from the history's last ``history_points`` derivatives, so a target no
        pattern explains continues at its own velocity (:mod:`ground.motion.dpgp.fallback`);
        ``"zero"`` the thesis's zero-mean GP prior (the target drifts to a stop).
    include_new : bool
        Whether :meth:`DPGP.predict` mixes the new-pattern term in with its eq. 3.8–3.9
        posterior weight (default True, kestrel's choice now that the term continues the
        target's motion; the thesis's §3.2.2 averages over the likely learned patterns,
        ``False``). :meth:`DPGP.propagate` (the planner) is unaffected.
    weight_window : int
        :meth:`DPGP.predict` weighs the patterns and the new-pattern term by how well each
        explains the flow tuples of the history's last ``weight_window`` observed fixes
        (:mod:`ground.motion.dpgp.recent`, kestrel deviation; the velocity-continuing term's
        prior mean comes from the ``velocity_fixes`` fixes before them); 0 gives the
        thesis's eq. 3.8–3.9 posterior of the whole history. The thesis has no such window;
        the default is kestrel's choice (docs/results/ch3.md). :meth:`DPGP.pattern_posterior`
        and the planner are unaffected.
    velocity_fixes : int
        The velocity-continuing new-pattern term (:mod:`ground.motion.dpgp.fallback`) is
        conditioned on the flow tuples of the history's last ``velocity_fixes`` observed
        fixes: the target's *current* velocity, as the constant-velocity baseline estimates
        it from its last 3 fixes (default 3, kestrel's choice to match it).
    calibration_fraction, calibration_max_tracks, calibration_level : float, int, float
        :meth:`DPGP.fit` holds out this fraction of the training tracks (at most
        ``calibration_max_tracks``), learns from the rest and stores a split-conformal
        covariance scale per horizon for coverage ``calibration_level``, applied by
        :meth:`DPGP.predict` and :meth:`DPGP.propagate`
        (:mod:`ground.motion.dpgp.conformal`, kestrel deviation); 0 disables. Kestrel's
        choices: 0.1, 100, 0.95.
    """

    history_points: int = 5
    n_nearest: int | None = None
    max_support: int = 100
    support_spacing: float = 0.5
    include_noise: bool = True
    new_pattern_mean: str = "velocity"
    include_new: bool = True
    weight_window: int = 6
    velocity_fixes: int = 3
    calibration_fraction: float = 0.1
    calibration_max_tracks: int = 100
    calibration_level: float = 0.95

    def __post_init__(self) -> None:
        _int_at_least("prediction.history_points", self.history_points, 0)
        _int_at_least("prediction.weight_window", self.weight_window, 0)
        _int_at_least("prediction.velocity_fixes", self.velocity_fixes, 2)
        _int_at_least("prediction.calibration_max_tracks", self.calibration_max_tracks, 0)
        if not (isinstance(self.calibration_fraction, numbers.Real)
                and 0.0 <= self.calibration_fraction < 1.0):
            raise ValueError("prediction.calibration_fraction must be in [0, 1)")
        if not (isinstance(self.calibration_level, numbers.Real)
                and 0.0 < self.calibration_level < 1.0):
            raise ValueError("prediction.calibration_level must be in (0, 1)")
        if self.new_pattern_mean not in ("velocity", "zero"):
            raise ValueError("prediction.new_pattern_mean must be 'velocity' or 'zero'")
        if not isinstance(self.include_new, bool):
            raise ValueError("prediction.include_new must be a boolean")
        _int_at_least("prediction.max_support", self.max_support, 1)
        if self.n_nearest is not None:
            _int_at_least("prediction.n_nearest", self.n_nearest, 1)
        _finite_at_least("prediction.support_spacing", self.support_spacing, 0.0)
        if not isinstance(self.include_noise, bool):
            raise ValueError("prediction.include_noise must be a boolean")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PredictionOptions:
        return _from_dict(cls, "prediction", d)


DEFAULT_KERNEL = KernelOptions()
DEFAULT_SAMPLER = SamplerOptions()
DEFAULT_APPROXIMATIONS = ApproximationOptions()
DEFAULT_PREDICTION = PredictionOptions()

#: constructor parameter name → option class, for the grouped parameters of DPGP
GROUPS: dict[str, type] = {"kernel": KernelOptions, "sampler": SamplerOptions,
                           "approximations": ApproximationOptions,
                           "prediction": PredictionOptions}


@dataclass(frozen=True)
class Settings:
    """Everything the sampler, the likelihoods and prediction read from a :class:`DPGP`'s
    parameters, validated and resolved (defaults filled in) once per call."""

    alpha_prior: GammaPrior
    prior: HyperPrior
    dt: float | None
    kernel: KernelOptions
    sampler: SamplerOptions
    approx: ApproximationOptions
    prediction: PredictionOptions

    @property
    def rho(self) -> float:
        """The per-trajectory flow deviation ρ (``kernel.track_effect``)."""
        return float(self.kernel.track_effect)

    @property
    def joint(self) -> bool:
        """Whether eq. 3.3 is the joint predictive (``approximations.likelihood``)."""
        return self.approx.likelihood == "joint"

    @property
    def n_nearest(self) -> int:
        """Members per pattern that :meth:`DPGP.predict` conditions on."""
        n = self.prediction.n_nearest
        return self.approx.n_max if n is None else int(n)

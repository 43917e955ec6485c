"""Partially observed trajectories (thesis §3.3.2, Algorithm 2).

An observer (the helicopter) sees the target only within radius ``r_obs``; a track therefore
has gaps (``Trajectory.observed`` False) during which the target was *not near the observer*
— negative information. Algorithm 2 Gibbs-samples the unobserved positions together with the
pattern assignments:

1. for each trajectory with gaps, draw the unobserved positions from the flow field of its
   assigned pattern given the pattern's *other* trajectories (the prediction approach of
   §3.2.2), rejecting any draw with a position inside the observer's radius at that time;
2. set each pattern's GP hyperparameters and resample α;
3. resample every z_i with eqs. 3.8–3.9;

and keeps several completions for prediction, averaged by Bayesian model averaging.

Gap filling (step 1), for a gap between observed indices a and b:
``x_{k+1} = x_k + f_k Δt_k`` with ``f_k ~ N(μ(x_k), σ²(x_k) + σ_n²)`` (eq. 3.5) from x_a, then
the *bridge correction* ``x̃_k = x_k + τ_k (x_b − x_b^sim)``, ``τ_k = (t_k − t_a)/(t_b − t_a)``,
which joins the completion to the next observed point exactly (for a random walk with drift
this is the exact Brownian bridge; here it is the standard approximation). Leading gaps are
integrated backward from the first observed point, trailing gaps forward only, with
``complete_tails=True`` (the thesis's Algorithm 2 as written). By default
(``complete_tails=False``, kestrel deviation) they are not completed at all and the track is
learned over its observed span only (:func:`observed_span`): a tail has no observation to
bridge to, so its draw walks out of the pattern's data, where eq. 3.5's variance is the
prior's and the drawn derivatives are noise; such a completion fits no pattern and opens its
own. A draw is
rejected if any gap position lies within ``r_obs`` of the observer at that time; after
``max_tries`` rejections the draw with the fewest violations is kept and its violating points
are moved radially onto the circle of radius ``r_obs`` (documented fallback; it keeps the
"could not have been seen" constraint exact, at the cost of a small bias; counted in
``n_fallback``).

Online (§3.3.3, :func:`add_partial`). A mission learns one partial track at a time and refits
every ``sampler.refit_every`` tracks (``sampler.n_sweeps`` sweeps). The completions are latent
variables of Algorithm 2's Gibbs sampler, like the assignments: its step 1 redraws *every*
track's unobserved positions at every sweep from the flow of the pattern the track is in at
that sweep. :func:`add_partial` therefore keeps each partial track (its observed span and the
observer's positions) in ``model.partial_tracks_`` (model index → :class:`PartialTrajectory`)
and runs the model's refits itself (:func:`refit_partial`): each sweep of Algorithm 1 is
followed by a blocked step per kept track (:func:`reassign_partial`) that draws its pattern
from its observed part and then its gaps from that pattern. The first draw, made when the
track arrives, comes from its most likely pattern at that time, like the thesis's online
classification. A completion drawn once and kept (kestrel before 0.3) is a draw from an
early, poorer model that the sampler never revisits: where that model had little data the
draw carries eq. 3.5's prior variance, fits no later pattern, and holds its track in a
pattern of its own.

Model averaging: the model states after each of the last ``n_completions`` sweeps are
retained (``DPGP.completion_models_``, :meth:`DPGP.snapshot`) with weights ∝ p(observed
data | model) (the product over trajectories of eq. 3.3 for their observed parts), and
:meth:`DPGP.predict` mixes their predictions with those weights (``weighting="likelihood"``,
the thesis's Bayesian model averaging). Because the retained states are already posterior
(Gibbs) samples, ``weighting="equal"`` — the plain Monte Carlo average — is offered as well.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from ground.motion.dpgp import DPGP
from ground.motion.dpgp.hyperparameters import finish_ingest
from ground.motion.dpgp.likelihoods import loglik, nearest, set_track_data
from ground.motion.dpgp.sampler import gibbs_step
from ground.motion.dpgp.tuples import descriptor, prepare
from ground.motion.gp_threads import single_threaded
from ground.motion.moment_matching import PatternSupport
from kestrel.tracks.trajectory import Trajectory


@dataclass(frozen=True)
class PartialTrajectory:
    """A track with gaps and what the observer did meanwhile.

    trajectory : Trajectory whose ``observed`` mask marks the seen fixes; the ``xy`` of
        unseen fixes are placeholders (ignored), their times are the times to fill in.
    observer_xy : (L, 2) observer position at each of the track's times (metres).
    r_obs : observation radius (metres): a target within it would have been seen.
    """

    trajectory: Trajectory
    observer_xy: np.ndarray
    r_obs: float

    def __post_init__(self) -> None:
        obs = np.asarray(self.observer_xy, float).reshape(-1, 2)
        if len(obs) != len(self.trajectory):
            raise ValueError(f"track {self.trajectory.track_id}: observer_xy has {len(obs)} "
                             f"rows for {len(self.trajectory)} fixes")
        if not self.r_obs >= 0:
            raise ValueError("r_obs must be >= 0")
        if not self.trajectory.observed.any():
            raise ValueError(f"track {self.trajectory.track_id}: no observed fix")
        object.__setattr__(self, "observer_xy", obs)


def observed_span(pt: PartialTrajectory) -> PartialTrajectory:
    """``pt`` cut to its first … last observed fix: interior gaps stay, leading and trailing
    unobserved fixes are dropped (``complete_tails=False``)."""
    idx = np.flatnonzero(pt.trajectory.observed)
    a, b = int(idx[0]), int(idx[-1]) + 1
    if a == 0 and b == len(pt.trajectory):
        return pt
    tr = pt.trajectory
    return PartialTrajectory(Trajectory(tr.track_id, tr.t[a:b], tr.xy[a:b], tr.observed[a:b]),
                             pt.observer_xy[a:b], pt.r_obs)


def _gaps(observed: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs ``[s, e]`` (inclusive) of unobserved indices."""
    out, k, L = [], 0, len(observed)
    while k < L:
        if not observed[k]:
            s = k
            while k < L and not observed[k]:
                k += 1
            out.append((s, k - 1))
        else:
            k += 1
    return out


def _push_out(xy: np.ndarray, obs: np.ndarray, r: float, idx: np.ndarray) -> np.ndarray:
    """Move points ``xy[idx]`` that lie within ``r`` of ``obs[idx]`` radially onto radius
    ``r (1 + 1e-6)``."""
    d = xy[idx] - obs[idx]
    n = np.linalg.norm(d, axis=1)
    bad = n < r
    if bad.any():
        dirs = np.where(n[bad, None] > 1e-12, d[bad] / np.maximum(n[bad, None], 1e-12),
                        np.array([1.0, 0.0]))
        xy[idx[bad]] = obs[idx[bad]] + dirs * r * (1 + 1e-6)
    return xy


def initial_completion(pt: PartialTrajectory) -> np.ndarray:
    """Linear interpolation in time across gaps (constant velocity beyond the ends), pushed
    out of the observer's radius: (L, 2)."""
    tr = pt.trajectory
    m = tr.observed
    to, xo = tr.t[m], tr.xy[m]
    xy = tr.xy.copy()
    if len(to) == 1:
        xy[:] = xo[0]
    else:
        for d in range(2):
            xy[:, d] = np.interp(tr.t, to, xo[:, d])
        v0 = (xo[1] - xo[0]) / (to[1] - to[0])
        v1 = (xo[-1] - xo[-2]) / (to[-1] - to[-2])
        before, after = tr.t < to[0], tr.t > to[-1]
        xy[before] = xo[0] + (tr.t[before] - to[0])[:, None] * v0
        xy[after] = xo[-1] + (tr.t[after] - to[-1])[:, None] * v1
    idx = np.flatnonzero(~m)
    return _push_out(xy, pt.observer_xy, pt.r_obs, idx)


def complete(pt: PartialTrajectory, support: PatternSupport, rng: np.random.Generator,
             max_tries: int = 50, include_noise: bool = True) -> tuple[np.ndarray, int]:
    """One Algorithm-2 draw of the unobserved positions from the flow field ``support``
    (see module docstring); returns (completed xy (L, 2), number of gaps that needed the
    fallback)."""
    tr = pt.trajectory
    t, obs_mask = tr.t, tr.observed
    xy = tr.xy.copy()
    n_fallback = 0
    for s, e in _gaps(obs_mask):
        idx = np.arange(s, e + 1)
        forward = s > 0
        best, best_bad = None, None
        for _ in range(max_tries):
            seg = _draw_gap(xy, t, s, e, forward, support, rng, include_noise)
            n_bad = int(np.sum(np.linalg.norm(seg - pt.observer_xy[idx], axis=1) < pt.r_obs))
            if best_bad is None or n_bad < best_bad:
                best, best_bad = seg, n_bad
            if n_bad == 0:
                break
        assert best is not None
        xy[idx] = best
        if best_bad:
            n_fallback += 1
            xy = _push_out(xy, pt.observer_xy, pt.r_obs, idx)
    return xy, n_fallback


def _draw_gap(xy: np.ndarray, t: np.ndarray, s: int, e: int, forward: bool,
              sup: PatternSupport, rng: np.random.Generator, noise: bool) -> np.ndarray:
    L = len(t)
    n = e - s + 1
    seg = np.empty((n, 2))
    if forward:
        a = s - 1
        x = xy[a].copy()
        has_end = e + 1 < L
        steps = n + (1 if has_end else 0)
        path = np.empty((steps, 2))
        for k in range(steps):
            m, v = sup.predict(x[None], noise)
            f = m[0] + np.sqrt(v[0]) * rng.standard_normal(2)
            x = x + f * (t[a + k + 1] - t[a + k])
            path[k] = x
        seg = path[:n]
        if has_end:
            b = e + 1
            # bridge: x̃_k = x_k + τ_k (x_b − x_b^sim)
            tau = (t[s:e + 1] - t[a]) / (t[b] - t[a])
            seg = seg + tau[:, None] * (xy[b] - path[-1])[None, :]
    else:
        b = e + 1
        x = xy[b].copy()
        for k in range(n - 1, -1, -1):
            m, v = sup.predict(x[None], noise)
            f = m[0] + np.sqrt(v[0]) * rng.standard_normal(2)
            x = x - f * (t[k + 1] - t[k])
            seg[k] = x
    return seg


def _support_for(model: DPGP, i: int) -> PatternSupport:
    """The flow field of trajectory i's pattern given the pattern's other trajectories
    (N_max nearest), or its own current completion when it is alone."""
    cfg, st = model.settings(), model.state_
    p = st.patterns[st.z[i]]
    others = [k for k in p.members if k != i] or [i]
    near = nearest(cfg, st, st.desc[i], others)
    X, Y, g = st.gather_groups(near, cfg.approx.max_cond_points)
    return _population(PatternSupport.build(X, Y, np.exp(p.log_hyp), g, cfg.rho))


def _population(sup: PatternSupport) -> PatternSupport:
    """The support of the pattern's population flow for gap filling: :func:`complete`
    draws the derivative independently per step, which is right for σ_n but not for the
    trajectory's own smooth deviation g (``kernel.track_effect``), so its variance ρσ² is
    left out (drawn per step it would add a random walk to the completion)."""
    return dataclasses.replace(sup, self_scale=1.0)


def _observed_loglik(model: DPGP, partials: Sequence[PartialTrajectory]) -> float:
    """log p(observed data | model state): Σ_i log l(b_{z_i}; observed part of tⁱ)."""
    cfg, st = model.settings(), model.state_
    tot = 0.0
    for i, pt in enumerate(partials):
        z = st.z[i]
        if z < 0:
            continue
        X, Y = prepare(pt.trajectory.observed_part(), cfg.dt)
        tot += loglik(cfg, st, X, Y, descriptor(X), st.patterns[z], i)
    return tot


@dataclass
class _Completions:
    """What :func:`fit_partial` keeps from its last sweeps."""

    models: list[tuple[float, DPGP]]
    xy: list[list[np.ndarray]]
    n_fallback: int = 0


def resample_completions(model: DPGP, partials: Mapping[int, PartialTrajectory],
                         max_tries: int = 50, keep: _Completions | None = None) -> int:
    """Step 1 of Algorithm 2 for the tracks ``partials`` (model index → track): draw each
    track's unobserved positions from the flow of its *current* pattern given the pattern's
    other trajectories (:func:`_support_for`, the Gibbs conditional of the completion given
    the assignments) and replace its flow tuples with those of the completed track; tracks
    without gaps or without a pattern are left as they are. Returns the fallbacks used."""
    cfg, st = model.settings(), model.state_
    n_fallback = 0
    for i, pt in partials.items():
        if st.z[i] < 0 or pt.trajectory.observed.all():
            continue
        xy, nf = complete(pt, _support_for(model, i), st.rng, max_tries,
                          cfg.prediction.include_noise)
        n_fallback += nf
        tr = Trajectory(pt.trajectory.track_id, pt.trajectory.t, xy)
        set_track_data(cfg, st, i, *prepare(tr, cfg.dt))
        if keep is not None:
            keep.xy[i].append(xy)
    return n_fallback


@single_threaded
def fit_partial(model: DPGP, partials: Sequence[PartialTrajectory], n_completions: int = 3,
                max_tries: int = 50, weighting: str = "likelihood",
                complete_tails: bool = False) -> DPGP:
    """Algorithm 2 (§3.3.2) on ``partials``: ``sampler.n_sweeps`` sweeps (at least
    ``n_completions``), each after completing every track's gaps. ``complete_tails``: also
    complete the unobserved fixes before the first and after the last observation (the
    thesis's Algorithm 2 as written); by default a track is learned over its observed span
    (see the module docstring). Sets ``model.completions_`` (per trajectory, the retained
    completions (L, 2)), ``model.completion_models_`` (weight, model) and
    ``model.n_fallback_``; returns ``model``."""
    if weighting not in ("likelihood", "equal"):
        raise ValueError("weighting must be 'likelihood' or 'equal'")
    if n_completions < 1:
        raise ValueError("n_completions must be >= 1")
    partials = list(partials)
    if not complete_tails:
        partials = [observed_span(p) for p in partials]
    init = [Trajectory(p.trajectory.track_id, p.trajectory.t, initial_completion(p))
            for p in partials]
    model.initialise(init)
    n_total = max(model.sampler.n_sweeps, n_completions)
    kept = _Completions([], [[] for _ in partials])
    gaps = {i: p for i, p in enumerate(partials) if not p.trajectory.observed.all()}
    for sweep in range(n_total):
        last = sweep >= n_total - n_completions
        kept.n_fallback += resample_completions(model, gaps, max_tries,
                                                kept if last else None)
        model.sweep()
        if last:
            kept.models.append((_observed_loglik(model, partials), model.snapshot()))
    lw = np.array([k[0] for k in kept.models])
    w = (np.exp(lw - logsumexp(lw)) if weighting == "likelihood"
         else np.full(len(kept.models), 1 / len(kept.models)))
    model.completion_models_ = [(float(wj), m)
                                for wj, (_, m) in zip(w, kept.models, strict=True)]
    model.completions_ = kept.xy
    model.n_fallback_ = kept.n_fallback
    return model


def reassign_partial(model: DPGP, partials: Mapping[int, PartialTrajectory],
                     max_tries: int = 50) -> int:
    """A blocked Gibbs step for each partial track i: draw ``(z_i, completion_i)`` jointly
    from ``p(z_i | observed part of i, rest) · p(completion_i | z_i, observed part, rest)``.

    The first factor is eqs. 3.8–3.9 with eq. 3.3 on the track's observed runs alone: the
    completion integrated out (eq. 3.3 "may be applied to trajectories that are only
    partially complete", §3.2.2); the second is :func:`complete` from the new pattern's other
    trajectories. Both factors are conditionals of the joint posterior of Algorithm 2, so the
    step leaves it invariant, with one approximation: the negative information (the
    rejection of completions the observer would have seen) is left out of the first factor
    (it would weigh each pattern by the probability that its completions stay unseen).
    Without this step a track sits in whatever pattern its current completion fits best: a
    completion drawn where its pattern had little data carries eq. 3.5's prior variance,
    fits only a pattern of its own, and the plain sweep (completion, then z given it) keeps it
    there, because the next completion is drawn from that same singleton. Returns the
    fallbacks used."""
    cfg, st = model.settings(), model.state_
    n_fallback = 0
    for i in st.rng.permutation(sorted(partials)):
        pt = partials[int(i)]
        if st.z[i] < 0 or pt.trajectory.observed.all():
            continue
        set_track_data(cfg, st, int(i), *prepare(pt.trajectory, cfg.dt))
        gibbs_step(cfg, st, int(i))
        n_fallback += resample_completions(model, {int(i): pt}, max_tries)
    return n_fallback


def refit_partial(model: DPGP, max_tries: int = 50) -> DPGP:
    """One online refit of Algorithm 2: the data scales and eq. 3.9 draws re-derived (as
    :meth:`DPGP.add_trajectory`'s refit does), then ``sampler.n_sweeps`` times: one sweep of
    Algorithm 1 over all trajectories (assignments given the current completions,
    hyperparameters, α), then for every track in ``model.partial_tracks_`` the blocked step
    :func:`reassign_partial` (its pattern from its observed part, then its gaps redrawn from
    that pattern). Adds the fallbacks used to ``model.n_fallback_``; returns ``model``."""
    cfg, st = model.settings(), model.state_
    partials = {i: pt for i, pt in getattr(model, "partial_tracks_", {}).items()
                if i < st.n_trajectories and st.ids[i] == str(pt.trajectory.track_id)}
    finish_ingest(cfg, st)
    n_fallback = 0
    for _ in range(cfg.sampler.n_sweeps):
        model.sweep()
        n_fallback += reassign_partial(model, partials, max_tries)
    model.publish()
    model.n_fallback_ = getattr(model, "n_fallback_", 0) + n_fallback
    return model


def _add_without_refit(model: DPGP, trajectory: Trajectory) -> int:
    """:meth:`DPGP.add_trajectory` with its scheduled refit left out (the caller runs it
    with the completions resampled); returns the trajectory's index in the model."""
    sampler = model.sampler
    model.sampler = dataclasses.replace(sampler, refit_every=0)
    try:
        model.add_trajectory(trajectory)
    finally:
        model.sampler = sampler
    return model.state_.n_trajectories - 1


def _first_draw(model: DPGP, pt: PartialTrajectory, rng: np.random.Generator,
                max_tries: int) -> Trajectory:
    """The track a new partial track enters the model as: its gaps completed from the flow
    of its most likely pattern (classified from its observed runs), or, with no learned
    pattern to complete them from (or a new pattern most likely), its observed runs only (a
    straight-line completion would cut corners the target did not cut)."""
    tr = pt.trajectory
    if hasattr(model, "patterns_") and model.n_patterns_ > 0 and len(tr.observed_part()) >= 2:
        j = int(np.argmax(model.pattern_posterior(tr)))
        if j < model.n_patterns_:
            xy, nf = complete(pt, _population(model.pattern_support(j)), rng, max_tries,
                              model.prediction.include_noise)
            model.n_fallback_ = getattr(model, "n_fallback_", 0) + nf
            return Trajectory(tr.track_id, tr.t, xy)
    return tr


@single_threaded
def add_partial(model: DPGP, pt: PartialTrajectory, max_tries: int = 50,
                random_state: int | None = None, complete_tails: bool = False) -> DPGP:
    """Online Algorithm 2 (§3.3.3; module docstring): the new track's gaps are drawn from
    its most likely pattern (:func:`_first_draw`), the track is added with the online
    assignment of §3.2.3 and kept in ``model.partial_tracks_``; when the model's refit is
    due (every ``sampler.refit_every`` trajectories) :func:`refit_partial` runs it, every
    sweep followed by the blocked step that redraws each kept track's pattern and
    completion. ``complete_tails`` as in :func:`fit_partial`; the draws come from the
    model's generator unless ``random_state`` is given. Adds the fallbacks used to
    ``model.n_fallback_``.

    A track added with :meth:`DPGP.add_trajectory` directly (e.g. a fully observed one, or
    the planner's first) enters no registry; a refit that addition triggers is the model's
    own, with the kept completions as they are (they are redrawn at the next refit run
    here). ``partial_tracks_`` is not in the model file (:mod:`ground.motion.model_io`); the
    mission state keeps it next to it (:mod:`ground.missions.model_state`)."""
    rng = (model.state_.rng if random_state is None and hasattr(model, "patterns_")
           else np.random.default_rng(random_state))
    if not complete_tails:
        pt = observed_span(pt)
    i = _add_without_refit(model, _first_draw(model, pt, rng, max_tries))
    if not pt.trajectory.observed.all():
        if not hasattr(model, "partial_tracks_"):
            model.partial_tracks_ = {}
        model.partial_tracks_[i] = pt
    every = model.sampler.refit_every
    if every and model.state_.n_trajectories % every == 0:
        refit_partial(model, max_tries)
    return model

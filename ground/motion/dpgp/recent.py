"""Mixture weights of :meth:`DPGP.predict` from how well each pattern explains the target's
*recent* motion (kestrel deviation from the weights of eqs. 3.8–3.9).

The thesis mixes the patterns' predictions with their posterior given the whole observed
history (eq. 3.8, with eq. 3.3 for a learned pattern and eq. 3.9 for a new one). That is the
posterior of the pattern of the *whole* trajectory. A prediction from the last point needs the
flow the target follows *now*: a vessel on a route absent from training may run alongside a
learned lane for most of its history and then leave it, and a target near a lane's data but
moving across it is "explained" by the lane's large prior weight ``n_j`` as long as the
whole-history likelihoods of all hypotheses are poor. Kestrel (``prediction.weight_window``
= w > 0) scores the hypotheses on the flow tuples of the history's last ``w`` observed
fixes, the window ``(X_w, y_w)``, and keeps the DP prior of eq. 3.8:

    w_j   ∝ n_j · l(b_j; y_w),      j = 1…K                                  (eq. R.1)
    w_new ∝ α   · p(y_w | new, y_c)                                           (eq. R.2)

``l(b_j; y_w)`` is eq. 3.3 applied to the window alone: the joint GP predictive density of
the window's derivatives given the pattern's members (its N_max nearest to the window,
§3.2.2 footnote 7; :func:`ground.motion.dpgp.likelihoods.loglik`). The target's own tuples
before the window are *not* conditioned on: with them, any pattern whose data lie far from
the target would, through the GP's own correlation, "predict" the window from the context as
well as the velocity term does, and win on its prior weight ``n_j ≫ α``. Eq. R.2 is the
new-pattern term of :mod:`ground.motion.dpgp.fallback` (its eq. F.1, with the hyperparameters
of :func:`own_motion_hyp`): the prior mean
continues the velocity that the context ``y_c``, the tuples of the
``prediction.velocity_fixes`` fixes up to the window's first one, implies (the velocity the
target showed just before the window). When no learned flow explains the recent derivatives,
nearly all the weight goes to the velocity-continuing term and the prediction is the target's own
motion; on a learned route the pattern's flow explains them with its smaller σ_n and keeps
its weight. ``weight_window = 0`` gives the thesis's whole-history weights.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from ground.motion.dpgp.fallback import window_log_evidence
from ground.motion.dpgp.likelihoods import loglik
from ground.motion.dpgp.options import Settings
from ground.motion.dpgp.state import DPGPState
from ground.motion.dpgp.tuples import descriptor, prepare
from kestrel.tracks.trajectory import Trajectory


def own_motion_hyp(cfg: Settings, st: DPGPState) -> np.ndarray:
    """Hyperparameters (2, 4) of the velocity-continuing term (eqs. R.2 and F.1, and its
    prediction): σ_f and σ_n at the new pattern's prior median, and both length scales the
    distance a target covers over the weight window, ``(weight_window − 1)`` median sampling
    intervals at the median speed of the training tuples. Kestrel's choice: the term models
    the target's own velocity, which may vary on the scale of the stretch it is judged on;
    the prior median's length scale (a fraction of the data's extent) made it a rigid
    constant velocity that any change of speed within the window refuted."""
    hyp = np.array(st.prior_median, float)
    dts = np.concatenate(st.dts) if st.dts else np.zeros(0)
    speeds = np.hypot(*np.concatenate(st.Y).T) if st.Y and sum(map(len, st.Y)) else []
    if len(dts) and len(speeds):
        # ℓ = (w − 1) · median Δt · median |ẋ|
        ell = max(cfg.prediction.weight_window - 1, 1) * float(np.median(dts)) \
            * float(np.median(speeds))
        if ell > 0:
            hyp[:, 2:] = ell
    return hyp


def own_tuples(traj: Trajectory, n_fixes: int, dt: float | None, skip: int = 0
               ) -> tuple[np.ndarray, np.ndarray]:
    """Flow tuples (:func:`~ground.motion.dpgp.tuples.prepare`, resampled to ``dt``) of the
    stretch of ``traj`` from its ``(n_fixes + skip)``-th last observed fix to its
    ``(skip + 1)``-th last one (fewer fixes if the track is short; none for ``n_fixes < 2``).
    Windows are counted in observed fixes, not tuples, so that they span the same time
    whatever the resampling step."""
    idx = np.flatnonzero(np.asarray(traj.observed, bool))
    end = len(idx) - skip
    start = max(0, end - n_fixes)
    if n_fixes < 2 or end - start < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    a, b = int(idx[start]), int(idx[end - 1]) + 1
    return prepare(Trajectory(traj.track_id, traj.t[a:b], traj.xy[a:b], traj.observed[a:b]),
                   dt)


def recent_log_weights(cfg: Settings, st: DPGPState, history: Trajectory) -> np.ndarray:
    """Unnormalised log weights (K+1,) of eqs. R.1–R.2 for ``history``: the K patterns in
    published order, then the new-pattern term. The window is the tuples of the last
    ``prediction.weight_window`` observed fixes; the context those of the
    ``prediction.velocity_fixes`` fixes up to the window's first one. O(K · cost of one
    window likelihood)."""
    p = cfg.prediction
    Xw, Yw = own_tuples(history, p.weight_window, cfg.dt)
    ctx = own_tuples(history, p.velocity_fixes, cfg.dt, skip=max(p.weight_window - 1, 0))
    sizes = st.pattern_sizes()
    lw = np.empty(len(st.order) + 1)
    desc = descriptor(Xw)
    for j, lab in enumerate(st.order):
        # eq. R.1: log n_j + log l(b_j; y_w)
        lw[j] = np.log(sizes[j]) + loglik(cfg, st, Xw, Yw, desc, st.patterns[lab], None)
    # eq. R.2: log α + log p(y_w | new, y_c)
    lw[-1] = np.log(st.alpha) + window_log_evidence(ctx, (Xw, Yw), own_motion_hyp(cfg, st))
    return lw


def recent_posterior(cfg: Settings, st: DPGPState, history: Trajectory) -> np.ndarray:
    """Eqs. R.1–R.2 normalised: (K+1,), sums to 1."""
    lw = recent_log_weights(cfg, st, history)
    return np.exp(lw - logsumexp(lw))

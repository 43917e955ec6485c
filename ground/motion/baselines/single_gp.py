"""A single GP flow field fitted only to the current trajectory (thesis §3.2.3).

The thesis uses it to show that past trajectories matter: "a GP model that was fit to only the
current trajectory and ignored all past training data". It is the flow-field GP of §3.1.1 —
independent zero-mean GPs for Δx/Δt and Δy/Δt over position, squared-exponential kernel plus
noise (eq. 3.4)

    k(x, x') = σ_f² exp(−½ Σ_d (x_d − x'_d)² / w_d²) + σ_n² δ(x, x')

with (σ_f, σ_n, w_x, w_y) per output set to maximum likelihood (L-BFGS-B on the log
marginal likelihood with analytic gradients, eq. 5.9 of Rasmussen & Williams 2006) — but the
training set is the history's own derivative tuples only; ``fit`` ignores the training data.

Prediction pushes the last point through ``x ← x + f(x) Δt`` in steps of ``step_s``
(default: the history's median interval) with the same moment matching as the DPGP
(:mod:`ground.motion.moment_matching`, Girard et al. 2003, §3.1.1), so the covariance
carries the flow's uncertainty along the uncertain path and its correlation with the
position, and the noise enters as the DPGP's persistent offset ``t² σ_n²``
(:mod:`ground.motion.dpgp.prediction`). An earlier version summed Euler-step variances as
independent errors, ``Σ_k Δt_k² σ²(x_k)``: that grows like ``t Δt`` where a target's error
about its own flow grows like ``t²``, and near the history the ML-II latent variance is
almost zero, so its ellipses were far too small. σ_n is bounded below by ``min_noise_rel``
× the derivative RMS, the DPGP's ``kernel.min_noise_rel`` (kestrel's choice, 0.01). What is
left is the baseline's nature: with a zero-mean prior its flow reverts to zero (the target
stops) a few length scales from the history, which is what the thesis's comparison shows.
This is a small self-contained GP (scikit-learn is not a runtime dependency); the DPGP's own
GP lives in :mod:`ground.motion.gp`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from ground.motion.base import Prediction
from ground.motion.gp_threads import single_threaded
from ground.motion.moment_matching import PatternSupport, propagate_pattern
from kestrel.tracks.trajectory import Trajectory

_LOG2PI = np.log(2 * np.pi)


def _se(a: np.ndarray, b: np.ndarray, sf2: float, w: np.ndarray) -> np.ndarray:
    d = (a[:, None, :] - b[None, :, :]) / w
    return sf2 * np.exp(-0.5 * np.sum(d * d, axis=-1))


def _neg_lml(theta: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
    """−log p(y | X, θ) and its gradient, θ = (log σ_f, log σ_n, log w_1, log w_2).

    log p = −½ yᵀK⁻¹y − ½ log|K| − n/2 log 2π;  ∂/∂θ_j = ½ tr((ααᵀ − K⁻¹) ∂K/∂θ_j).
    """
    sf2, sn2, w = np.exp(2 * theta[0]), np.exp(2 * theta[1]), np.exp(theta[2:])
    n = len(x)
    ks = _se(x, x, sf2, w)
    k = ks + sn2 * np.eye(n)
    try:
        c = cho_factor(k, lower=True)
    except np.linalg.LinAlgError:
        return 1e25, np.zeros_like(theta)
    alpha = cho_solve(c, y)
    lml = -0.5 * y @ alpha - np.sum(np.log(np.diag(c[0]))) - 0.5 * n * _LOG2PI
    inner = np.outer(alpha, alpha) - cho_solve(c, np.eye(n))
    grads = [2 * ks, 2 * sn2 * np.eye(n)]
    for d in range(x.shape[1]):
        diff = (x[:, None, d] - x[None, :, d]) ** 2 / w[d] ** 2
        grads.append(ks * diff)
    g = np.array([0.5 * np.sum(inner * dk) for dk in grads])
    return -lml, -g


class _AxisGP:
    """ML-II hyperparameters (σ_f², σ_n², w) of one output's GP (fewer than 3 tuples: the
    initial guess)."""

    def __init__(self, x: np.ndarray, y: np.ndarray, bounds: list[tuple[float, float]],
                 theta0: np.ndarray) -> None:
        if len(x) >= 3:
            res = minimize(_neg_lml, theta0, args=(x, y), jac=True, method="L-BFGS-B",
                           bounds=bounds, options={"maxiter": 30})
            theta = res.x
        else:
            theta = theta0
        self.sf2, self.sn2 = np.exp(2 * theta[0]), np.exp(2 * theta[1])
        self.w = np.exp(theta[2:])


class SingleTrajectoryGP:
    """GP flow field of the current trajectory only (see module docstring).

    Parameters
    ----------
    step_s : integration step; ``None`` → the history's median sampling interval.
    max_points : use at most the last ``max_points`` derivative tuples (cost is cubic).
    min_length_m : lower bound on the length-scales w.
    min_noise_rel : lower bound on σ_n relative to the derivative RMS.
    """

    def __init__(self, step_s: float | None = None, max_points: int = 150,
                 min_length_m: float = 10.0, min_noise_rel: float = 0.01) -> None:
        if step_s is not None and step_s <= 0:
            raise ValueError("step_s must be > 0")
        if max_points < 1:
            raise ValueError("max_points must be >= 1")
        self.step_s = step_s
        self.max_points = max_points
        self.min_length_m = min_length_m
        if not min_noise_rel > 0:
            raise ValueError("min_noise_rel must be > 0")
        self.min_noise_rel = min_noise_rel

    def fit(self, trajectories: Sequence[Trajectory]) -> Self:
        """Nothing to learn from other trajectories (that is the point of this baseline)."""
        self.n_training_ = len(trajectories)
        return self

    def add_trajectory(self, trajectory: Trajectory) -> Self:
        return self

    @single_threaded  # tiny matrices: threaded BLAS only adds contention (gp_threads)
    def predict(self, history: Trajectory, horizons_s: np.ndarray) -> Prediction:
        h = np.asarray(horizons_s, dtype=float).reshape(-1)
        if len(history) == 0:
            raise ValueError("history is empty")
        if len(history) < 2:
            return Prediction(np.repeat(history.xy[-1][None], len(h), 0),
                              np.zeros((len(h), 2, 2)) + 1e-6 * np.eye(2))
        x, d = history.derivatives()
        x, d = x[-self.max_points:], d[-self.max_points:]
        extent = float(np.max(np.ptp(history.xy, axis=0))) + self.min_length_m
        speed = float(np.sqrt(np.mean(d * d))) + 1e-3
        theta0 = np.log([speed, 0.1 * speed + 1e-3, 0.5 * extent, 0.5 * extent])
        bounds = [(np.log(1e-3), np.log(100 * speed + 1)),
                  (np.log(self.min_noise_rel * speed), np.log(10 * speed + 1)),
                  (np.log(self.min_length_m), np.log(10 * extent)),
                  (np.log(self.min_length_m), np.log(10 * extent))]
        theta0[1] = max(theta0[1], bounds[1][0])
        gps = [_AxisGP(x, d[:, a], bounds, theta0) for a in range(2)]
        hyp = np.array([[np.sqrt(g.sf2), np.sqrt(g.sn2), g.w[0], g.w[1]] for g in gps])
        step = self.step_s or float(np.median(np.diff(history.t)))
        h_max = float(h.max()) if len(h) else 0.0
        n = max(1, int(np.ceil(h_max / step - 1e-9)))
        times = np.minimum(np.arange(n + 1) * step, h_max)
        # x ← x + f(x) Δt, moment-matched (noise-free flow), then + t² σ_n² (persistent)
        ms, cs = propagate_pattern(history.xy[-1], np.zeros((2, 2)),
                                   PatternSupport.build(x, d, hyp), np.diff(times),
                                   include_noise=False)
        ms = np.vstack([history.xy[-1][None], ms])
        cs = np.concatenate([np.zeros((1, 2, 2)), cs])
        cs[:, 0, 0] += times ** 2 * hyp[0, 1] ** 2
        cs[:, 1, 1] += times ** 2 * hyp[1, 1] ** 2
        mean = np.column_stack([np.interp(h, times, ms[:, a]) for a in range(2)])
        cov = np.empty((len(h), 2, 2))
        for i in range(2):
            for j in range(2):
                cov[:, i, j] = np.interp(h, times, cs[:, i, j])
        return Prediction(mean, cov + 1e-6 * np.eye(2))

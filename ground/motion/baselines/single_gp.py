"""A single GP flow field fitted only to the current trajectory (thesis §3.2.3).

The thesis uses it to show that past trajectories matter: "a GP model that was fit to only the
current trajectory and ignored all past training data". It is the flow-field GP of §3.1.1 —
independent zero-mean GPs for Δx/Δt and Δy/Δt over position, squared-exponential kernel plus
noise (eq. 3.4)

    k(x, x') = σ_f² exp(−½ Σ_d (x_d − x'_d)² / w_d²) + σ_n² δ(x, x')

with (σ_f, σ_n, w_x, w_y) per output set to maximum likelihood (L-BFGS-B on the log
marginal likelihood with analytic gradients, eq. 5.9 of Rasmussen & Williams 2006) — but the
training set is the history's own derivative tuples only; ``fit`` ignores the training data.

Prediction integrates the posterior-mean derivative (eq. 3.5) forward with Euler steps of
``step_s`` (default: the history's median interval) and accumulates the posterior variances
(latent variance plus σ_n²) as independent step errors, ``Var x(h) ≈ Σ_k Δt_k² σ²(x_k)``,
into a diagonal covariance.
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
    def __init__(self, x: np.ndarray, y: np.ndarray, bounds: list[tuple[float, float]],
                 theta0: np.ndarray) -> None:
        self.x = x
        if len(x) >= 3:
            res = minimize(_neg_lml, theta0, args=(x, y), jac=True, method="L-BFGS-B",
                           bounds=bounds, options={"maxiter": 30})
            theta = res.x
        else:
            theta = theta0
        self.sf2, self.sn2 = np.exp(2 * theta[0]), np.exp(2 * theta[1])
        self.w = np.exp(theta[2:])
        k = _se(x, x, self.sf2, self.w) + self.sn2 * np.eye(len(x))
        self.c = cho_factor(k, lower=True)
        self.alpha = cho_solve(self.c, y)

    def predict(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance of a derivative at ``xs`` (eq. 3.5), the variance
        including the noise σ_n² (the target's own variation about the flow)."""
        kx = _se(xs, self.x, self.sf2, self.w)
        mean = kx @ self.alpha
        v = cho_solve(self.c, kx.T)
        var = np.maximum(self.sf2 - np.sum(kx * v.T, axis=1), 0.0) + self.sn2
        return mean, var


class SingleTrajectoryGP:
    """GP flow field of the current trajectory only (see module docstring).

    Parameters
    ----------
    step_s : integration step; ``None`` → the history's median sampling interval.
    max_points : use at most the last ``max_points`` derivative tuples (cost is cubic).
    min_length_m : lower bound on the length-scales w.
    """

    def __init__(self, step_s: float | None = None, max_points: int = 150,
                 min_length_m: float = 10.0) -> None:
        if step_s is not None and step_s <= 0:
            raise ValueError("step_s must be > 0")
        if max_points < 1:
            raise ValueError("max_points must be >= 1")
        self.step_s = step_s
        self.max_points = max_points
        self.min_length_m = min_length_m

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
                  (np.log(1e-4), np.log(10 * speed + 1)),
                  (np.log(self.min_length_m), np.log(10 * extent)),
                  (np.log(self.min_length_m), np.log(10 * extent))]
        gps = [_AxisGP(x, d[:, a], bounds, theta0) for a in range(2)]
        step = self.step_s or float(np.median(np.diff(history.t)))
        h_max = float(h.max()) if len(h) else 0.0
        n = max(1, int(np.ceil(h_max / step - 1e-9)))
        times = np.minimum(np.arange(n + 1) * step, h_max)
        xs = np.empty((n + 1, 2))
        var = np.zeros((n + 1, 2))
        xs[0] = history.xy[-1]
        for k in range(n):
            dt = times[k + 1] - times[k]
            mv = [g.predict(xs[k][None, :]) for g in gps]
            xs[k + 1] = xs[k] + dt * np.array([mv[0][0][0], mv[1][0][0]])
            var[k + 1] = var[k] + dt * dt * np.array([mv[0][1][0], mv[1][1][0]])
        mean = np.column_stack([np.interp(h, times, xs[:, a]) for a in range(2)])
        v = np.column_stack([np.interp(h, times, var[:, a]) for a in range(2)]) + 1e-6
        cov = np.zeros((len(h), 2, 2))
        cov[:, 0, 0], cov[:, 1, 1] = v[:, 0], v[:, 1]
        return Prediction(mean, cov)

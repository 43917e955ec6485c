"""Predictors: how a target's Gaussian belief moves forward in time (the process model).

progpy-style separation: the *model* is a fitted motion model from :mod:`ground.motion`
(DPGP or a baseline, fitted elsewhere), the *predictor* (this module) turns it into an
open-loop forecast of a belief, and the *estimator* (:mod:`ground.belief.estimator`) fuses
that forecast with observations.

Every predictor answers ``open_loop(history, mean, cov, dt, n_steps) -> (means, covs)``: the
belief :math:`\\mathcal N(m_k, P_k)` after :math:`k = 1..n` steps of ``dt`` seconds, given the
current belief :math:`\\mathcal N(m_0, P_0)` and the target's observed ``history``.

* :class:`DPGPPredictor` — the thesis's model (§3.2.2 "Classification and Prediction"): the
  pattern posterior of the observed history (eqs. 3.8–3.9) weights the GP flow fields, and the
  Gaussian belief is pushed through the mixture flow by moment matching (Girard et al. 2003,
  the approximation of §3.1.1 "Estimating Future Trajectories") — ``DPGP.propagate``.
* :class:`ModelPredictor` — any model with ``predict(history, horizons_s)`` (the Markov model,
  k-NN, ...): the model forecasts from the last observed point; the forecast's *increments*
  are applied to the current belief,

  .. math:: m_k = m_{k-1} + (\\hat\\mu(\\tau_k) - \\hat\\mu(\\tau_{k-1})),\\quad
            P_k = P_{k-1} + [\\hat\\Sigma(\\tau_k) - \\hat\\Sigma(\\tau_{k-1})]_+
                  + q\\,\\Delta t\\,I

  with :math:`\\tau_k` the time since the last observation. Deviation: the thesis's models
  predict from a known current position; applying increments lets a point predictor drive a
  Gaussian belief after the target has been lost.
* :class:`StationaryPredictor` — pursuit (§3.3.3): the target stays where it was last seen,
  its position uncertainty diffusing at ``q`` m²/s.
"""

from __future__ import annotations

import logging
from typing import Any, Protocol

import numpy as np

from kestrel.tracks.trajectory import Trajectory

log = logging.getLogger(__name__)


def psd2(P: np.ndarray) -> np.ndarray:
    """Nearest symmetric PSD matrices of (..., 2, 2) (eigenvalues clipped at 0)."""
    S = 0.5 * (P + np.swapaxes(P, -1, -2))
    w, V = np.linalg.eigh(S)
    return np.einsum("...ij,...j,...kj->...ik", V, np.maximum(w, 0.0), V)


class BeliefPredictor(Protocol):
    """Open-loop forecast of a Gaussian belief (see module docstring)."""

    def open_loop(self, history: Trajectory, mean: np.ndarray, cov: np.ndarray, dt: float,
                  n_steps: int, *, t_now: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray]: ...

    def learn(self, trajectory: Trajectory) -> None: ...


def _check(dt: float, n_steps: int) -> None:
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")


class StationaryPredictor:
    """Pursuit: :math:`m_k = m_0`, :math:`P_k = P_0 + k\\,q\\,\\Delta t\\,I` (q in m²/s)."""

    def __init__(self, process_var: float = 1.0) -> None:
        if process_var < 0:
            raise ValueError("process_var must be >= 0")
        self.process_var = float(process_var)

    def open_loop(self, history: Trajectory, mean: np.ndarray, cov: np.ndarray, dt: float,
                  n_steps: int, *, t_now: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        _check(dt, n_steps)
        k = np.arange(1, n_steps + 1, dtype=float)
        means = np.repeat(np.asarray(mean, float).reshape(1, 2), n_steps, axis=0)
        covs = np.asarray(cov, float)[None] + (k * self.process_var * dt)[:, None, None] * np.eye(2)
        return means, covs

    def learn(self, trajectory: Trajectory) -> None:
        """Pursuit learns nothing."""


class ModelPredictor:
    """Increments of ``model.predict`` applied to the belief (see module docstring).

    Parameters
    ----------
    model : fitted object with ``predict(history, horizons_s) -> Prediction`` and
        ``add_trajectory(traj)``; ``None`` predictions (unfitted model) fall back to stationary.
    process_var : q, extra diffusion in m²/s added every step.
    """

    def __init__(self, model: Any, process_var: float = 1.0) -> None:
        if process_var < 0:
            raise ValueError("process_var must be >= 0")
        self.model = model
        self.process_var = float(process_var)
        self.n_learned_ = 0

    def _forecast(self, history: Trajectory, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.n_learned_ == 0 or len(history) == 0:
            raise LookupError("no model yet")
        pred = self.model.predict(history, taus)
        mu = np.asarray(pred.mean, float).reshape(-1, 2)
        if pred.cov is None:
            cov = np.zeros((len(taus), 2, 2))
        else:
            cov = np.asarray(pred.cov, float).reshape(-1, 2, 2)
        if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(cov))):
            raise LookupError("non-finite prediction")
        return mu, cov

    def open_loop(self, history: Trajectory, mean: np.ndarray, cov: np.ndarray, dt: float,
                  n_steps: int, *, t_now: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        _check(dt, n_steps)
        obs = history.observed_part() if len(history) else history
        mean = np.asarray(mean, float).reshape(2)
        cov = np.asarray(cov, float).reshape(2, 2)
        t0 = float(obs.t[-1]) if len(obs) else 0.0
        tau0 = max(0.0, (t_now if t_now is not None else t0) - t0)
        taus = tau0 + dt * np.arange(0, n_steps + 1, dtype=float)
        try:
            if tau0 == 0.0:
                mu_k, cov_k = self._forecast(obs, taus[1:])
                mu = np.vstack([obs.xy[-1][None], mu_k])
                cv = np.concatenate([np.zeros((1, 2, 2)), cov_k])
            else:
                mu, cv = self._forecast(obs, taus)
        except LookupError:
            return StationaryPredictor(self.process_var).open_loop(history, mean, cov, dt,
                                                                   n_steps)
        dm = np.diff(mu, axis=0)
        dP = psd2(np.diff(cv, axis=0)) + self.process_var * dt * np.eye(2)
        return mean + np.cumsum(dm, axis=0), cov + np.cumsum(dP, axis=0)

    def learn(self, trajectory: Trajectory) -> None:
        """Online learning (§3.3.3): add the observed part of an episode's track."""
        obs = trajectory.observed_part()
        if len(obs) < 2:
            return
        if self.n_learned_ == 0 and hasattr(self.model, "fit"):
            self.model.fit([obs])
        else:
            self.model.add_trajectory(obs)
        self.n_learned_ += 1


def dpgp_add_partial(model: Any, trajectory: Trajectory, observer_xy: np.ndarray,
                     r_obs: float, complete_tails: bool = False) -> None:
    """Algorithm 2 online (§3.3.3): :func:`ground.motion.partial.add_partial` on the
    episode's track with gaps (``complete_tails`` as there)."""
    from ground.motion.partial import PartialTrajectory, add_partial

    add_partial(model, PartialTrajectory(trajectory, np.asarray(observer_xy, float), r_obs),
                complete_tails=complete_tails)


class DPGPPredictor:
    """DPGP moment-matched propagation of the belief (thesis §3.2.2, §3.1.1).

    .. math:: w = p(b_j \\mid \\text{history})\\ \\text{(eqs. 3.8–3.9)},\\qquad
              (m_k, P_k) = \\text{MM}\\Big(\\sum_j w_j f_j,\\ \\mathcal N(m_{k-1}, P_{k-1})\\Big)

    ``process_var`` adds :math:`q\\,\\Delta t\\,I` per step on top of the GP's own variance.
    Trajectories are learned through ``add_partial`` (Algorithm 2, unobserved gaps filled by
    rejection sampling) when the model offers it, else ``add_trajectory`` on the observed part.
    """

    def __init__(self, model: Any, process_var: float = 0.25,
                 partial_learner: Any | None = dpgp_add_partial) -> None:
        if process_var < 0:
            raise ValueError("process_var must be >= 0")
        self.model = model
        self.process_var = float(process_var)
        self.partial_learner = partial_learner
        self.n_learned_ = 0
        self._w_cache: dict[str, tuple[bytes, np.ndarray]] = {}

    def weights(self, history: Trajectory) -> np.ndarray:
        """Pattern posterior of the observed history, cached per target.

        The estimator's predict and the planner's forecast ask for the same target's weights
        every step, and an unseen target's history does not change between steps; the cache
        holds one entry per track id, keyed by the exact bytes of the history (times,
        positions, observed flags), and is cleared whenever the model learns.
        """
        return self._cached(history)

    def _cached(self, history: Trajectory) -> np.ndarray:
        """The pattern posterior of the history's observed part, cached per target."""
        key = history.t.tobytes() + history.xy.tobytes() + history.observed.tobytes()
        hit = self._w_cache.get(history.track_id)
        if hit is not None and hit[0] == key:
            return hit[1]
        w = np.asarray(self.model.pattern_posterior(history), float)
        self._w_cache[history.track_id] = (key, w)
        return w

    def open_loop(self, history: Trajectory, mean: np.ndarray, cov: np.ndarray, dt: float,
                  n_steps: int, *, t_now: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        _check(dt, n_steps)
        mean = np.asarray(mean, float).reshape(2)
        cov = np.asarray(cov, float).reshape(2, 2)
        if self.n_learned_ == 0 or len(history) == 0:
            return StationaryPredictor(self.process_var).open_loop(history, mean, cov, dt,
                                                                   n_steps)
        w = self._cached(history)
        means, covs = self.model.propagate(mean, cov, w, dt, n_steps)
        means = np.asarray(means, float).reshape(n_steps, 2)
        covs = np.asarray(covs, float).reshape(n_steps, 2, 2)
        k = np.arange(1, n_steps + 1, dtype=float)
        covs = psd2(covs) + (k * self.process_var * dt)[:, None, None] * np.eye(2)
        return means, covs

    def learn(self, trajectory: Trajectory, observer_xy: np.ndarray | None = None,
              r_obs: float | None = None) -> None:
        """Add an episode's track; gaps are completed by Algorithm 2 (``add_partial``) once the
        model has patterns to fill them from (a fresh model takes the observed part)."""
        obs = trajectory.observed_part()
        if len(obs) < 2:
            return
        has_gaps = not bool(np.all(trajectory.observed))
        if (has_gaps and self.partial_learner is not None and observer_xy is not None
                and r_obs is not None and np.isfinite(r_obs) and self.n_learned_ > 0):
            try:
                self.partial_learner(self.model, trajectory, observer_xy, r_obs)
                self.n_learned_ += 1
                self._w_cache.clear()
                return
            except Exception as exc:  # noqa: BLE001 - fall back to the observed part
                log.warning("partial-observability update failed (%s); using observed part", exc)
        # the track with its observed flags: flow tuples come from runs of observed fixes
        # only, not from chords across the gaps (ground.motion.dpgp.tuples.prepare)
        if self.n_learned_ == 0:
            self.model.fit([trajectory])
        else:
            self.model.add_trajectory(trajectory)
        self.n_learned_ += 1
        self._w_cache.clear()

"""The estimator: one Gaussian belief per target, kept by a filterpy Kalman filter (§3.3.2).

State: the target's position :math:`x \\in \\mathbb R^2` (metres), belief
:math:`\\mathcal N(m, P)`.

* **Predict** — the motion model's forecast (:mod:`ground.belief.predictor`) replaces the
  linear :math:`F m,\\ F P F^T + Q` of a textbook Kalman filter: the DPGP flow is nonlinear and
  its moment-matched propagation gives :math:`(m^-, P^-)` directly.
* **Seen** — the camera returns the exact position (§3.3.1): a Kalman update with
  :math:`H = I` and a tiny :math:`R = \\sigma_z^2 I`,

  .. math:: K = P^- (P^- + R)^{-1},\\quad m = m^- + K (z - m^-),\\quad P = (I - K) P^-.

* **Unseen** — negative information (§3.3.2): the target is *not* within ``r_obs`` of the
  helicopter, so the belief becomes the Gaussian restricted to the complement of the disc,
  moment-matched (:func:`ground.belief.disc.split_by_disc`):

  .. math:: p(x \\mid \\text{unseen}) \\propto \\mathcal N(x; m^-, P^-)\\,
            \\mathbb 1[\\|x - h\\| > r_{obs}].

  If (numerically) all the mass was inside the disc the belief contradicts the observation;
  the covariance is then inflated by :math:`r_{obs}^2 I` before splitting (a lost target).
* **Alert** — the ground alert network (§3.3.3) gives the initial position and velocity; the
  belief is re-initialised there with a small covariance, and a two-point pseudo-history
  carrying the velocity lets the motion model classify the target from the first step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import KalmanFilter

from ground.belief.disc import split_by_disc, standard_normal_points
from ground.belief.predictor import BeliefPredictor
from kestrel.tracks.trajectory import Trajectory


@dataclass(frozen=True)
class BeliefConfig:
    """Estimator settings, validated at construction.

    r_obs : observation radius (m); obs_std : camera noise σ_z (m); alert_std : σ of the alert's
    position (m); n_points : integration points for the negative-information update;
    negative_information : apply the "unseen" update (off reproduces plain last-seen pursuit).
    """

    r_obs: float
    obs_std: float = 0.05
    alert_std: float = 1.0
    n_points: int = 2048
    negative_information: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.r_obs > 0:
            raise ValueError(f"r_obs must be positive, got {self.r_obs}")
        if not self.obs_std > 0 or not self.alert_std > 0:
            raise ValueError("obs_std and alert_std must be positive")
        if self.n_points < 8:
            raise ValueError("n_points must be >= 8")


@dataclass
class TrackLog:
    """What was seen of one target during an episode (for online learning, Algorithm 2)."""

    t: list[float] = field(default_factory=list)
    xy: list[np.ndarray] = field(default_factory=list)
    observed: list[bool] = field(default_factory=list)
    observer_xy: list[np.ndarray] = field(default_factory=list)

    def trajectory(self, track_id: str) -> Trajectory:
        return Trajectory(track_id, np.array(self.t, float),
                          np.array(self.xy, float).reshape(-1, 2), np.array(self.observed, bool))


class TargetBelief:
    """Gaussian belief over one target's position (see module docstring)."""

    def __init__(self, track_id: str, config: BeliefConfig) -> None:
        self.track_id = str(track_id)
        self.config = config
        self.kf = KalmanFilter(dim_x=2, dim_z=2)
        self.kf.F = np.eye(2)
        self.kf.H = np.eye(2)
        self.kf.R = config.obs_std**2 * np.eye(2)
        self._z = standard_normal_points(config.n_points, config.seed)
        self.t = 0.0
        self.intercepted = False
        self.n_contradictions = 0
        self._hist_t: list[float] = []
        self._hist_xy: list[np.ndarray] = []
        self.log = TrackLog()

    # -- state ------------------------------------------------------------------------------
    @property
    def mean(self) -> np.ndarray:
        """(2,) belief mean, metres."""
        return self.kf.x.reshape(2).copy()

    @property
    def cov(self) -> np.ndarray:
        """(2, 2) belief covariance, m²."""
        return np.array(self.kf.P, dtype=float)

    def history(self) -> Trajectory:
        """Observed positions so far (alert pseudo-history first) for the motion model."""
        return Trajectory(self.track_id, np.array(self._hist_t, float),
                          np.array(self._hist_xy, float).reshape(-1, 2))

    # -- alerts -----------------------------------------------------------------------------
    def initialise(self, t: float, position: np.ndarray, velocity: np.ndarray | None = None
                   ) -> None:
        """Re-initialise from an alert (§3.3.3): N(position, alert_std² I)."""
        p = np.asarray(position, float).reshape(2)
        self.kf.x = p.reshape(2, 1).copy()
        self.kf.P = self.config.alert_std**2 * np.eye(2)
        self.t = float(t)
        self.intercepted = False
        self._hist_t, self._hist_xy = [], []
        if velocity is not None and np.all(np.isfinite(velocity)):
            v = np.asarray(velocity, float).reshape(2)
            self._hist_t.append(float(t) - 1.0)
            self._hist_xy.append(p - v)
        self._hist_t.append(float(t))
        self._hist_xy.append(p.copy())
        self.log = TrackLog()

    # -- predict ----------------------------------------------------------------------------
    def predict(self, predictor: BeliefPredictor, t_new: float) -> None:
        """Propagate the belief to ``t_new`` with the motion model (one step)."""
        dt = float(t_new) - self.t
        if dt <= 0:
            return
        means, covs = predictor.open_loop(self.history(), self.mean, self.cov, dt, 1,
                                          t_now=self.t)
        self.kf.x = means[0].reshape(2, 1).copy()
        self.kf.P = 0.5 * (covs[0] + covs[0].T)
        self.t = float(t_new)

    # -- updates ----------------------------------------------------------------------------
    def update_seen(self, t: float, xy: np.ndarray, observer_xy: np.ndarray | None = None
                    ) -> None:
        """Exact observation (tiny R) through filterpy's Kalman update."""
        z = np.asarray(xy, float).reshape(2)
        self.kf.update(z.reshape(2, 1))
        self.t = float(t)
        if self._hist_t and t <= self._hist_t[-1]:
            self._hist_t.pop()
            self._hist_xy.pop()
        self._hist_t.append(float(t))
        self._hist_xy.append(z.copy())
        self._log(t, z, True, observer_xy)

    def update_unseen(self, t: float, observer_xy: np.ndarray) -> float:
        """Negative information: not within ``r_obs`` of ``observer_xy``. Returns p_in before."""
        h = np.asarray(observer_xy, float).reshape(2)
        self._log(t, self.mean, False, h)
        if not self.config.negative_information:
            return float("nan")
        m, P = self.mean[None], self.cov[None]
        s = split_by_disc(m, P, h[None], self.config.r_obs, self._z)
        if s.p_in[0] > 1.0 - 4.0 / len(self._z):
            self.n_contradictions += 1
            P = P + self.config.r_obs**2 * np.eye(2)
            s = split_by_disc(m, P, h[None], self.config.r_obs, self._z)
        self.kf.x = s.mean_out[0].reshape(2, 1).copy()
        self.kf.P = 0.5 * (s.cov_out[0] + s.cov_out[0].T)
        return float(s.p_in[0])

    def _log(self, t: float, xy: np.ndarray, seen: bool, observer_xy: np.ndarray | None) -> None:
        if self.log.t and t <= self.log.t[-1]:
            return
        self.log.t.append(float(t))
        self.log.xy.append(np.asarray(xy, float).reshape(2).copy())
        self.log.observed.append(bool(seen))
        self.log.observer_xy.append(
            np.full(2, np.nan) if observer_xy is None else np.asarray(observer_xy, float).copy())


class BeliefTracker:
    """Beliefs for all targets of a mission, created from alerts (§3.3.3)."""

    def __init__(self, config: BeliefConfig) -> None:
        self.config = config
        self.beliefs: dict[str, TargetBelief] = {}

    def reset(self, t: float, alerts: dict[str, tuple[np.ndarray, np.ndarray | None]]) -> None:
        """Start an episode: one belief per alerted target id → (position, velocity)."""
        self.beliefs = {}
        for i, (tid, (pos, vel)) in enumerate(sorted(alerts.items())):
            cfg = BeliefConfig(**{**self.config.__dict__, "seed": self.config.seed + i})
            b = TargetBelief(tid, cfg)
            b.initialise(t, pos, vel)
            self.beliefs[tid] = b

    def step(self, predictor: BeliefPredictor, t: float, observer_xy: np.ndarray,
             seen: dict[str, np.ndarray], intercepted: set[str] | None = None) -> None:
        """Predict every belief to ``t`` and update it with seen / unseen."""
        for tid, b in self.beliefs.items():
            b.predict(predictor, t)
            if tid in seen:
                b.update_seen(t, seen[tid], observer_xy)
            else:
                b.update_unseen(t, observer_xy)
            if intercepted is not None and tid in intercepted:
                b.intercepted = True

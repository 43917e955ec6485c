"""Intruder monitoring (thesis §6.2.3, Fig. 6-1(d)): a camera watches an intruder that
wanders toward a sensitive location at the origin.

State ``[cam_x, cam_y, int_x, int_y]`` in [−1, 1]⁴. The camera moves by its action,
s_cam ← clip(s_cam + a, −1, 1) with a ∈ [−0.1, 0.1]² (thesis), and watches a circle of radius
r_cam = 0.5. The intruder drifts toward s_sensitive = [0, 0] with additive uniform noise. The
thesis's per-step quantity

    c(s_cam, X) = Σ_i min(‖s_cam − X_i‖, 0.5) / max(‖s_sensitive − X_i‖, 0.05)

grows when the camera is far from an intruder that is close to the sensitive location, so it is
a cost; the reward is ρ = −c (the thesis prints it without a sign). With one intruder
c ≤ 0.5 / 0.05 = 10.

Not given by the thesis, chosen here and recorded by the experiments:

* one intruder (the sum has a single term);
* intruder drift speed 0.05 per step toward the origin (:data:`INTRUDER_SPEED`, never
  overshooting it) plus noise U[−0.05, 0.05]² (:data:`INTRUDER_NOISE`), clipped to [−1, 1]²;
* start: camera at the origin, intruder at radius 1 at a uniformly random angle;
* horizon T = 20 steps (:data:`INTRUDER_HORIZON`), so a return lies in [−200, 0].
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from firmware_sim.rigs.vector_rig import VectorRig

CAMERA_RADIUS = 0.5
MIN_DISTANCE = 0.05
MAX_CAMERA_STEP = 0.1
INTRUDER_SPEED = 0.05  # not given by the thesis; chosen here
INTRUDER_NOISE = 0.05  # not given by the thesis; chosen here
INTRUDER_HORIZON = 20  # not given by the thesis; chosen here
MAX_COST = CAMERA_RADIUS / MIN_DISTANCE


def monitoring_cost(camera: np.ndarray, intruder: np.ndarray) -> np.ndarray:
    """c = min(‖s_cam − X‖, 0.5) / max(‖X − s_sensitive‖, 0.05) per row (thesis §6.2.3)."""
    seen = np.minimum(np.linalg.norm(camera - intruder, axis=-1), CAMERA_RADIUS)
    return seen / np.maximum(np.linalg.norm(intruder, axis=-1), MIN_DISTANCE)


def intruder_drift(intruder: np.ndarray) -> np.ndarray:
    """The intruder's mean step: speed 0.05 toward the origin, stopping at it."""
    dist = np.linalg.norm(intruder, axis=-1, keepdims=True)
    step = np.minimum(INTRUDER_SPEED, dist)
    return -intruder / np.maximum(dist, 1e-12) * step


class IntruderEnv(VectorRig):
    """Gymnasium env ``kestrel/IntruderMonitoring-v0``: state ``[cam, intruder]``, action
    ``[dx, dy]`` of the camera."""

    def __init__(self, horizon: int = INTRUDER_HORIZON):
        self.horizon = int(horizon)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float64)
        self.action_space = spaces.Box(
            -MAX_CAMERA_STEP, MAX_CAMERA_STEP, shape=(2,), dtype=np.float64
        )
        self.return_range = (-MAX_COST * self.horizon, 0.0)

    def reset_batch(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Camera at the origin; intruder at radius 1, angle ~ U[0, 2π)."""
        ang = rng.uniform(0.0, 2 * np.pi, size=n)
        return np.column_stack([np.zeros(n), np.zeros(n), np.cos(ang), np.sin(ang)])

    def step_batch(self, states, actions, rng):
        """Camera += a; intruder += drift + U[−0.05, 0.05]²; reward −c(s_cam', X')."""
        a = self.clip_actions(actions)
        cam = np.clip(states[:, :2] + a, -1.0, 1.0)
        x = states[:, 2:]
        noise = rng.uniform(-INTRUDER_NOISE, INTRUDER_NOISE, size=x.shape)
        x = np.clip(x + intruder_drift(x) + noise, -1.0, 1.0)
        nxt = np.column_stack([cam, x])
        return nxt, -monitoring_cost(cam, x), np.zeros(len(states), dtype=bool)

"""What the helicopter knows after a step (thesis §3.3.1) and the ground alert network
(§3.3.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Observation:
    """What the helicopter knows after a step (thesis §3.3.1 observation).

    targets[i]: exact (2,) position when the camera sees target i, else ``None``;
    intercepted[i]: target i has been intercepted; active[i]: target i is in the world.
    """

    step: int
    t_s: float
    heli_xy: np.ndarray
    targets: tuple[np.ndarray | None, ...]
    intercepted: tuple[bool, ...]
    active: tuple[bool, ...]
    track_ids: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Alert:
    """Ground alert network report at episode start (§3.3.3): true position and velocity."""

    track_id: str
    t_s: float
    xy: np.ndarray
    v_xy: np.ndarray

"""The state of a MAVLink mission at a world step: where the helicopter was and what the
camera reported (thesis §3.3.1), from the vehicle's telemetry.

Helicopter position. The vehicle flies straight at its speed limit (first order, §3.2.1), so
its position at a step instant is the latest LOCAL_POSITION_NED sample at or before the step
propagated with its velocity, never past the commanded target. Targets: the ADSB_VEHICLE
reports of the step, converted to the world frame with GPS_GLOBAL_ORIGIN; a target not in
view is None.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from ground.link.link import MavLink
from ground.link.mission_sync import MissionSync
from ground.link.steps import StepFrame
from kestrel.mission.observations import Alert, Observation

_FAR = 1e12  # an unseen target's stand-in position: out of every radius, finite


def heli_at(link: MavLink, t_ms: int, dt_ms: int, goal: np.ndarray | None,
            fallback: np.ndarray) -> tuple[np.ndarray, bool]:
    """Helicopter position at simulated time ``t_ms`` and whether the sample was stale.

    x(t) = x(t_s) + v(t_s)·(t − t_s), never beyond the commanded ``goal``, from the latest
    sample s at or before t (samples after t may already show the next episode's teleport);
    the nearest sample when none is recent; ``fallback`` when there is none."""
    with link.lock:
        samples = list(link.positions)
    if not samples:
        return fallback.copy(), False
    before = [s for s in samples if t_ms - dt_ms <= s[0] <= t_ms]
    tb, xy, v = before[-1] if before else min(samples, key=lambda s: abs(s[0] - t_ms))
    dt = (t_ms - tb) / 1000.0
    p = xy + v * dt
    if dt > 0 and goal is not None and math.dist(p, xy) > math.dist(goal, xy):
        p = goal.copy()
    return np.asarray(p, dtype=float), abs(dt) > 2 * dt_ms / 1000.0


class StepReader:
    """Observations and alerts of episode steps from the link's frames (module docstring)."""

    def __init__(self, link: MavLink, sync: MissionSync, stats: Counter[str]) -> None:
        self.link = link
        self.sync = sync
        self.stats = stats

    def observe(self, e: int, k: int, f: StepFrame | None, heli_xy: np.ndarray,
                intercepted: np.ndarray) -> tuple[Observation, np.ndarray]:
        """Step ``k`` of episode ``e`` as frame ``f`` reported it (None: nothing arrived)."""
        m = self.sync.manifest(e)
        n = len(m.ids)
        targets: list[np.ndarray | None] = [None] * n
        origin = self.link.state.origin
        if f is not None and origin is not None:
            for r in f.reports:
                i = self.sync.target_of(e, r)
                if i is None:
                    self.stats["reports_unknown_target"] += 1
                    continue
                targets[i] = np.array(origin.to_local(r.lat_deg, r.lon_deg))
        seen = np.array([p is not None for p in targets], dtype=bool)
        kk = min(k, m.n_steps)
        obs = Observation(
            step=k, t_s=k * self.sync.config.dt_s, heli_xy=heli_xy.copy(),
            targets=tuple(targets), intercepted=tuple(bool(v) for v in intercepted),
            active=tuple(bool(v) for v in m.active[kk]), track_ids=m.ids)
        return obs, seen

    def alerts(self, e: int, f: StepFrame) -> list[Alert]:
        """The alert-network announcements (§3.3.3, squawk 1) of episode ``e``'s start."""
        origin = self.link.state.origin
        m = self.sync.manifest(e)
        out = []
        for r in f.alerts:
            i = self.sync.target_of(e, r)
            if i is not None and origin is not None:
                v = r.v_xy if r.v_xy is not None else np.zeros(2)
                out.append(Alert(m.ids[i], 0.0, np.array(origin.to_local(r.lat_deg, r.lon_deg)),
                                 np.asarray(v, float)))
        return out


def targets_xy(obs: Observation) -> np.ndarray:
    """(n, 2) positions for the reward model: unseen targets out of every radius (exact for
    every term that depends on them, because r_int ≤ r_obs)."""
    return np.array([p if p is not None else (_FAR, _FAR) for p in obs.targets],
                    dtype=float).reshape(-1, 2)


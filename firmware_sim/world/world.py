"""The simulated world: the targets' true paths in simulated time, the camera, the helicopter.

Thesis §3.2.1 / §3.3.1: the state is the joint position of the agent and the targets
``(x^a, y^a, x^target, y^target)``. The agent's next position given an action is deterministic
and known; the targets move along their (unknown to the agent) true paths. The camera of §3.3.1
returns a target's *exact* position iff it lies within the observation radius ``r_obs`` of the
agent, and nothing otherwise; a target is intercepted when the agent comes within the
interception radius ``r_int`` (``r_int`` ≪ ``r_obs``).

Frames: the world is a local metric frame, ``x`` east and ``y`` north, in metres (the
trajectory CSV frame). The MAVLink endpoint converts to NED (north = y, east = x).

Nothing here knows about rewards or MAVLink; :mod:`firmware_sim.world.mission_env` adds the
mission of :mod:`kestrel.mission` (rewards, action sets, episodes) and :mod:`firmware_sim.heli`
the vehicle endpoint.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from kestrel.mission.roster import EpisodeRoster
from kestrel.tracks.trajectory import Trajectory


class World:
    """The targets' true paths of one episode, sampled on the mission's time grid.

    Parameters
    ----------
    tracks : sequence of Trajectory
        True paths; times are seconds since the episode start (a track may start later than 0
        and end before the others: outside ``[t[0], t[-1]]`` the target is *inactive* — not in
        the world, never observable, earns no reward).
    dt_s : float
        Length of one simulated step.
    n_steps : int
        Number of steps to precompute (positions at ``k * dt_s`` for ``k = 0..n_steps``).

    Attributes
    ----------
    positions : (n_steps + 1, n, 2) float array — true position of each target at step k
        (linear interpolation of the track, the last point held outside the track's span).
    active : (n_steps + 1, n) bool array — target present at step k.
    """

    def __init__(self, tracks: Sequence[Trajectory], dt_s: float, n_steps: int) -> None:
        if dt_s <= 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        if n_steps < 0:
            raise ValueError(f"n_steps must be >= 0, got {n_steps}")
        self.tracks = list(tracks)
        self.dt_s = float(dt_s)
        self.n_steps = int(n_steps)
        self.track_ids = tuple(tr.track_id for tr in self.tracks)
        tk = np.arange(self.n_steps + 1) * self.dt_s
        n = len(self.tracks)
        self.positions = np.zeros((self.n_steps + 1, n, 2))
        self.active = np.zeros((self.n_steps + 1, n), dtype=bool)
        for i, tr in enumerate(self.tracks):
            self.positions[:, i, 0] = np.interp(tk, tr.t, tr.xy[:, 0])
            self.positions[:, i, 1] = np.interp(tk, tr.t, tr.xy[:, 1])
            # a step counts as "inside" the track if it lies within its span (half-step slack so
            # float rounding of k*dt never drops the first or last sample)
            eps = 1e-9 * max(1.0, self.dt_s)
            self.active[:, i] = (tk >= tr.t[0] - eps) & (tk <= tr.t[-1] + eps)

    @property
    def n_targets(self) -> int:
        return len(self.tracks)

    def last_active_step(self) -> int:
        """The last step at which any target is still in the world (0 if none ever is)."""
        any_active = np.flatnonzero(self.active.any(axis=1))
        return int(any_active[-1]) if len(any_active) else 0

    def roster(self, episode: int) -> EpisodeRoster:
        """The episode's roster as the vehicle announces it (:mod:`kestrel.mission.roster`)."""
        return EpisodeRoster.from_active(episode, self.track_ids, self.active)


class Camera:
    """Exact-or-nothing sensor of thesis §3.3.1.

    .. math:: z_i = x_i^{target} \\text{ if } \\lVert x_i^{target} - x^a \\rVert \\le r_{obs}
              \\text{ else } \\varnothing

    ``r_obs = inf`` is the full-information case of §3.2 (dense sensor network).
    """

    def __init__(self, r_obs_m: float) -> None:
        if not r_obs_m > 0:
            raise ValueError(f"r_obs_m must be > 0, got {r_obs_m}")
        self.r_obs_m = float(r_obs_m)

    def seen_mask(self, heli_xy: np.ndarray, targets_xy: np.ndarray,
                  active: np.ndarray | None = None) -> np.ndarray:
        """(n,) bool: which targets the camera sees from ``heli_xy`` (2,)."""
        d2 = np.sum((np.asarray(targets_xy) - np.asarray(heli_xy)) ** 2, axis=-1)
        seen = d2 <= self.r_obs_m ** 2
        return seen if active is None else seen & active

    def observe(self, heli_xy: np.ndarray, targets_xy: np.ndarray,
                active: np.ndarray | None = None) -> tuple[np.ndarray | None, ...]:
        """Per target: its exact position (2,) if seen, else ``None``."""
        seen = self.seen_mask(heli_xy, targets_xy, active)
        return tuple(targets_xy[i].copy() if s else None for i, s in enumerate(seen))


class Helicopter:
    """Kinematic helicopter: flies straight towards a position target at most ``speed_ms``.

    Horizontal motion is first order (velocity changes instantly, speed is limited), which is
    the thesis's deterministic, known agent transition (§3.2.1); vertical motion has its own
    rate limit. ``yaw`` follows the direction of horizontal motion (radians, 0 = north,
    clockwise positive, as in MAVLink).
    """

    def __init__(self, xy: Sequence[float], alt_m: float = 0.0, speed_ms: float = 10.0,
                 climb_ms: float = 2.5) -> None:
        if not speed_ms > 0 or not climb_ms > 0:
            raise ValueError("speed_ms and climb_ms must be > 0")
        self.xy = np.asarray(xy, dtype=float).reshape(2).copy()
        self.alt_m = float(alt_m)
        self.speed_ms = float(speed_ms)
        self.climb_ms = float(climb_ms)
        self.target_xy = self.xy.copy()
        self.target_alt_m = self.alt_m
        self.vel_xy = np.zeros(2)
        self.vz_ms = 0.0  # up positive
        self.yaw = 0.0
        self.velocity_cmd: np.ndarray | None = None  # (2,) m/s when under velocity control
        self.velocity_cmd_until: float = 0.0

    def set_target(self, xy: Sequence[float] | None = None, alt_m: float | None = None) -> None:
        """New position target (``None`` keeps that part); cancels velocity control."""
        if xy is not None:
            self.target_xy = np.asarray(xy, dtype=float).reshape(2).copy()
        if alt_m is not None:
            self.target_alt_m = float(alt_m)
        self.velocity_cmd = None

    def hold(self) -> None:
        """Hover here."""
        self.set_target(self.xy, self.alt_m)

    def set_velocity(self, v_xy: Sequence[float], until_s: float) -> None:
        """Fly at ``v_xy`` (clipped to the speed limit) until simulated time ``until_s``."""
        v = np.asarray(v_xy, dtype=float).reshape(2)
        s = float(np.hypot(*v))
        if s > self.speed_ms:
            v = v * (self.speed_ms / s)
        self.velocity_cmd = v
        self.velocity_cmd_until = float(until_s)

    def advance(self, dt_s: float, t_s: float = 0.0) -> None:
        """Integrate ``dt_s`` seconds of flight (``t_s`` = simulated time at the end)."""
        if self.velocity_cmd is not None:
            if t_s > self.velocity_cmd_until:
                self.velocity_cmd = None
                self.hold()
                self.vel_xy = np.zeros(2)
            else:
                self.vel_xy = self.velocity_cmd.copy()
                self.xy = self.xy + self.vel_xy * dt_s
                self.target_xy = self.xy.copy()
        if self.velocity_cmd is None:
            d = self.target_xy - self.xy
            dist = float(math.hypot(d[0], d[1]))
            step = min(dist, self.speed_ms * dt_s)
            if dist > 1e-9:
                self.xy = self.xy + d * (step / dist)
                self.vel_xy = d * (step / dist / dt_s) if dt_s > 0 else np.zeros(2)
            else:
                self.xy = self.target_xy.copy()
                self.vel_xy = np.zeros(2)
        if float(np.hypot(*self.vel_xy)) > 1e-6:
            self.yaw = math.atan2(self.vel_xy[0], self.vel_xy[1])  # atan2(east, north)
        dz = self.target_alt_m - self.alt_m
        climb = max(-self.climb_ms * dt_s, min(self.climb_ms * dt_s, dz))
        self.alt_m += climb
        self.vz_ms = climb / dt_s if dt_s > 0 else 0.0

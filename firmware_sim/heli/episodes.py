"""The simulated world behind the endpoint: episodes, world steps, rewards and what the
camera reports (thesis §3.3.1).

Every world step (the scenario's ``dt_s`` of simulated time) is one UDP datagram
(:func:`kestrel.mavlink.connection.one_datagram`), so a ground station receives a step whole
or not at all: SYSTEM_TIME (``time_boot_ms`` = the step's simulated time); then each target
the camera sees (exactly, iff within r_obs) as ADSB_VEHICLE (:mod:`kestrel.mavlink.targets`:
emitter ADSB_EMITTER_TYPE_POINT_OBSTACLE, ICAO from the track id, callsign ``TGT01``…,
squawk 0, no velocity flags: the camera measures position only) immediately followed by
CAMERA_TRACKING_GEO_STATUS (velocities NaN = unknown); last the helicopter's position at the
step instant, LOCAL_POSITION_NED (GLOBAL_POSITION_INT at an episode's first step, whose
position is the start cell: a LOCAL_POSITION_NED there would carry the same time as the
previous episode's last step but the position after the teleport). The closing message tells
the ground station the step's reports are complete. At each episode start, when the
scenario has a ground alert network (§3.3.3), every target is announced once as ADSB_VEHICLE
with squawk 1 and valid velocity/heading flags (true initial position and velocity).
Episode boundaries and interceptions are STATUSTEXT (:mod:`kestrel.mavlink.events`:
``EPISODE n start (k targets)``, ``EPISODE n end reward R``, ``TGT02 intercepted``); each
episode start also announces the episode's roster — its targets' ids and the steps each is in
the world, never their positions (:mod:`kestrel.mission.roster`) — so the ground station
learns the targets from the vehicle.

A ground station dates a text by the world step it arrived after, so the texts of a step's
events (episode start and roster, interceptions) travel inside that step's datagram, after
the reports and before the closing position: reordering on the network cannot move them to
another step. The episode end text goes out with the next episode's first step (after the
last episode: on its own).

Nothing of a world step is acknowledged, so each step datagram is sent ``step_copies`` times
(default :data:`STEP_COPIES`): the very same bytes again, one copy per pass of the vehicle's
loop (about 10 ms apart), and whatever copies are still owed just before the next step's
datagram (at an episode's end: a copy of the last step after the next episode's first would
date the last step's texts by the new episode), which a ground station that got the first
drops as a duplicate (:mod:`kestrel.mavlink.datagram`) and one that lost it reads instead.
On a link losing p of its datagrams independently a step is then lost with probability p³
(20 %: 0.008, 30 %: 0.027) instead of p. Each lost step is a move the helicopter does not
make and a sighting the planner does not get; with partially observed targets one such step
at the wrong moment can lose the target for the rest of the episode, which is why three
copies and not two (two lost a step with probability 0.04 at 20 % loss, and the mean
episode reward fell by 136–140 below the loss-free run's). The number of copies is chosen
here (the thesis has no link); a ``.tlog`` records each message once.
The roster is repeated in the datagrams of the episode's first :data:`ROSTER_STEPS` steps
(the texts name their episode, so a repeat is idempotent): a ground station that lost the
first step's datagrams still has the roster with the first step it joins at.
The reward is the scenario's reward model (§3.3.2) on
the true world.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from firmware_sim.heli.config import STEP_COPIES, WorldConfig
from firmware_sim.heli.context import HeliContext
from firmware_sim.heli.telemetry import Telemetry
from firmware_sim.world.world import Camera, World
from kestrel.mavlink import events
from kestrel.mavlink.connection import one_datagram
from kestrel.mavlink.dialect import mavlink
from kestrel.mavlink.targets import (
    ALERT_SQUAWK,
    REPORT_SQUAWK,
    callsign_for,
    encode_velocity,
    icao_for,
)

#: the episode's first steps whose datagrams repeat its roster (module docstring)
ROSTER_STEPS = 3


class Episodes:
    """Steps the world of mission ``config`` (targets from ``source.tracks(e)``) on its time
    grid as simulated time advances; ``episode`` is the current episode (−1 before the
    first), ``episode_rewards`` the totals of the finished ones."""

    def __init__(self, ctx: HeliContext, config: Any, source: Any, world: WorldConfig,
                 telemetry: Telemetry, step_copies: int = STEP_COPIES) -> None:
        self.ctx = ctx
        self.step_copies = int(step_copies)
        self.config = config
        self.source = source
        self.max_episodes = world.episodes
        self.reset_position = world.reset_position
        self.telemetry = telemetry
        self.camera = Camera(config.r_obs_m)
        self.episode = -1
        self.episode_rewards: list[float] = []
        self.world: World | None = None
        self.k = 0
        self.n_steps = 0
        self.ep_reward = 0.0
        self.intercepted = np.zeros(0, dtype=bool)
        self.callsigns: list[str] = []
        self._t0 = 0.0
        self._last_xy = np.zeros(2)
        self._step_texts: list[str] = []
        self._roster_texts: list[str] = []
        self._echoes: list[list] = []  # [datagram, copies still owed]

    @property
    def finished(self) -> bool:
        """Whether the episode limit has been reached."""
        return self.max_episodes is not None and self.episode >= self.max_episodes

    def start_xy(self) -> np.ndarray:
        cfg = self.config
        return cfg.cell_centre(cfg.cell_of(cfg.agent_start))

    def advance_to(self, target_s: float) -> None:
        """Integrate the vehicle to simulated time ``target_s``; step the world on its grid
        (every step lands exactly on ``t0 + k·dt``)."""
        ctx, clock = self.ctx, self.ctx.clock
        phys_dt = min(0.1, self.config.dt_s / 4)
        while clock.t_s < target_s - 1e-9:
            if self.finished:
                return
            t_next = (self.k + 1) * self.config.dt_s + self._t0
            h = min(phys_dt, target_s - clock.t_s, t_next - clock.t_s)
            with ctx.lock:
                ctx.vehicle.advance(h, clock.t_s + h)
                clock.t_s += h
                for sev, text in ctx.vehicle.events:
                    ctx.texts.put(text, sev)
                ctx.vehicle.events.clear()
            if clock.t_s >= t_next - 1e-9:
                clock.t_s = t_next
                self._step()

    def new_episode(self) -> None:
        """Start the next episode: its world, the start position, its announcements."""
        cfg, ctx = self.config, self.ctx
        self.episode += 1
        if self.finished:  # the last episode's end text: no step follows
            for _ in range(self.step_copies):
                self._send_texts()
            self._step_texts = []
            return
        tracks = self.source.tracks(self.episode)
        t_end = max(float(tr.t[-1]) for tr in tracks)
        self.n_steps = max(1, int(min(cfg.max_steps, math.ceil(t_end / cfg.dt_s - 1e-9))))
        world = self.world = World(tracks, cfg.dt_s, self.n_steps)
        self.k = 0
        self._t0 = ctx.clock.t_s
        self.intercepted = np.zeros(world.n_targets, dtype=bool)
        self.ep_reward = 0.0
        self.callsigns = [callsign_for(i) for i in range(world.n_targets)]
        with ctx.lock:
            if self.reset_position and self.episode > 0:
                ctx.vehicle.teleport(self.start_xy())
        self._last_xy = ctx.vehicle.heli.xy.copy()
        self._roster_texts = world.roster(self.episode).texts()  # which targets, when
        self._announce([events.EPISODE_START(episode=self.episode, n_targets=world.n_targets),
                        *self._roster_texts])
        alerts = []
        if cfg.alert_network:
            for i, tr in enumerate(world.tracks):
                alerts.append((i, tr.xy[0], (tr.xy[1] - tr.xy[0]) / (tr.t[1] - tr.t[0])))
        self._report_targets(alerts)

    def _step(self) -> None:
        """One world step: reward (§3.3.2), interceptions, reports; the episode's end."""
        self.k += 1
        w, cfg, k = self.world, self.config, self.k
        assert w is not None
        heli = self.ctx.vehicle.heli.xy.copy()
        moved = min(2, int(round(math.dist(heli, self._last_xy) / cfg.cell_m)))
        self._last_xy = heli
        r, after = cfg.reward.evaluate(heli, w.positions[k], self.intercepted, w.active[k],
                                       moved)
        self._announce([events.INTERCEPT(callsign=self.callsigns[i])
                        for i in np.flatnonzero(after & ~self.intercepted)])
        if k < ROSTER_STEPS:  # the roster again, for a ground station that lost step 0
            self._announce(self._roster_texts)
        self.intercepted = after
        self.ep_reward += float(r)
        self._report_targets()
        all_caught = bool(np.all(self.intercepted | ~w.active[k:].any(axis=0)))
        done = (k >= self.n_steps or not w.active[k:].any()
                or (cfg.reward.ends_when_all_intercepted and all_caught))
        if done:
            self.episode_rewards.append(self.ep_reward)
            self._announce([events.EPISODE_END(episode=self.episode, reward=self.ep_reward)])
            self.new_episode()

    def _announce(self, texts: list[str]) -> None:
        """Mission event texts for the next step datagram (module docstring)."""
        self._step_texts.extend(texts)

    def _report_targets(self, alerts: list[tuple[int, np.ndarray, np.ndarray]] = ()) -> None:
        """One world step's datagram: SYSTEM_TIME (the step's simulated time), ADSB_VEHICLE +
        CAMERA_TRACKING_GEO_STATUS per target in view, the step's event texts, the closing
        position (module docstring); an episode's first step starts with its ``alerts``
        (target index, position, velocity)."""
        w = self.world
        assert w is not None
        xy, act = w.positions[self.k], w.active[self.k]
        seen = self.camera.seen_mask(self.ctx.vehicle.heli.xy, xy, act)
        self.send_echoes(flush=True)  # a step's copy never comes after the next step
        with one_datagram(self.ctx.conn) as sent:
            for i, xy0, v in alerts:  # alert-network announcements precede the step
                self._send_adsb(i, xy0, v)
            self.telemetry.send("SYSTEM_TIME")
            for i in np.flatnonzero(seen):
                self._send_adsb(i, xy[i])
                self._send_tracking(xy[i])
            self._send_texts()
            self.telemetry.send("LOCAL_POSITION_NED" if self.k > 0 else "GLOBAL_POSITION_INT")
        self._step_texts = []
        if self.step_copies > 1:
            self._echoes.append([sent.data, self.step_copies - 1])
        self.ctx.stats["step_copies_queued"] += self.step_copies - 1
        self.ctx.stats["targets_reported"] += int(seen.sum())

    def send_echoes(self, flush: bool = False) -> None:
        """Send one more copy of each step datagram that still owes copies (one per pass of
        the vehicle's loop, so the copies are spread over passes), or all it owes when
        ``flush`` (before the next step: a copy never comes after it; module docstring)."""
        pending: list[list] = []
        for echo in self._echoes:
            n = echo[1] if flush else 1
            for _ in range(n):
                self.ctx.conn.write(echo[0])
            echo[1] -= n
            if echo[1] > 0:
                pending.append(echo)
        self._echoes = pending

    def _send_texts(self) -> None:
        for text in self._step_texts:
            self.ctx.mav.statustext_send(mavlink.MAV_SEVERITY_INFO, text.encode())

    def _send_adsb(self, i: int, xy: np.ndarray, v: np.ndarray | None = None) -> None:
        """Target ``i`` at ``xy``; with its velocity ``v`` an alert-network announcement."""
        o = self.ctx.origin
        lat, lon = o.to_geo(float(xy[0]), float(xy[1]))
        flags = (mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_CALLSIGN
                 | mavlink.ADSB_FLAGS_SIMULATED)
        hdg, hv = 0, 0
        if v is not None:
            flags |= mavlink.ADSB_FLAGS_VALID_VELOCITY | mavlink.ADSB_FLAGS_VALID_HEADING
            hv, hdg = encode_velocity(v)
        assert self.world is not None
        self.ctx.mav.adsb_vehicle_send(
            icao_for(self.world.track_ids[i]), int(lat * 1e7), int(lon * 1e7),
            mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC, int(o.alt_m * 1000), hdg, hv, 0,
            self.callsigns[i].encode(), mavlink.ADSB_EMITTER_TYPE_POINT_OBSTACLE, 0, flags,
            REPORT_SQUAWK if v is None else ALERT_SQUAWK)

    def _send_tracking(self, xy: np.ndarray) -> None:
        o, heli = self.ctx.origin, self.ctx.vehicle.heli
        lat, lon = o.to_geo(float(xy[0]), float(xy[1]))
        dist = math.sqrt(float(np.sum((xy - heli.xy) ** 2)) + heli.alt_m ** 2)
        nan = float("nan")
        self.ctx.mav.camera_tracking_geo_status_send(
            mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, int(lat * 1e7), int(lon * 1e7),
            float(o.alt_m), 0.0, 0.0, nan, nan, nan, nan, float(dist), nan, nan)

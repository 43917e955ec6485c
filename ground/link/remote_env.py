"""The lockstep mission interface on a real-time MAVLink helicopter.

:class:`MavlinkMissionEnv` has the interface of
:class:`firmware_sim.world.mission_env.MissionEnv` — ``reset`` / ``step`` / ``actions`` /
``actions_at`` / ``next_heli_xy`` / ``alerts`` / ``labels`` / ``reward_model`` / ``config``,
returning the same :class:`~firmware_sim.world.mission_env.Observation` — but flies a running
``firmware-sim heli`` (§3.3.1 loop in real time, sped up by the vehicle's ``--speedup``), so a
planner has ONE code path for both.

What comes from where
---------------------
* Mission definition (config, action sets, agent transition, **reward model**) — a
  :class:`MissionEnv` built from the same scenario name / seed / overrides: rewards are
  defined once (:mod:`firmware_sim.world.mission_env`).
* The *mission manifest* — which targets an episode has (their ids, hence the vehicle's
  ICAO addresses ``crc24(track_id)``), how many steps it lasts and when each target is in the
  world (``Observation.active``, which MissionEnv gives the planner too) — from the same
  scenario + seed. Target **positions** never come from it.
* Everything observed — target positions in view (ADSB_VEHICLE of a world step, converted
  with GPS_GLOBAL_ORIGIN), alert-network reports (squawk 1), the helicopter's position
  (LOCAL_POSITION_NED, see below), interceptions (STATUSTEXT ``TGTnn intercepted``), episode
  ends (STATUSTEXT, or the repeated SYSTEM_TIME of an episode boundary) — from the vehicle.

Step timing. The vehicle's world steps at simulated times ``t0_e + k·dt`` (``t0_e`` = start
of episode e, a multiple of dt). ``step(a)`` sends the move as SET_POSITION_TARGET_LOCAL_NED
(re-sent every ``resend_s`` until the next world step — a lost datagram costs nothing), waits
for the next step's SYSTEM_TIME and reports, and returns the **newest** completed step (a
slow planner skips steps; their rewards are still summed, ``info['steps']`` lists them).
The helicopter position at the step instant is the nearest LOCAL_POSITION_NED sample
propagated with its velocity to the step time (the vehicle flies straight at its speed
limit, first order, §3.2.1), never past the commanded target; at an episode's first step it
is the start cell (the vehicle teleports there, ``reset_position``).

Reward of a step: ``reward_model.evaluate(heli, targets, intercepted, active, moved)`` with
unseen targets placed out of every radius — exact for every term that depends on them
because r_int ≤ r_obs. The vehicle's own episode total (``EPISODE n end reward R``) is
reported beside it (``info['vehicle_episode_reward']``) and disagreements are counted
(``stats['reward_mismatch']``), since a lost report or a position estimate at the edge of
r_int can make them differ.

Episode boundaries and joining. ``t0_e`` is predicted from the manifest and corrected by the
vehicle's evidence: a repeated SYSTEM_TIME (exact), the first report of a target of episode
e (episodes that end early: all intercepted), or the ``EPISODE e start`` text. A ground
station started (or restarted) while an episode runs joins it at its next step; with a
:class:`~ground.link.progress.MissionProgress` the rewards and interceptions of the episode in
flight are restored. Limits (stated): steps flown while no ground station listened earn
rewards only the vehicle's total knows; in scenarios whose episodes end at the last
interception (CORRIDOR), a ground station joining mid-episode without progress aligns the
step count at the first step it sees.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from typing import Any

import numpy as np

from firmware_sim.heli.sim import icao_for
from firmware_sim.world.mission_env import Alert, MissionEnv, Observation
from firmware_sim.world.world import World
from ground.link.link import CommandError, LinkError, MavLink, StepFrame
from ground.link.progress import MissionProgress

log = logging.getLogger(__name__)
mavlink_msg_ids = {"LOCAL_POSITION_NED": 32, "GPS_GLOBAL_ORIGIN": 49}
_FAR = 1e12  # an unseen target's stand-in position: out of every radius, finite


class _Manifest:
    """Episode e's targets as the mission defines them (ids, ICAO, steps, active mask)."""

    def __init__(self, env: MissionEnv, episode: int) -> None:
        cfg = env.config
        tracks = env.source.tracks(episode)
        t_end = max(float(tr.t[-1]) for tr in tracks)
        self.n_steps = max(1, int(min(cfg.max_steps, math.ceil(t_end / cfg.dt_s - 1e-9))))
        world = World(tracks, cfg.dt_s, self.n_steps)
        self.ids = world.track_ids
        self.icao = {icao_for(t): i for i, t in enumerate(self.ids)}
        self.active = world.active
        self.active_later = np.logical_or.accumulate(world.active[::-1], axis=0)[::-1]
        # the vehicle ends an episode at n_steps or once no target is in the world any more
        gone = np.flatnonzero(~self.active_later[1:].any(axis=1))
        self.length = min(self.n_steps, int(gone[0]) + 1) if len(gone) else self.n_steps


class MavlinkMissionEnv:
    """:class:`MissionEnv` interface flying a real-time MAVLink vehicle (module docstring).

    Parameters
    ----------
    link : an open :class:`~ground.link.link.MavLink` to the vehicle
    scenario, seed, info, action_space, directions, n_targets, alerts, **overrides : exactly
        as :class:`MissionEnv` — they must match the vehicle's ``--scenario``/``--seed``
    progress : a :class:`MissionProgress` to update after every step (resume), or None
    vehicle_timeout_s : wall seconds to wait for the vehicle / a world step before
        :class:`LinkError`
    resend_s : wall period of setpoint re-sends while waiting for a step
    settle_s : a step's reports are complete once any other message from the vehicle
        followed them (normally within one LOCAL_POSITION_NED period, which is set to
        50 Hz), or, failing that, once the socket stayed empty this long after the last one
    close_link : close ``link`` in :meth:`close`
    """

    def __init__(self, link: MavLink, scenario: str | Any = "blocks", seed: int = 0, *,
                 info: str | None = None, action_space: str = "grid", directions: int = 8,
                 n_targets: int | None = None, alerts: bool | None = None,
                 progress: MissionProgress | None = None, vehicle_timeout_s: float = 20.0,
                 resend_s: float = 0.05, settle_s: float = 0.1, close_link: bool = False,
                 **overrides: Any) -> None:
        self._ref = MissionEnv(scenario, seed, info=info, action_space=action_space,
                               directions=directions, n_targets=n_targets, alerts=alerts,
                               **overrides)
        self.link = link
        self.config = self._ref.config
        self.source = self._ref.source
        self.reward_model = self._ref.reward_model
        self.seed = int(seed)
        self.action_space = action_space
        self.progress = progress
        self.vehicle_timeout_s = float(vehicle_timeout_s)
        self.resend_s, self.settle_s = float(resend_s), float(settle_s)
        self.close_link = close_link
        self.dt_ms = int(round(self.config.dt_s * 1000))
        link.step_dt_ms = self.dt_ms
        self.stats: Counter[str] = Counter()
        self.start_xy = self.config.cell_centre(self.config.cell_of(self.config.agent_start))
        self._manifests: dict[int, _Manifest] = {}
        self._t0: dict[int, int] = {0: 0}           # episode → start time (ms)
        self._t0_exact: set[int] = {0}
        self._frames_seen = 0
        self._queue: list[StepFrame] = []
        self._texts_seen = 0
        self._texts: list[Any] = []
        self._vehicle_totals: dict[int, float] = {}
        self._intercept_texts: dict[int, set[int]] = {}
        self.episode = -1
        self.k = 0
        self.joined_at = 0  # the step of the episode in flight at which reset() joined it
        self.done = True
        self.heli_xy = self.start_xy.copy()
        self.intercepted = np.zeros(0, dtype=bool)
        self._goal: np.ndarray | None = None
        self._alerts: list[Alert] = []
        self._prepared = False

    # -- the manifest and the episode clock --------------------------------------------------
    def manifest(self, episode: int) -> _Manifest:
        m = self._manifests.get(episode)
        if m is None:
            m = self._manifests[episode] = _Manifest(self._ref, episode)
        return m

    def t0_ms(self, episode: int) -> int:
        """Start time of ``episode`` (known, or predicted from the previous episodes)."""
        e = max(k for k in self._t0 if k <= episode)
        t = self._t0[e]
        while e < episode:
            t += self.manifest(e).length * self.dt_ms
            e += 1
        return t

    def _episode_of(self, t_ms: int, repeat: bool) -> tuple[int, int]:
        """(episode, step) of a world step at ``t_ms`` (a repeated time starts an episode)."""
        e = max(0, self.episode)
        while t_ms < self.t0_ms(e) and e > 0:
            e -= 1
        while True:
            t0 = self.t0_ms(e)
            t1 = self.t0_ms(e + 1)
            if t_ms < t1 or (t_ms == t1 and not repeat):
                return e, int(round((t_ms - t0) / self.dt_ms))
            e += 1

    def _set_t0(self, episode: int, t_ms: int, exact: bool) -> None:
        if episode <= 0 or episode in self._t0_exact:
            return
        if self._t0.get(episode) == t_ms:
            if exact:
                self._t0_exact.add(episode)
            return
        if t_ms <= self.t0_ms(episode - 1):
            return
        predicted = self.t0_ms(episode)
        self._t0[episode] = t_ms
        for later in [k for k in self._t0 if k > episode and k not in self._t0_exact]:
            del self._t0[later]
        if exact:
            self._t0_exact.add(episode)
        if predicted != t_ms:
            self.stats["t0_corrections"] += 1

    def _sync(self) -> list[StepFrame]:
        """Digest new frames/texts (boundary evidence); returns the queue of closed frames
        not consumed yet (consumers pop what they use)."""
        link = self.link
        out: list[tuple[StepFrame, int]] = []
        with link.lock:
            base = link.frames_total - len(link.frames)
            start = max(self._frames_seen, base)
            for idx in range(start, link.frames_total):
                f = link.frames[idx - base]
                if not f.closed and link.drained_at - f.wall < self.settle_s:
                    break  # its reports may still be arriving
                out.append((f, idx))
                self._frames_seen = idx + 1
            tbase = link.texts_total - len(link.texts)
            new_texts = [link.texts[i - tbase]
                         for i in range(max(self._texts_seen, tbase), link.texts_total)]
            self._texts_seen = link.texts_total
            frame_time = {idx: link.frames[idx - base].t_ms for idx in
                          {t.frame_index for t in new_texts} if 0 <= idx - base < len(link.frames)}
        for f, _ in out:
            if f.repeat:
                e, _k = self._episode_of(f.t_ms, repeat=False)
                if f.t_ms > self.t0_ms(e):
                    self._set_t0(e + 1, f.t_ms, exact=True)
            e, _k = self._episode_of(f.t_ms, f.repeat)
            nxt = self.manifest(e + 1)
            if any(r.icao in nxt.icao for r in f.reports + f.alerts):
                self._set_t0(e + 1, f.t_ms, exact=bool(f.alerts))
        for t in new_texts:
            ft = frame_time.get(t.frame_index)
            if t.kind == "episode_end" and t.reward is not None and t.episode is not None:
                self._vehicle_totals[t.episode] = t.reward
            elif t.kind == "episode_start" and t.episode is not None and ft is not None:
                self._set_t0(t.episode, ft, exact=False)
            elif t.kind == "intercept" and t.callsign and ft is not None:
                e, _k = self._episode_of(ft, False)
                self._intercept_texts.setdefault(e, set()).add(int(t.callsign[3:]) - 1)
        self._queue.extend(f for f, _ in out)
        return self._queue

    # -- vehicle preparation ----------------------------------------------------------------
    def _prepare(self) -> None:
        link = self.link
        if link.wait_vehicle(self.vehicle_timeout_s) is None:
            raise LinkError(f"no vehicle heartbeat on {link.url} within "
                            f"{self.vehicle_timeout_s:g} s")
        if link.state.origin is None:
            try:
                link.request_message(mavlink_msg_ids["GPS_GLOBAL_ORIGIN"])
            except CommandError as exc:
                log.warning("%s", exc)
            if link.wait_for(lambda: link.state.origin is not None, 6.0) is None:
                raise LinkError("the vehicle sent no GPS_GLOBAL_ORIGIN (needed to place "
                                "targets in the world frame)")
        try:  # the position at each world step: the faster the samples, the better
            link.set_message_interval(mavlink_msg_ids["LOCAL_POSITION_NED"], 50.0)
        except CommandError as exc:
            self.stats["rate_request_failed"] += 1
            log.warning("%s", exc)
        self._prepared = True

    def ensure_guided(self) -> None:
        """GUIDED mode (acknowledged, retried). Unanswered tries (link down) are repeated,
        once the link is back, for up to ``vehicle_timeout_s``; a refusal (e.g. DENIED to an
        unsigned ground station) raises :class:`CommandError` at once."""
        deadline = time.monotonic() + self.vehicle_timeout_s
        while self.link.state.mode != "GUIDED":
            try:
                self.link.set_mode("GUIDED")
                self.stats["mode_set"] += 1
            except CommandError as exc:
                if exc.result is not None or time.monotonic() > deadline:
                    raise
                self.stats["mode_set_retried"] += 1
                self.link.wait_for(lambda: self.link.link_up, 1.0)

    # -- MissionEnv interface -----------------------------------------------------------------
    def reset(self, episode: int | None = None) -> Observation:
        """Join episode ``episode`` (default: the next one) at the vehicle's next world step.

        Waits while the vehicle is still in an earlier episode; if it is already past
        ``episode`` (it flew on while no ground station listened) the vehicle's current
        episode is joined instead — read :attr:`episode` afterwards."""
        if not self._prepared:
            self._prepare()
        self.ensure_guided()
        want = self.episode + 1 if episode is None else int(episode)
        deadline = time.monotonic() + self.vehicle_timeout_s
        while True:
            queue = self._sync()
            # join at the newest reported step: frames queued while we were busy are stale
            best: tuple[int, int, StepFrame] | None = None
            for f in queue:
                e, k = self._episode_of(f.t_ms, f.repeat)
                if e >= want and k <= self.manifest(e).n_steps:
                    best = (e, k, f)
            if best is not None:
                e, k, f = best
                del queue[:queue.index(f) + 1]
                if e > want:
                    self.stats["episodes_missed"] += e - want
                    log.warning("vehicle is already in episode %d (wanted %d)", e, want)
                return self._begin(e, k, f)
            queue.clear()
            if time.monotonic() > deadline:
                raise LinkError(f"no world step of episode {want} from the vehicle within "
                                f"{self.vehicle_timeout_s:g} s")
            self.link.pump(0.02, lambda: self.link.frames_total > self._frames_seen)

    def _begin(self, e: int, k: int, f: StepFrame) -> Observation:
        m = self.manifest(e)
        self.episode, self.k, self.done = e, k, False
        self.joined_at = k
        self.intercepted = np.zeros(len(m.ids), dtype=bool)
        self._episode_reward = 0.0
        self._goal = None
        prog = self.progress
        if prog is not None:
            if prog.episode == e and len(prog.intercepted) == len(m.ids):
                self.intercepted = np.array(prog.intercepted, dtype=bool)
                self._episode_reward = float(sum(prog.rewards))
                self.stats["resumed"] += 1
            prog.begin(e, len(m.ids))
            prog.step = k
            prog.save()
        self.heli_xy = self.start_xy.copy() if k == 0 else self._heli_at(f.t_ms)
        self._alerts = []
        if self.config.alert_network:
            origin = self.link.state.origin
            for r in f.alerts:
                i = m.icao.get(r.icao)
                if i is not None and origin is not None:
                    v = r.v_xy if r.v_xy is not None else np.zeros(2)
                    self._alerts.append(Alert(m.ids[i], 0.0,
                                              np.array(origin.to_local(r.lat_deg, r.lon_deg)),
                                              np.asarray(v, float)))
        obs, _seen = self._observe(e, k, f)
        if k > 0:
            self.stats["joined_mid_episode"] += 1
        return obs

    @property
    def episode_reward(self) -> float:
        """The episode in flight's reward so far, including steps restored from the progress
        file (a resumed episode), in the ground's reckoning."""
        return float(getattr(self, "_episode_reward", 0.0))

    def vehicle_reward(self, episode: int) -> float | None:
        """The vehicle's own total of ``episode`` (its STATUSTEXT), if it arrived (texts
        received since the last step are digested first)."""
        self._sync()
        return self._vehicle_totals.get(episode)

    def alerts(self) -> list[Alert]:
        """Alert-network reports of this episode (§3.3.3) the vehicle announced (squawk 1),
        or [] when the scenario has none (or they were lost)."""
        return list(self._alerts)

    def labels(self) -> list[Any]:
        """True pattern labels (evaluation only, never planning) — from the manifest."""
        return list(self.source.labels(self.episode))

    def actions(self) -> list[Any]:
        return self._ref.actions_at(self.heli_xy)

    def actions_at(self, heli_xy: np.ndarray) -> list[Any]:
        return self._ref.actions_at(heli_xy)

    def next_heli_xy(self, heli_xy: np.ndarray, action: Any) -> tuple[np.ndarray, int]:
        return self._ref.next_heli_xy(heli_xy, action)

    def _score_rest_unreported(self, e: int, covered: list[int]
                               ) -> tuple[float, np.ndarray, Observation, np.ndarray]:
        """Score episode ``e``'s remaining steps as reported by nothing (their reports were
        lost or the episode ended unseen) and end the episode; returns (reward, newly
        intercepted, last observation, seen)."""
        total = 0.0
        newly = np.zeros(len(self.manifest(e).ids), dtype=bool)
        obs = seen = None
        k_end = (self.t0_ms(e + 1) - self.t0_ms(e)) // self.dt_ms
        for gap_k in range(self.k + 1, max(k_end, self.k + 1) + 1):
            r, nw, _mv, obs, seen = self._advance(e, gap_k, None)
            total += r
            newly |= nw
            covered.append(gap_k)
            self.stats["steps_without_report"] += 1
            if self.done:
                break
        if obs is None:
            obs, seen = self._observe(e, self.k, None)
        self.done = True
        return total, newly, obs, seen

    def step(self, action: Any) -> tuple[Observation, float, bool, dict[str, Any]]:
        """Fly ``action`` (a move from :meth:`actions`) until the vehicle's next world step.

        Returns (observation, reward, done, info) as :meth:`MissionEnv.step`; info adds
        ``steps`` (world steps covered), ``vehicle_episode_reward`` (at done, when the
        vehicle's text arrived) and ``truth`` = None (the vehicle does not report it)."""
        if self.episode < 0:
            raise RuntimeError("call reset() first")
        if self.done:
            raise RuntimeError("episode is over; call reset()")
        if self.action_space == "grid" and not hasattr(action, "di"):
            raise TypeError(f"grid action space needs a GridAction, got {action!r}")
        goal, _ = self._ref.next_heli_xy(self.heli_xy, action)
        self._goal = goal
        if self.link.state.mode != "GUIDED":
            try:
                self.ensure_guided()
            except CommandError as exc:
                self.stats["guided_failed"] += 1
                log.warning("%s", exc)
        alt = self.config.altitude_m
        for _ in range(2):  # idempotent: a second copy against a lost datagram
            self.link.send_position_target(float(goal[0]), float(goal[1]), alt)
        e = self.episode
        m = self.manifest(e)
        deadline = time.monotonic() + self.vehicle_timeout_s
        next_send = time.monotonic() + self.resend_s
        covered: list[int] = []
        total = 0.0
        obs: Observation | None = None
        newly = np.zeros(len(m.ids), dtype=bool)
        moved_last = 0
        seen = np.zeros(len(m.ids), dtype=bool)
        while obs is None:
            queue = self._sync()
            while queue and not self.done:
                fe, fk = self._episode_of(queue[0].t_ms, queue[0].repeat)
                if fe > e:
                    # the next episode's (left for reset()): ours ended unseen — score its
                    # remaining steps as reported by nothing
                    r, nw, obs, seen = self._score_rest_unreported(e, covered)
                    total += r
                    newly |= nw
                    break
                f = queue.pop(0)
                if fe < e or fk <= self.k:
                    continue
                # steps with no frame at all (lost SYSTEM_TIME, nothing in view) first
                for gap_k in range(self.k + 1, fk):
                    if self.done:
                        break
                    r, nw, _mv, obs, seen = self._advance(e, gap_k, None)
                    total += r
                    newly |= nw
                    covered.append(gap_k)
                    self.stats["steps_without_report"] += 1
                if self.done:
                    break
                r, nw, moved_last, obs, seen = self._advance(e, fk, f)
                total += r
                newly |= nw
                covered.append(fk)
            if obs is None:
                if self.t0_ms(e + 1) <= self.t0_ms(e) + self.k * self.dt_ms:
                    # the vehicle ended the episode at our current step
                    obs, _ = self._observe(e, self.k, None)
                    self.done = True
                    break
                why = self._ended_unreported(e)
                if why is not None:
                    # its last steps' reports were lost: score them as reported by nothing
                    self.stats[why] += 1
                    r, nw, obs, seen = self._score_rest_unreported(e, covered)
                    total += r
                    newly |= nw
                    break
                now = time.monotonic()
                if now > deadline:
                    raise LinkError(f"no world step from the vehicle within "
                                    f"{self.vehicle_timeout_s:g} s")
                if now >= next_send:
                    self.link.send_position_target(float(goal[0]), float(goal[1]), alt)
                    next_send = now + self.resend_s
                self.link.pump(min(self.resend_s, max(0.0, next_send - now)),
                               lambda: self.link.frames_total > self._frames_seen)
        if len(covered) > 1:
            self.stats["steps_skipped"] += len(covered) - 1
        info: dict[str, Any] = {"seen": seen, "newly_intercepted": newly,
                                "move_cells": moved_last, "truth": None,
                                "episode_reward": self._episode_reward, "steps": covered}
        if self.done:
            info["vehicle_episode_reward"] = self._vehicle_total(e)
            if self.progress is not None:
                self.progress.finish(self._episode_reward, info["vehicle_episode_reward"])
                self.progress.save()
        return obs, total, self.done, info

    def _ended_unreported(self, e: int) -> str | None:
        """Evidence that episode ``e`` is over although its last world steps never reached
        us: the vehicle's ``EPISODE e end`` text, or a vehicle that fell silent (for
        ``min(2 s, vehicle_timeout_s / 2)``) once its clock (LOCAL_POSITION_NED time) had
        reached the episode's last step — a vehicle told to fly N episodes stops there."""
        link = self.link
        if link.frames_total > self._frames_seen:
            return None  # reports still settling: they come first
        if e in self._vehicle_totals:
            return "ended_by_text"
        quiet_s = time.monotonic() - getattr(link, "_last_rx_any", time.monotonic())
        if quiet_s < min(2.0, self.vehicle_timeout_s / 2):
            return None
        with link.lock:
            t_last = max((smp[0] for smp in link.positions), default=None)
        if t_last is not None and t_last >= self.t0_ms(e + 1) - self.dt_ms:
            return "ended_vehicle_silent"
        return None

    def _vehicle_total(self, e: int) -> float | None:
        v = self.link.wait_for(lambda: self._sync() is not None and e in self._vehicle_totals,
                               0.3)
        if not v:
            return None
        total = self._vehicle_totals[e]
        if abs(total - self._episode_reward) > 0.5:
            self.stats["reward_mismatch"] += 1
            log.info("episode %d: ground reckons %.0f, vehicle reports %.0f", e,
                     self._episode_reward, total)
        return total

    def _advance(self, e: int, k: int, f: StepFrame | None
                 ) -> tuple[float, np.ndarray, int, Observation, np.ndarray]:
        """Score world step k of episode e (reported by frame ``f``, or not at all)."""
        m = self.manifest(e)
        prev_xy = self.heli_xy
        t = self.t0_ms(e) + k * self.dt_ms
        self.heli_xy = self._heli_at(t)
        self.k = k
        obs, seen = self._observe(e, k, f)
        kk = min(k, m.n_steps)
        act = m.active[kk]
        xy = np.array([p if p is not None else (_FAR, _FAR) for p in obs.targets],
                      dtype=float).reshape(-1, 2)
        moved = min(2, int(round(math.dist(self.heli_xy, prev_xy) / self.config.cell_m)))
        r, after = self.reward_model.evaluate(self.heli_xy, xy, self.intercepted, act, moved)
        for i in self._intercept_texts.get(e, ()):
            if 0 <= i < len(after):
                after[i] = True
        newly = after & ~self.intercepted
        self.intercepted = after
        reward = float(r)
        self._episode_reward += reward
        later = m.active_later[kk]
        self.done = bool(k >= m.n_steps or not later.any()
                         or (self.reward_model.ends_when_all_intercepted
                             and np.all(self.intercepted | ~later))
                         or t >= self.t0_ms(e + 1))
        obs = Observation(obs.step, obs.t_s, obs.heli_xy,
                          obs.targets, tuple(bool(v) for v in self.intercepted), obs.active,
                          obs.track_ids)
        if self.progress is not None:
            p = self.progress
            p.step = k
            p.rewards.append(reward)
            p.intercepted = [bool(v) for v in self.intercepted]
            if not self.done:
                p.save()
        return reward, newly, moved, obs, seen

    def _observe(self, e: int, k: int, f: StepFrame | None) -> tuple[Observation, np.ndarray]:
        m = self.manifest(e)
        n = len(m.ids)
        targets: list[np.ndarray | None] = [None] * n
        origin = self.link.state.origin
        if f is not None and origin is not None:
            for r in f.reports:
                i = m.icao.get(r.icao)
                if i is None:
                    self.stats["reports_unknown_target"] += 1
                    continue
                targets[i] = np.array(origin.to_local(r.lat_deg, r.lon_deg))
        seen = np.array([p is not None for p in targets], dtype=bool)
        kk = min(k, m.n_steps)
        return Observation(
            step=k, t_s=k * self.config.dt_s, heli_xy=self.heli_xy.copy(),
            targets=tuple(targets), intercepted=tuple(bool(v) for v in self.intercepted),
            active=tuple(bool(v) for v in m.active[kk]), track_ids=m.ids), seen

    def _heli_at(self, t_ms: int) -> np.ndarray:
        """Helicopter position at simulated time ``t_ms`` from the LOCAL_POSITION_NED samples:
        x(t) = x(t_s) + v(t_s)·(t − t_s), never beyond the commanded goal, from the latest
        sample s at or before t (samples after t may already show the next episode's
        teleport); the nearest sample when none is recent."""
        with self.link.lock:
            samples = list(self.link.positions)
        if t_ms == self.t0_ms(self.episode) and self.episode >= 0:
            return self.start_xy.copy()
        if not samples:
            return self.heli_xy.copy()
        before = [s for s in samples if t_ms - self.dt_ms <= s[0] <= t_ms]
        tb, xy, v = before[-1] if before else min(samples, key=lambda s: abs(s[0] - t_ms))
        dt = (t_ms - tb) / 1000.0
        p = xy + v * dt
        g = self._goal
        if dt > 0 and g is not None and math.dist(p, xy) > math.dist(g, xy):
            p = g.copy()
        if abs(dt) > 2 * self.config.dt_s:
            self.stats["stale_position"] += 1
        return np.asarray(p, dtype=float)

    def close(self) -> None:
        if self.close_link:
            self.link.close()


def make_remote_env(url: str, scenario: str | Any, seed: int = 0,
                    signing_key: bytes | None = None, *, state_dir: str | None = None,
                    heartbeat_timeout_s: float = 5.0, **env_kwargs: Any) -> MavlinkMissionEnv:
    """Open a :class:`MavLink` on ``url`` and wrap it in a :class:`MavlinkMissionEnv` that
    closes the link in ``close()``. ``state_dir``: keep/resume
    :class:`~ground.link.progress.MissionProgress` there (``env.progress``).
    ``env_kwargs``: the MissionEnv keywords (info, action_space, n_targets, alerts,
    overrides) and vehicle_timeout_s / resend_s / settle_s."""
    progress = None
    if state_dir is not None:
        name = scenario if isinstance(scenario, str) else getattr(scenario, "name", "custom")
        progress = MissionProgress.open(state_dir, name, seed)
    link = MavLink(url, signing_key=signing_key, heartbeat_timeout_s=heartbeat_timeout_s)
    try:
        return MavlinkMissionEnv(link, scenario, seed, progress=progress, close_link=True,
                                 **env_kwargs)
    except BaseException:
        link.close()
        raise

"""The mission-environment interface on a real-time MAVLink helicopter: episodes.

:class:`MavlinkMissionEnv` has the interface of the simulator's lockstep environment —
``reset`` / ``step`` / ``actions`` / ``actions_at`` / ``next_heli_xy`` / ``alerts`` /
``reward_model`` / ``config``, returning :class:`kestrel.mission.observations.Observation` —
but flies a running ``firmware-sim heli`` (§3.3.1 loop in real time, sped up by the vehicle's
``--speedup``), so a planner has ONE code path for both.

What comes from where
---------------------
* The mission definition (config, action sets, agent transition, **reward model**) — the
  contract both ends read by scenario name (:func:`kestrel.mission.catalog.mission_for`).
* Which targets an episode has, how many steps it may last and when each target is in the
  world — the roster the vehicle announces at the episode's start
  (:mod:`ground.link.mission_sync`). Target **positions** never come from it.
* Everything observed — target positions in view (ADSB_VEHICLE of a world step), alert-network
  reports, the helicopter's position, interceptions, episode ends — from the vehicle
  (:mod:`ground.link.mission_state`).

Step timing. ``step(a)`` sends the move as SET_POSITION_TARGET_LOCAL_NED (re-sent every
``resend_s`` until the next world step — a lost datagram costs nothing), waits for the next
step's SYSTEM_TIME and reports, and returns the **newest** completed step (a slow planner skips
steps; their rewards are still summed, ``info['steps']`` lists them). At an episode's first
step the helicopter is at the start cell (the vehicle teleports there, ``reset_position``).

Reward of a step: ``reward_model.evaluate(heli, targets, intercepted, active, moved)`` with
unseen targets placed out of every radius. The vehicle's own episode total (``EPISODE n end
reward R``) is reported beside it (``info['vehicle_episode_reward']``) and disagreements are
counted (``stats['reward_mismatch']``), since a lost report or a position estimate at the edge
of r_int can make them differ.

Joining. A ground station started (or restarted) while an episode runs joins it at its next
step; with a :class:`~ground.link.progress.MissionProgress` the rewards, interceptions, roster
and start time of the episode in flight are restored. Limits (stated): steps flown while no
ground station listened earn rewards only the vehicle's total knows; a ground station that
joins without progress and missed the roster names the targets by callsign and assumes them
in the world until the step cap.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from ground.link.commands import CommandError, LinkError
from ground.link.link import MavLink
from ground.link.mission_state import StepReader, heli_at, targets_xy
from ground.link.mission_sync import MissionSync
from ground.link.progress import MissionProgress
from ground.link.steps import StepFrame
from kestrel.mission.actions import Moves
from kestrel.mission.catalog import mission_for
from kestrel.mission.observations import Alert, Observation
from kestrel.mission.roster import EpisodeRoster

log = logging.getLogger(__name__)
mavlink_msg_ids = {"LOCAL_POSITION_NED": 32, "GPS_GLOBAL_ORIGIN": 49}


@dataclass(frozen=True)
class LinkTiming:
    """Wall-clock timing of a MAVLink mission.

    vehicle_timeout_s : seconds to wait for the vehicle / a world step before
    :class:`LinkError`; resend_s : period of setpoint re-sends while waiting for a step;
    settle_s : a step's reports are complete once any other message from the vehicle followed
    them (normally within one LOCAL_POSITION_NED period, set to 50 Hz), or, failing that,
    once the socket stayed empty this long after the last one; roster_wait_s : how long
    :meth:`MavlinkMissionEnv.reset` waits for the roster of the episode it joins."""

    vehicle_timeout_s: float = 20.0
    resend_s: float = 0.05
    settle_s: float = 0.1
    roster_wait_s: float = 0.5


class MavlinkMissionEnv:
    """The mission-environment interface flying a real-time MAVLink vehicle (module docstring).

    Parameters
    ----------
    link : an open :class:`~ground.link.link.MavLink` to the vehicle
    scenario : the vehicle's ``--scenario`` (``corridor|blocks|city|tracks:FILE``)
    seed : the vehicle's ``--seed`` (names the progress file's mission)
    info, action_space, directions, n_targets, **overrides : as the lockstep environment
    progress : a :class:`MissionProgress` to update after every step (resume), or None
    timing : :class:`LinkTiming`

    Set :attr:`close_link` to close ``link`` in :meth:`close` (:func:`make_remote_env` does).
    """

    def __init__(self, link: MavLink, scenario: str = "blocks", seed: int = 0, *,
                 info: str | None = None, action_space: str = "grid", directions: int = 8,
                 progress: MissionProgress | None = None, timing: LinkTiming = LinkTiming(),
                 **overrides: Any) -> None:
        self.link = link
        self.config = mission_for(scenario, info, overrides.pop("n_targets", None), **overrides)
        self.reward_model = self.config.reward
        self.moves = Moves(self.config, action_space, directions)
        self.seed = int(seed)
        self.action_space = action_space
        self.progress = progress
        self.timing = timing
        self.close_link = False
        self.stats: Counter[str] = Counter()
        self.clock = MissionSync(link, self.config, timing.settle_s, self.stats)
        self.reader = StepReader(link, self.clock, self.stats)
        self.dt_ms = self.clock.dt_ms
        link.step_dt_ms = self.dt_ms
        self.start_xy = self.config.start_xy
        if progress is not None:
            self._restore(progress)
        self.episode = -1
        self.k = 0
        self.joined_at = 0  # the step of the episode in flight at which reset() joined it
        self.done = True
        self.heli_xy = self.start_xy.copy()
        self.intercepted = np.zeros(0, dtype=bool)
        self._episode_reward = 0.0
        self._goal: np.ndarray | None = None
        self._alerts: list[Alert] = []
        self._prepared = False

    def _restore(self, prog: MissionProgress) -> None:
        """The roster and start time of the episode in flight, from the progress file."""
        if prog.episode is None:
            return
        if "roster" in prog.extra:
            roster = EpisodeRoster.from_dict(prog.extra["roster"])
            if roster.episode == prog.episode:
                self.clock.adopt(roster)
        t0 = prog.extra.get("episode_t0_ms")
        if t0 is not None and prog.episode > 0:
            self.clock.set_t0(prog.episode, int(t0), exact=True)

    def manifest(self, episode: int) -> EpisodeRoster:
        """Episode ``episode``'s targets as the vehicle announced them."""
        return self.clock.manifest(episode)

    # -- vehicle preparation ----------------------------------------------------------------
    def _prepare(self) -> None:
        link = self.link
        timeout = self.timing.vehicle_timeout_s
        if link.wait_vehicle(timeout) is None:
            raise LinkError(f"no vehicle heartbeat on {link.url} within {timeout:g} s")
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
        deadline = time.monotonic() + self.timing.vehicle_timeout_s
        while self.link.state.mode != "GUIDED":
            try:
                self.link.set_mode("GUIDED")
                self.stats["mode_set"] += 1
            except CommandError as exc:
                if exc.result is not None or time.monotonic() > deadline:
                    raise
                self.stats["mode_set_retried"] += 1
                self.link.wait_for(lambda: self.link.link_up, 1.0)

    # -- the mission-environment interface ------------------------------------------------------
    def reset(self, episode: int | None = None) -> Observation:
        """Join episode ``episode`` (default: the next one) at the vehicle's next world step.

        Waits while the vehicle is still in an earlier episode; if it is already past
        ``episode`` (it flew on while no ground station listened) the vehicle's current
        episode is joined instead — read :attr:`episode` afterwards."""
        if not self._prepared:
            self._prepare()
        self.ensure_guided()
        want = self.episode + 1 if episode is None else int(episode)
        deadline = time.monotonic() + self.timing.vehicle_timeout_s
        while True:
            queue = self.clock.sync()
            # join at the newest reported step: frames queued while we were busy are stale
            best: tuple[int, int, StepFrame] | None = None
            for f in queue:
                e, k = self.clock.episode_of(f.t_ms, f.repeat)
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
                                f"{self.timing.vehicle_timeout_s:g} s")
            self.link.pump(0.02, lambda: self.link.frames_total > self.clock.frames_seen)

    def _await_roster(self, e: int) -> EpisodeRoster:
        """The roster of episode ``e``, waiting up to ``roster_wait_s`` for its texts (they
        follow the episode's first world step)."""
        if not self.manifest(e).complete:
            self.link.wait_for(lambda: self.clock.sync() is not None
                               and self.manifest(e).complete, self.timing.roster_wait_s)
        m = self.manifest(e)
        if not m.complete:
            self.stats["roster_assumed"] += 1
            log.warning("episode %d: no complete roster from the vehicle; targets assumed "
                        "from the mission definition", e)
        return m

    def _begin(self, e: int, k: int, f: StepFrame) -> Observation:
        self.clock.current = e
        m = self._await_roster(e)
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
            prog.extra["roster"] = m.as_dict()
            prog.extra["episode_t0_ms"] = self.clock.t0_ms(e)
            prog.save()
        self.heli_xy = self.start_xy.copy() if k == 0 else self._heli_at(f.t_ms)
        self._alerts = self.reader.alerts(e, f) if self.config.alert_network else []
        obs, _seen = self.reader.observe(e, k, f, self.heli_xy, self.intercepted)
        if k > 0:
            self.stats["joined_mid_episode"] += 1
        return obs

    @property
    def episode_reward(self) -> float:
        """The episode in flight's reward so far, including steps restored from the progress
        file (a resumed episode), in the ground's reckoning."""
        return float(self._episode_reward)

    def vehicle_reward(self, episode: int) -> float | None:
        """The vehicle's own total of ``episode`` (its STATUSTEXT), if it arrived (texts
        received since the last step are digested first)."""
        self.clock.sync()
        return self.clock.vehicle_totals.get(episode)

    def alerts(self) -> list[Alert]:
        """Alert-network reports of this episode (§3.3.3) the vehicle announced (squawk 1),
        or [] when the scenario has none (or they were lost)."""
        return list(self._alerts)

    def actions(self) -> list[Any]:
        return self.moves.actions_at(self.heli_xy)

    def actions_at(self, heli_xy: np.ndarray) -> list[Any]:
        return self.moves.actions_at(heli_xy)

    def next_heli_xy(self, heli_xy: np.ndarray, action: Any) -> tuple[np.ndarray, int]:
        return self.moves.next_heli_xy(heli_xy, action)

    def step(self, action: Any) -> tuple[Observation, float, bool, dict[str, Any]]:
        """Fly ``action`` (a move from :meth:`actions`) until the vehicle's next world step.

        Returns (observation, reward, done, info) as the lockstep environment; info adds
        ``steps`` (world steps covered), ``vehicle_episode_reward`` (at done, when the
        vehicle's text arrived) and ``truth`` = None (the vehicle does not report it)."""
        if self.episode < 0:
            raise RuntimeError("call reset() first")
        if self.done:
            raise RuntimeError("episode is over; call reset()")
        self.moves.check(action)
        goal, _ = self.moves.next_heli_xy(self.heli_xy, action)
        self._goal = goal
        if self.link.state.mode != "GUIDED":
            try:
                self.ensure_guided()
            except CommandError as exc:
                self.stats["guided_failed"] += 1
                log.warning("%s", exc)
        for _ in range(2):  # idempotent: a second copy against a lost datagram
            self._send_goal()
        acc = _StepTotal(len(self.manifest(self.episode).ids))
        self._fly_to_next_step(acc)
        if len(acc.covered) > 1:
            self.stats["steps_skipped"] += len(acc.covered) - 1
        info: dict[str, Any] = {"seen": acc.seen, "newly_intercepted": acc.newly,
                                "move_cells": acc.moved, "truth": None,
                                "episode_reward": self._episode_reward, "steps": acc.covered}
        if self.done:
            info["vehicle_episode_reward"] = self._vehicle_total(self.episode)
            if self.progress is not None:
                self.progress.finish(self._episode_reward, info["vehicle_episode_reward"])
                self.progress.save()
        assert acc.obs is not None
        return acc.obs, acc.total, self.done, info

    def _send_goal(self) -> None:
        g = self._goal
        assert g is not None
        self.link.send_position_target(float(g[0]), float(g[1]), self.config.altitude_m)

    def _fly_to_next_step(self, acc: _StepTotal) -> None:
        """Wait for (and score) the world steps up to the newest one reported."""
        e = self.episode
        deadline = time.monotonic() + self.timing.vehicle_timeout_s
        resend = self.timing.resend_s
        next_send = time.monotonic() + resend
        while acc.obs is None:
            self._consume(e, self.clock.sync(), acc)
            if acc.obs is not None:
                return
            if self.clock.t0_ms(e + 1) <= self.clock.t0_ms(e) + self.k * self.dt_ms:
                # the vehicle ended the episode at our current step
                acc.obs, _ = self.reader.observe(e, self.k, None, self.heli_xy,
                                                 self.intercepted)
                self.done = True
                return
            why = self._ended_unreported(e)
            if why is not None:
                # its last steps' reports were lost: score them as reported by nothing
                self.stats[why] += 1
                self._score_rest_unreported(e, acc)
                return
            now = time.monotonic()
            if now > deadline:
                raise LinkError(f"no world step from the vehicle within "
                                f"{self.timing.vehicle_timeout_s:g} s")
            if now >= next_send:
                self._send_goal()
                next_send = now + resend
            self.link.pump(min(resend, max(0.0, next_send - now)),
                           lambda: self.link.frames_total > self.clock.frames_seen)

    def _consume(self, e: int, queue: list[StepFrame], acc: _StepTotal) -> None:
        """Score the queued frames of episode ``e`` (and the steps without any frame)."""
        while queue and not self.done:
            fe, fk = self.clock.episode_of(queue[0].t_ms, queue[0].repeat)
            if fe > e:
                # the next episode's (left for reset()): ours ended unseen — score its
                # remaining steps as reported by nothing
                self._score_rest_unreported(e, acc)
                return
            f = queue.pop(0)
            if fe < e or fk <= self.k:
                continue
            # steps with no frame at all (lost SYSTEM_TIME, nothing in view) first
            for gap_k in range(self.k + 1, fk):
                if self.done:
                    break
                acc.add(*self._advance(e, gap_k, None), gap_k)
                self.stats["steps_without_report"] += 1
            if self.done:
                return
            acc.add(*self._advance(e, fk, f), fk)

    def _score_rest_unreported(self, e: int, acc: _StepTotal) -> None:
        """Score episode ``e``'s remaining steps as reported by nothing (their reports were
        lost or the episode ended unseen) and end the episode."""
        k_end = (self.clock.t0_ms(e + 1) - self.clock.t0_ms(e)) // self.dt_ms
        for gap_k in range(self.k + 1, max(k_end, self.k + 1) + 1):
            acc.add(*self._advance(e, gap_k, None), gap_k)
            self.stats["steps_without_report"] += 1
            if self.done:
                break
        if acc.obs is None:
            acc.obs, acc.seen = self.reader.observe(e, self.k, None, self.heli_xy,
                                                    self.intercepted)
        self.done = True

    def _ended_unreported(self, e: int) -> str | None:
        """Evidence that episode ``e`` is over although its last world steps never reached
        us: the vehicle's ``EPISODE e end`` text, or a vehicle that fell silent (for
        ``min(2 s, vehicle_timeout_s / 2)``) once its clock (LOCAL_POSITION_NED time) had
        reached the episode's last step — a vehicle told to fly N episodes stops there."""
        link = self.link
        if link.frames_total > self.clock.frames_seen:
            return None  # reports still settling: they come first
        if e in self.clock.vehicle_totals:
            return "ended_by_text"
        if link.quiet_s < min(2.0, self.timing.vehicle_timeout_s / 2):
            return None
        with link.lock:
            t_last = max((smp[0] for smp in link.positions), default=None)
        if t_last is not None and t_last >= self.clock.t0_ms(e + 1) - self.dt_ms:
            return "ended_vehicle_silent"
        return None

    def _vehicle_total(self, e: int) -> float | None:
        totals = self.clock.vehicle_totals
        v = self.link.wait_for(lambda: self.clock.sync() is not None and e in totals, 0.3)
        if not v:
            return None
        total = totals[e]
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
        t = self.clock.t0_ms(e) + k * self.dt_ms
        self.heli_xy = self._heli_at(t)
        self.k = k
        obs, seen = self.reader.observe(e, k, f, self.heli_xy, self.intercepted)
        kk = min(k, m.n_steps)
        act = m.active[kk]
        moved = min(2, int(round(math.dist(self.heli_xy, prev_xy) / self.config.cell_m)))
        r, after = self.reward_model.evaluate(self.heli_xy, targets_xy(obs), self.intercepted,
                                              act, moved)
        for i in self.clock.intercept_texts.get(e, ()):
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
                         or t >= self.clock.t0_ms(e + 1))
        obs = Observation(obs.step, obs.t_s, obs.heli_xy, obs.targets,
                          tuple(bool(v) for v in self.intercepted), obs.active, obs.track_ids)
        if self.progress is not None:
            p = self.progress
            p.step = k
            p.rewards.append(reward)
            p.intercepted = [bool(v) for v in self.intercepted]
            if not self.done:
                p.save()
        return reward, newly, moved, obs, seen

    def _heli_at(self, t_ms: int) -> np.ndarray:
        """Helicopter position at simulated time ``t_ms`` (the start cell at an episode's
        first step; :func:`ground.link.mission_state.heli_at` otherwise)."""
        if self.episode >= 0 and t_ms == self.clock.t0_ms(self.episode):
            return self.start_xy.copy()
        xy, stale = heli_at(self.link, t_ms, self.dt_ms, self._goal, self.heli_xy)
        if stale:
            self.stats["stale_position"] += 1
        return xy

    def close(self) -> None:
        if self.close_link:
            self.link.close()


class _StepTotal:
    """What :meth:`MavlinkMissionEnv.step` accumulates over the world steps it covers."""

    def __init__(self, n: int) -> None:
        self.total = 0.0
        self.newly = np.zeros(n, dtype=bool)
        self.seen = np.zeros(n, dtype=bool)
        self.moved = 0
        self.covered: list[int] = []
        self.obs: Observation | None = None

    def add(self, reward: float, newly: np.ndarray, moved: int, obs: Observation,
            seen: np.ndarray, k: int) -> None:
        self.total += reward
        if len(newly) == len(self.newly):
            self.newly |= newly
        self.moved, self.obs, self.seen = moved, obs, seen
        self.covered.append(k)


def make_remote_env(url: str, scenario: str, seed: int = 0,
                    signing_key: bytes | None = None, *, state_dir: str | None = None,
                    heartbeat_timeout_s: float = 5.0, allow_non_loopback: bool = False,
                    **env_kwargs: Any) -> MavlinkMissionEnv:
    """Open a :class:`MavLink` on ``url`` and wrap it in a :class:`MavlinkMissionEnv` that
    closes the link in ``close()``. ``state_dir``: keep/resume
    :class:`~ground.link.progress.MissionProgress` there (``env.progress``).
    ``allow_non_loopback``: accept a ``url`` off the loopback interface (``MavLink``).
    ``env_kwargs``: the :class:`MavlinkMissionEnv` keywords (info, action_space, n_targets,
    timing, overrides)."""
    progress = None
    if state_dir is not None:
        progress = MissionProgress.open(state_dir, scenario, seed)
    link = MavLink(url, signing_key=signing_key, heartbeat_timeout_s=heartbeat_timeout_s,
                   allow_non_loopback=allow_non_loopback)
    try:
        env = MavlinkMissionEnv(link, scenario, seed, progress=progress, **env_kwargs)
    except BaseException:
        link.close()
        raise
    env.close_link = True
    return env

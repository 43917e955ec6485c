"""Flying missions over MAVLink: the lockstep transport interface on a real-time vehicle.

:class:`MavlinkTransport` offers ``config``, ``reset``, ``alerts``, ``actions``, ``step`` like
:class:`~firmware_sim.world.mission_env.MissionEnv`, so :func:`ground.missions.runner.
fly_episode` — the same planner code path — flies a running ``firmware-sim heli``.

What the vehicle tells us (``firmware_sim.heli.sim``): every world step starts with
SYSTEM_TIME (the step's simulated time) followed by one ADSB_VEHICLE (+
CAMERA_TRACKING_GEO_STATUS) per target in view; episode boundaries and interceptions are
STATUSTEXT (``EPISODE n start (k targets)``, ``EPISODE n end reward R``, ``TGTnn
intercepted``); with a ground alert network, every target is announced at episode start as
ADSB_VEHICLE with ``squawk`` 1 and its velocity. Each step we send the chosen move as a
SET_POSITION_TARGET_LOCAL_NED (re-sent until the next step, so a lost datagram costs
nothing) after making sure the vehicle is in GUIDED (acked command, retried).

An episode boundary is recognised by any of: the end/start STATUSTEXT, a repeated
SYSTEM_TIME (the new episode's first step has the old one's last time), or alert reports —
so one lost datagram does not merge episodes. The episode reward is the vehicle's own (end
STATUSTEXT); if that text was lost the ground's reckoning with the same reward model is used
(exact for targets in view, counted in ``stats['reward_estimated']``).

Resuming: a ground station started while an episode runs joins it at the next step (beliefs
from what is in view, a broad prior otherwise); with ``state_path`` the completed episodes'
rewards are kept in a JSON file (written atomically) so a restarted ``ground mission``
continues the mission instead of starting over.
"""

from __future__ import annotations

import json
import logging
import math
import re
import time
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ground.link.link import CommandError, LinkError, MavLink

log = logging.getLogger(__name__)
START_RX = re.compile(r"EPISODE (\d+) start \((\d+) targets\)")
END_RX = re.compile(r"EPISODE (\d+) end reward (-?\d+(?:\.\d+)?)")
INTERCEPT_RX = re.compile(r"(TGT\d+) intercepted")


def _vel(rep: Any) -> np.ndarray:
    return np.zeros(2) if rep.v_xy is None else np.asarray(rep.v_xy, float)


@dataclass
class _Step:
    t_s: float
    seen: dict[str, np.ndarray]
    alerts: dict[str, tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class _Obs:
    step: int
    t_s: float
    heli_xy: np.ndarray
    targets: tuple
    intercepted: tuple
    active: tuple
    track_ids: tuple


class MavlinkTransport:
    """Transport over a :class:`MavLink` (module docstring).

    Parameters
    ----------
    link : an open :class:`MavLink`; config : the scenario's ``MissionConfig`` (geometry and
    rewards only); step_timeout_s : wall seconds to wait for a world step before the link is
    considered lost (it is then reopened and the wait continues, up to ``max_wait_s``).
    """

    def __init__(self, link: MavLink, config: Any, *, step_timeout_s: float = 10.0,
                 max_wait_s: float = 60.0) -> None:
        self.link = link
        self.config = config
        self.step_timeout_s = step_timeout_s
        self.max_wait_s = max_wait_s
        self.stats: Counter[str] = Counter()
        # filled by the link's receive thread (deque: thread-safe appends / pops)
        self._events: deque[tuple[str, Any]] = deque()
        link.on_message = self._on_message
        self.k = 0
        self.t_step = -1.0
        self.heli_xy = np.zeros(2)
        self.ids: list[str] = []
        self.intercepted: set[str] = set()
        self.vehicle_episode: int | None = None
        self._pending: _Step | None = None
        self._alerts: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._ep_reward_est = 0.0
        self._last_end: tuple[int, float] | None = None
        from firmware_sim.world.mission_env import grid_actions

        self._moves = grid_actions(8)

    # -- message intake -----------------------------------------------------------------------
    def _on_message(self, m: Any) -> None:
        t = m.get_type()
        if t == "SYSTEM_TIME":
            self._events.append(("time", m.time_boot_ms / 1000.0))
        elif t == "ADSB_VEHICLE":
            rep = self.link.state.targets.get(
                (m.callsign.decode() if isinstance(m.callsign, bytes) else str(m.callsign))
                .strip("\x00 "))
            if rep is not None and rep.xy is not None:
                self._events.append(("alert" if rep.alert else "target", rep))
        elif t == "STATUSTEXT":
            txt = m.text.decode() if isinstance(m.text, bytes) else str(m.text)
            self._events.append(("text", txt.strip("\x00 ")))

    def _ensure_guided(self) -> None:
        if self.link.state.mode != "GUIDED":
            try:
                self.link.set_mode("GUIDED", retries=3, timeout_s=0.5)
                self.stats["mode_set"] += 1
            except CommandError as exc:
                self.stats["mode_failures"] += 1
                log.warning("could not set GUIDED: %s", exc)

    def _next_step(self) -> tuple[_Step, bool]:
        """Wait for the next world step; returns (step, episode_ended_before_it)."""
        t_start = time.monotonic()
        ended = False
        cur: _Step | None = None
        while True:
            got = self.link.pump(0.5, lambda: bool(self._events))
            if not got:
                waited = time.monotonic() - t_start
                if waited > self.max_wait_s:
                    raise LinkError(f"no world step from the vehicle for {waited:.0f} s")
                if waited > self.step_timeout_s:
                    self.stats["step_timeouts"] += 1
                self._resend()
                continue
            while self._events:
                kind, val = self._events.popleft()
                if kind == "text":
                    self._on_text(val)
                    if START_RX.search(val) or END_RX.search(val):
                        ended = ended or cur is None
                elif kind == "alert":
                    self._alerts[val.callsign] = (np.array(val.xy), _vel(val))
                    ended = ended or cur is None
                elif kind == "time":
                    if cur is not None:  # a second marker: cur's step is complete
                        self._events.appendleft((kind, val))
                        return cur, ended
                    if val <= self.t_step + 1e-6:
                        ended = True  # repeated time: a new episode's first step
                    cur = _Step(val, {}, {})
                elif kind == "target" and cur is not None:
                    cur.seen[val.callsign] = np.array(val.xy, float)
            if cur is not None:
                # the step's reports follow its marker back-to-back; let them (and any
                # boundary texts / a repeated marker) arrive
                self.link.pump(0.03)
                while self._events and self._events[0][0] != "time":
                    kind, val = self._events.popleft()
                    if kind == "target":
                        cur.seen[val.callsign] = np.array(val.xy, float)
                    elif kind == "text":
                        self._on_text(val)
                    elif kind == "alert":
                        self._alerts[val.callsign] = (np.array(val.xy),
                                                      _vel(val))
                return cur, ended

    def _on_text(self, txt: str) -> None:
        if (m := INTERCEPT_RX.search(txt)):
            self.intercepted.add(m.group(1))
        elif (m := END_RX.search(txt)):
            self._last_end = (int(m.group(1)), float(m.group(2)))
        elif (m := START_RX.search(txt)):
            self.vehicle_episode = int(m.group(1))
            self._n_targets = int(m.group(2))

    def _episode_boundary_after(self) -> bool:
        """After a step, peek for the signs that the episode just ended."""
        for kind, val in self._events:
            if kind == "time" and val <= self.t_step + 1e-6:
                return True
            if kind == "alert":
                return True
            if kind == "text" and (START_RX.search(val) or END_RX.search(val)):
                return True
        return self._last_end is not None

    # -- transport interface --------------------------------------------------------------------
    def _obs(self, st: _Step) -> _Obs:
        if self.link.state.local_xy is not None:
            self.heli_xy = np.array(self.link.state.local_xy, float)
        for cs in st.seen:
            if cs not in self.ids:
                self.ids.append(cs)
        return _Obs(self.k, st.t_s - self.t0, self.heli_xy.copy(),
                    tuple(st.seen.get(i) for i in self.ids),
                    tuple(i in self.intercepted for i in self.ids),
                    tuple(True for _ in self.ids), tuple(self.ids))

    def reset(self, episode: int | None = None) -> _Obs:
        """Start (or join) the vehicle's current/next episode at its next step."""
        self._ensure_guided()
        if self._pending is not None:
            st = self._pending
            self._pending = None
        else:
            st, _ = self._next_step()
        n = getattr(self, "_n_targets", self.config.n_targets)
        self.ids = [f"TGT{i + 1:02d}" for i in range(n)]
        self.intercepted = set()
        self.k = 0
        self.t0 = st.t_s
        self.t_step = st.t_s
        self._ep_reward_est = 0.0
        self._last_end = None
        self._episode_alerts = dict(self._alerts)
        self._alerts = {}
        return self._obs(st)

    def alerts(self) -> list[Any]:
        from firmware_sim.world.mission_env import Alert

        return [Alert(cs, 0.0, xy, v) for cs, (xy, v) in self._episode_alerts.items()]

    def actions(self) -> list[Any]:
        nx, ny = self.config.grid_shape
        i, j = self.config.cell_of(self.heli_xy)
        return [a for a in self._moves if 0 <= i + a.di < nx and 0 <= j + a.dj < ny]

    def _resend(self) -> None:
        if getattr(self, "_goal", None) is not None:
            self._ensure_guided()
            self.link.goto_local(*self._goal, alt_m=self.config.altitude_m)

    def step(self, action: Any) -> tuple[_Obs, float, bool, dict[str, Any]]:
        cfg = self.config
        i, j = cfg.cell_of(self.heli_xy)
        nx, ny = cfg.grid_shape
        ci = min(max(i + action.di, 0), nx - 1)
        cj = min(max(j + action.dj, 0), ny - 1)
        goal = cfg.cell_centre((ci, cj))
        self._goal = (float(goal[0]), float(goal[1]))
        self._ensure_guided()
        for _ in range(2):  # cheap redundancy against a lost datagram (idempotent)
            self.link.goto_local(*self._goal, alt_m=cfg.altitude_m)
        heli_before = self.heli_xy.copy()
        st, ended_before = self._next_step()
        if ended_before:  # the episode ended without our noticing the last step
            self._pending = st
            self.stats["episode_end_early"] += 1
            return self._finish(heli_before)
        self.k += 1
        self.t_step = st.t_s
        obs = self._obs(st)
        reward = self._reckon(obs, heli_before)
        if self._episode_boundary_after():
            obs2, total, _, info = self._finish(heli_before)
            return obs, reward, True, info
        return obs, reward, False, {"truth": None}

    def _reckon(self, obs: _Obs, heli_before: np.ndarray) -> float:
        """The step's reward by the world's reward model on what we saw (targets out of view
        are placed out of every radius: exact for every term that depends on them)."""
        far = np.array([1e12, 1e12])
        xy = np.array([p if p is not None else far for p in obs.targets]).reshape(-1, 2)
        moved = min(2, int(round(math.dist(obs.heli_xy, heli_before) / self.config.cell_m)))
        prev = np.array([i in self._prev_inter for i in self.ids]) if hasattr(
            self, "_prev_inter") else np.zeros(len(self.ids), bool)
        r, after = self.config.reward.evaluate(obs.heli_xy, xy, prev,
                                               np.ones(len(self.ids), bool), moved)
        self._prev_inter = {i for i, f in zip(self.ids, after, strict=True) if f} | \
            self.intercepted
        self._ep_reward_est += float(r)
        return float(r)

    def _finish(self, heli_before: np.ndarray) -> tuple[_Obs, float, bool, dict[str, Any]]:
        # give the end text a moment to arrive
        self.link.pump(0.05)
        while self._events and self._events[0][0] == "text":
            self._on_text(self._events.popleft()[1])
        if self._last_end is not None:
            total = self._last_end[1]
        else:
            total = self._ep_reward_est
            self.stats["reward_estimated"] += 1
        if hasattr(self, "_prev_inter"):
            del self._prev_inter
        self.episode_total = total
        obs = _Obs(self.k, self.t_step - self.t0, self.heli_xy.copy(),
                   tuple(None for _ in self.ids), tuple(i in self.intercepted for i in self.ids),
                   tuple(True for _ in self.ids), tuple(self.ids))
        return obs, 0.0, True, {"truth": None, "episode_total": total}


def _load_state(path: Path | None) -> dict[str, Any]:
    if path is None or not path.is_file():
        return {"runs": [[]]}
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        log.warning("%s: unreadable mission state; starting over", path)
        return {"runs": [[]]}


def run_mavlink(settings: Any, url: str, *, key_file: Path | None = None,
                timeout_s: float = 20.0, make_recorder: Any = None, quiet: bool = False,
                state_path: Path | None = None, link_timeout_s: float = 5.0) -> list[list[Any]]:
    """Fly ``settings.episodes`` episodes (one run) on a running vehicle at ``url``."""
    from firmware_sim.world.mission_env import load_mission
    from ground.missions.results import write_json_atomic
    from ground.missions.runner import EpisodeResult, fly_episode
    from ground.planner.policies import geometry_from_config, make_planner
    from onboard.cli_support import InputError

    key = None
    if key_file is not None:
        from ground.link.signing import read_key

        key = read_key(key_file)
    info = settings.env_kwargs.get("info")
    config, _ = load_mission(settings.scenario, settings.seed, info)
    try:
        link = MavLink(url, signing_key=key, link_timeout_s=link_timeout_s)
    except LinkError as exc:
        raise InputError(str(exc)) from None
    try:
        if link.wait_vehicle(timeout_s) is None:
            raise InputError(f"no vehicle heard on {url} within {timeout_s:g} s")
        transport = MavlinkTransport(link, config)
        planner = make_planner(settings.planner, geometry_from_config(config),
                               depth=settings.depth, budget_ms=settings.budget_ms,
                               max_branches=settings.max_branches, seed=settings.seed)
        state = _load_state(state_path)
        done: list[float] = list(state["runs"][0])
        results: list[EpisodeResult] = [EpisodeResult(e, float(r)) for e, r in enumerate(done)]
        e = len(done)
        while e < settings.episodes:
            if make_recorder is None:
                res = fly_episode(transport, planner, e)
            else:
                with make_recorder(0, e, transport) as on_step:
                    res = fly_episode(transport, planner, e, on_step)
            res.total = float(getattr(transport, "episode_total", res.total))
            results.append(res)
            done.append(res.total)
            if state_path is not None:
                write_json_atomic(state_path, {"runs": [done], "stats": dict(transport.stats)})
            if not quiet:
                print(f"episode {e}: reward {res.total:g} ({res.steps} steps)", flush=True)
            e += 1
        return [results]
    finally:
        link.close()

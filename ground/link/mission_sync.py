"""The episode clock of a MAVLink mission: which episode and step each world step the vehicle
reports belongs to, and what the vehicle announced about its episodes.

The vehicle's world steps at simulated times ``t0_e + k·dt`` (``t0_e`` = start of episode e,
a multiple of dt). :class:`MissionSync` digests the link's world-step frames and STATUSTEXTs:

* the episode's *roster* (:mod:`kestrel.mission.roster`) — which targets the episode has (ids,
  hence ICAO addresses, :func:`kestrel.mavlink.targets.icao_for`), how many steps it may last
  and when each target is in the world. A roster not heard (lost texts, a ground station that
  joined late) is completed from the mission definition;
* ``t0_e`` — predicted from the previous episode's roster and corrected by the vehicle's
  evidence: a repeated SYSTEM_TIME (exact: the vehicle ends an episode and starts the next
  at the same instant), the first report of a target of episode e, or the ``EPISODE e start``
  and roster texts;
* the vehicle's own episode totals (``EPISODE e end reward R``) and interceptions
  (``TGTnn intercepted``).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from ground.link.link import MavLink
from ground.link.steps import StepFrame
from kestrel.mavlink.targets import icao_for, target_index
from kestrel.mission.definition import MissionConfig
from kestrel.mission.roster import EpisodeRoster, RosterCollector


class MissionSync:
    """Frames and texts of ``link`` turned into episodes (module docstring).

    settle_s : a step's reports are complete once any other message from the vehicle
    followed them, or once the socket stayed empty this long after the last one."""

    def __init__(self, link: MavLink, config: MissionConfig, settle_s: float,
                 stats: Counter[str]) -> None:
        self.link = link
        self.config = config
        self.settle_s = float(settle_s)
        self.stats = stats
        self.dt_ms = int(round(config.dt_s * 1000))
        self.rosters = RosterCollector()
        self._manifests: dict[int, EpisodeRoster] = {}
        self._icao: dict[int, dict[int, int]] = {}
        self.t0: dict[int, int] = {0: 0}            # episode → start time (ms)
        self.t0_exact: set[int] = {0}
        self.frames_seen = 0
        self.queue: list[StepFrame] = []
        self._texts_seen = 0
        self.vehicle_totals: dict[int, float] = {}
        self.intercept_texts: dict[int, set[int]] = {}
        self.current = 0  # the episode flown now (where frame attribution starts)

    # -- rosters ----------------------------------------------------------------------------
    def manifest(self, episode: int) -> EpisodeRoster:
        """Episode ``episode``'s roster (what was heard, completed from the definition)."""
        m = self._manifests.get(episode)
        if m is None:
            m = self.rosters.roster(episode, self.config.n_targets, self.config.max_steps)
            if m.complete:
                self._manifests[episode] = m
        return m

    def adopt(self, roster: EpisodeRoster) -> None:
        """Use ``roster`` for its episode (one restored from the progress file)."""
        if roster.episode not in self._manifests:
            self._manifests[roster.episode] = roster

    def target_of(self, episode: int, report: Any) -> int | None:
        """Index of the target of ``episode`` a report is about: by ICAO address once the
        roster names the targets, by callsign while it does not; None if it is not one."""
        m = self.manifest(episode)
        if m.complete:
            icao = self._icao.get(episode)
            if icao is None:
                icao = self._icao[episode] = {icao_for(t): i for i, t in enumerate(m.ids)}
            return icao.get(report.icao)
        try:
            i = target_index(report.callsign)
        except ValueError:
            return None
        return i if 0 <= i < len(m.ids) else None

    # -- the episode clock --------------------------------------------------------------------
    def t0_ms(self, episode: int) -> int:
        """Start time of ``episode`` (known, or predicted from the previous episodes)."""
        e = max(k for k in self.t0 if k <= episode)
        t = self.t0[e]
        while e < episode:
            t += self.manifest(e).length * self.dt_ms
            e += 1
        return t

    def episode_of(self, t_ms: int, repeat: bool) -> tuple[int, int]:
        """(episode, step) of a world step at ``t_ms`` (a repeated time starts an episode)."""
        e = max(0, self.current)
        # a time equal to t0_e without the repeat is episode e−1's last step
        while e > 0 and (t_ms < self.t0_ms(e) or (t_ms == self.t0_ms(e) and not repeat)):
            e -= 1
        while True:
            t0 = self.t0_ms(e)
            t1 = self.t0_ms(e + 1)
            if t_ms < t1 or (t_ms == t1 and not repeat):
                return e, int(round((t_ms - t0) / self.dt_ms))
            e += 1

    def set_t0(self, episode: int, t_ms: int, exact: bool) -> None:
        """Evidence that ``episode`` started at ``t_ms`` (later predictions are dropped)."""
        if episode <= 0 or episode in self.t0_exact:
            return
        if self.t0.get(episode) == t_ms:
            if exact:
                self.t0_exact.add(episode)
            return
        if any(t >= t_ms for k, t in self.t0.items() if k < episode):
            return
        predicted = self.t0_ms(episode)
        self.t0[episode] = t_ms
        for later in [k for k in self.t0 if k > episode and k not in self.t0_exact]:
            del self.t0[later]
        if exact:
            self.t0_exact.add(episode)
        if predicted != t_ms:
            self.stats["t0_corrections"] += 1

    # -- digesting the link --------------------------------------------------------------------
    def _take(self) -> tuple[list[StepFrame], list[Any], dict[int, int]]:
        """New closed frames, new texts and the times of the frames the texts arrived at."""
        link = self.link
        out: list[StepFrame] = []
        with link.lock:
            base = link.frames_total - len(link.frames)
            for idx in range(max(self.frames_seen, base), link.frames_total):
                f = link.frames[idx - base]
                if not f.closed and link.drained_at - f.wall < self.settle_s:
                    break  # its reports may still be arriving
                out.append(f)
                self.frames_seen = idx + 1
            tbase = link.texts_total - len(link.texts)
            texts = [link.texts[i - tbase]
                     for i in range(max(self._texts_seen, tbase), link.texts_total)]
            self._texts_seen = link.texts_total
            frame_time = {idx: link.frames[idx - base].t_ms for idx in
                          {t.frame_index for t in texts} if 0 <= idx - base < len(link.frames)}
        return out, texts, frame_time

    def sync(self) -> list[StepFrame]:
        """Digest new frames/texts (boundary evidence); returns the queue of closed frames
        not consumed yet (consumers pop what they use)."""
        frames, texts, frame_time = self._take()
        for t in texts:  # rosters first: they name the targets the frames report
            ft = frame_time.get(t.frame_index)
            e = self.rosters.feed(t.text)
            if e is not None:
                self._manifests.pop(e, None)
                self._icao.pop(e, None)
                if ft is not None:
                    self.set_t0(e, ft, exact=False)
        for f in frames:
            if f.repeat:
                e, _k = self.episode_of(f.t_ms, repeat=False)
                if f.t_ms > self.t0_ms(e):
                    self.set_t0(e + 1, f.t_ms, exact=True)
            e, _k = self.episode_of(f.t_ms, f.repeat)
            if self.manifest(e + 1).complete and any(
                    self.target_of(e + 1, r) is not None for r in f.reports + f.alerts):
                self.set_t0(e + 1, f.t_ms, exact=bool(f.alerts))
        for t in texts:
            self._text_event(t, frame_time.get(t.frame_index))
        self.queue.extend(frames)
        return self.queue

    def _text_event(self, t: Any, ft: int | None) -> None:
        if t.kind == "episode_end" and t.reward is not None and t.episode is not None:
            self.vehicle_totals[t.episode] = t.reward
        elif t.kind == "episode_start" and t.episode is not None and ft is not None:
            self.set_t0(t.episode, ft, exact=False)
        elif t.kind == "intercept" and t.callsign and ft is not None:
            e, _k = self.episode_of(ft, False)
            try:
                self.intercept_texts.setdefault(e, set()).add(target_index(t.callsign))
            except ValueError:
                self.stats["bad_intercept_text"] += 1

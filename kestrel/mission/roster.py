"""Which targets an episode has and when each is in the world, as the vehicle announces it.

The ground station does not simulate the targets, so the vehicle tells it, at each episode's
start, one STATUSTEXT header and one STATUSTEXT per target (each at most 50 characters):

``ROSTER <episode> <n> targets <n_steps> steps`` — the episode's targets and its step cap;
``ROSTER <episode> #<i> <first> <last> <track_id>`` — target ``i`` (callsign ``TGT<i+1>``)
is in the world from step ``first`` to step ``last`` (−1 −1: never); a track id too long
for the text is cut.

The positions are never announced (the camera of §3.3.1 reports them when in view). A
ground station that missed part of a roster completes it from the mission definition
(:meth:`EpisodeRoster.assumed`): missing targets are named by their callsign and assumed
in the world until the step cap.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from kestrel.mavlink.events import MAX_TEXT as TEXT_LIMIT
from kestrel.mavlink.events import ROSTER_ENTRY, ROSTER_HEADER
from kestrel.mavlink.targets import callsign_for


@dataclass(frozen=True)
class EpisodeRoster:
    """Episode ``episode``'s targets: ids and first/last step in the world (module docstring).

    ``n_steps`` is the episode's step cap; the vehicle ends the episode there or once no
    target is in the world any more (:attr:`length`)."""

    episode: int
    n_steps: int
    track_ids: tuple[str, ...]
    first_step: tuple[int, ...]
    last_step: tuple[int, ...]
    complete: bool = field(default=True, compare=False)

    @classmethod
    def from_active(cls, episode: int, track_ids: Sequence[str],
                    active: np.ndarray) -> EpisodeRoster:
        """The roster of an episode whose targets are in the world at ``active`` (steps
        0..n_steps, n) — the simulator's side."""
        act = np.asarray(active, dtype=bool)
        first, last = [], []
        for i in range(act.shape[1]):
            on = np.flatnonzero(act[:, i])
            first.append(int(on[0]) if len(on) else -1)
            last.append(int(on[-1]) if len(on) else -1)
        return cls(int(episode), act.shape[0] - 1, tuple(track_ids), tuple(first), tuple(last))

    @classmethod
    def assumed(cls, episode: int, n_targets: int, n_steps: int) -> EpisodeRoster:
        """What a ground station that heard no roster assumes: ``n_targets`` targets named
        by callsign, all in the world for ``n_steps`` steps."""
        return cls(int(episode), int(n_steps), tuple(callsign_for(i) for i in range(n_targets)),
                   (0,) * n_targets, (int(n_steps),) * n_targets, complete=False)

    @property
    def ids(self) -> tuple[str, ...]:
        return self.track_ids

    @cached_property
    def active(self) -> np.ndarray:
        """(n_steps + 1, n) bool: target i in the world at step k."""
        k = np.arange(self.n_steps + 1)[:, None]
        first = np.asarray(self.first_step, dtype=int)[None, :]
        last = np.asarray(self.last_step, dtype=int)[None, :]
        return (k >= first) & (k <= last) & (first >= 0)

    @cached_property
    def active_later(self) -> np.ndarray:
        """(n_steps + 1, n) bool: target i in the world at some step >= k."""
        return np.logical_or.accumulate(self.active[::-1], axis=0)[::-1]

    @cached_property
    def length(self) -> int:
        """Steps the vehicle flies: the cap, or the step after which no target remains."""
        gone = np.flatnonzero(~self.active_later[1:].any(axis=1))
        return min(self.n_steps, int(gone[0]) + 1) if len(gone) else self.n_steps

    def texts(self) -> list[str]:
        """The STATUSTEXTs that announce this roster (header first)."""
        e = self.episode
        out = [ROSTER_HEADER(episode=e, n_targets=len(self.track_ids), n_steps=self.n_steps)]
        for i, (tid, a, b) in enumerate(zip(self.track_ids, self.first_step, self.last_step,
                                            strict=True)):
            head = ROSTER_ENTRY(episode=e, index=i, first=a, last=b, track_id="")
            out.append(head + tid[:TEXT_LIMIT - len(head)])
        return out

    def as_dict(self) -> dict:
        """JSON-serialisable form (the ground's progress file keeps it)."""
        return {"episode": self.episode, "n_steps": self.n_steps,
                "track_ids": list(self.track_ids), "first_step": list(self.first_step),
                "last_step": list(self.last_step), "complete": self.complete}

    @classmethod
    def from_dict(cls, d: dict) -> EpisodeRoster:
        return cls(int(d["episode"]), int(d["n_steps"]), tuple(d["track_ids"]),
                   tuple(int(v) for v in d["first_step"]),
                   tuple(int(v) for v in d["last_step"]), bool(d.get("complete", True)))


class RosterCollector:
    """Assembles rosters from STATUSTEXTs as they arrive (any order; lost texts are
    completed from the mission definition by :meth:`roster`)."""

    def __init__(self) -> None:
        self._headers: dict[int, tuple[int, int]] = {}
        self._entries: dict[int, dict[int, tuple[int, int, str]]] = {}

    def feed(self, text: str) -> int | None:
        """Digest one STATUSTEXT; the episode it belongs to when it is a roster text."""
        f = ROSTER_HEADER.parse(text)
        if f is not None:
            self._headers[f["episode"]] = (f["n_targets"], f["n_steps"])
            return f["episode"]
        f = ROSTER_ENTRY.parse(text)
        if f is not None:
            self._entries.setdefault(f["episode"], {})[f["index"]] = (
                f["first"], f["last"], f["track_id"])
            return f["episode"]
        return None

    def heard(self, episode: int) -> bool:
        """Whether any part of ``episode``'s roster arrived."""
        return episode in self._headers or episode in self._entries

    def roster(self, episode: int, n_targets: int, max_steps: int) -> EpisodeRoster:
        """Episode ``episode``'s roster; parts not heard come from the mission definition
        (``n_targets`` targets, ``max_steps`` steps; see :meth:`EpisodeRoster.assumed`)."""
        n, n_steps = self._headers.get(episode, (None, max_steps))
        entries = self._entries.get(episode, {})
        if n is None:
            n = max([n_targets - 1, *entries]) + 1
        base = EpisodeRoster.assumed(episode, n, n_steps)
        ids, first, last = list(base.track_ids), list(base.first_step), list(base.last_step)
        for i, (a, b, tid) in entries.items():
            if i < n:
                ids[i], first[i], last[i] = tid, a, b
        complete = episode in self._headers and len(entries) >= n
        return EpisodeRoster(episode, n_steps, tuple(ids), tuple(first), tuple(last),
                             complete=complete)

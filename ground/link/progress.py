"""Mission progress that survives a ground-station restart (versioned JSON, written atomically).

A killed ``ground mission --mavlink … --state DIR`` restarted with the same ``DIR`` reads
``DIR/mission_state.json`` and continues: completed episodes keep their rewards, the episode
in flight is re-joined with the rewards and interceptions it had so far, and the learned
motion model is reloaded from ``model_path`` (the runner writes it after each episode;
``extra['model_n_learned']`` / ``extra['model_episodes']`` say how much it had learned).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError

FORMAT = "kestrel-mission-progress"
VERSION = 1
FILENAME = "mission_state.json"


def _num(x: Any) -> bool:
    return type(x) in (int, float)


_FIELD_CHECKS: dict[str, tuple[str, Any]] = {
    "scenario": ("a string", lambda v: isinstance(v, str)),
    "seed": ("an integer", lambda v: type(v) is int),
    "totals": ("a list of numbers", lambda v: isinstance(v, list) and all(map(_num, v))),
    "vehicle_totals": ("an object of numbers by episode", lambda v: isinstance(v, dict)
                       and all(isinstance(k, str) and _num(x) for k, x in v.items())),
    "episode": ("null or an integer >= 0", lambda v: v is None or (type(v) is int and v >= 0)),
    "step": ("an integer >= 0", lambda v: type(v) is int and v >= 0),
    "rewards": ("a list of numbers", lambda v: isinstance(v, list) and all(map(_num, v))),
    "intercepted": ("a list of true/false", lambda v: isinstance(v, list)
                    and all(isinstance(x, bool) for x in v)),
    "model_path": ("null or a bare file name", lambda v: v is None or is_bare_name(v)),
    "extra": ("an object", lambda v: isinstance(v, dict)),
}


def is_bare_name(name: Any) -> bool:
    """A file name with no folder part (so joined to the state folder it stays inside)."""
    return (isinstance(name, str) and name not in ("", ".", "..") and "/" not in name
            and "\\" not in name and "\0" not in name)


def check_progress_fields(raw: dict[str, Any]) -> None:
    """ValueError naming the first field of a progress file with the wrong type (unknown
    fields are refused too)."""
    for key in ("scenario", "seed"):
        if key not in raw:
            raise ValueError(f"lacks {key!r}")
    for key, value in raw.items():
        if key not in _FIELD_CHECKS:
            raise ValueError(f"unknown field {key!r}")
        what, ok = _FIELD_CHECKS[key]
        if not ok(value):
            raise ValueError(f"{key} must be {what}, got {value!r:.60}")


@dataclass
class MissionProgress:
    """Progress of one mission run.

    scenario, seed : what is being flown (a state file for another mission is refused);
    totals : completed episodes' rewards (ground reckoning, see ``vehicle_totals``);
    vehicle_totals : the vehicle's own episode rewards (``EPISODE n end reward R``) by episode;
    episode, step, rewards, intercepted : the episode in flight — its index, the last step
    processed, its per-step rewards and interception flags so far;
    model_path : the learned model's file name inside the state folder (set by
    :func:`ground.missions.runner.run_mavlink` after each episode, see
    :mod:`ground.missions.model_state`), or None;
    extra : anything else the runner wants kept (JSON-serialisable).
    """

    scenario: str
    seed: int
    totals: list[float] = field(default_factory=list)
    vehicle_totals: dict[str, float] = field(default_factory=dict)
    episode: int | None = None
    step: int = 0
    rewards: list[float] = field(default_factory=list)
    intercepted: list[bool] = field(default_factory=list)
    model_path: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    path: Path | None = field(default=None, repr=False, compare=False)

    @property
    def next_episode(self) -> int:
        """The episode to fly next: the one in flight, else the first not completed."""
        return self.episode if self.episode is not None else len(self.totals)

    def begin(self, episode: int, n_targets: int) -> None:
        if self.episode != episode:
            self.episode, self.step = episode, 0
            self.rewards = []
            self.intercepted = [False] * n_targets

    def finish(self, total: float, vehicle_total: float | None) -> None:
        if self.episode is not None:
            while len(self.totals) < self.episode:  # episodes flown while we were away
                self.totals.append(float("nan"))
            self.totals.append(float(total))
            if vehicle_total is not None:
                self.vehicle_totals[str(self.episode)] = float(vehicle_total)
        self.episode, self.step, self.rewards, self.intercepted = None, 0, [], []

    # -- files -----------------------------------------------------------------------------
    @classmethod
    def open(cls, state_dir: str | os.PathLike[str], scenario: str, seed: int
             ) -> MissionProgress:
        """Load ``state_dir/mission_state.json`` or start fresh; InputError if it belongs to
        another mission or is malformed."""
        d = Path(state_dir)
        d.mkdir(parents=True, exist_ok=True)
        p = d / FILENAME
        if not p.exists():
            return cls(scenario, int(seed), path=p)
        try:
            raw = json.loads(p.read_text())
            if not isinstance(raw, dict) or raw.get("format") != FORMAT \
                    or raw.get("version") != VERSION:
                raise ValueError("not a kestrel mission progress file (version 1)")
            raw = {k: v for k, v in raw.items() if k not in ("format", "version")}
            check_progress_fields(raw)
            prog = cls(**raw, path=p)
        except (OSError, ValueError, TypeError) as exc:
            raise InputError(f"{p}: {exc}") from None
        if prog.scenario != scenario or prog.seed != int(seed):
            raise InputError(f"{p}: belongs to scenario {prog.scenario!r} seed {prog.seed}, "
                             f"not {scenario!r} seed {seed}")
        return prog

    def save(self) -> None:
        """Write atomically (temp file in the same folder, fsync, os.replace)."""
        if self.path is None:
            return
        d = {"format": FORMAT, "version": VERSION}
        d.update({k: v for k, v in asdict(self).items() if k != "path"})
        write_json_atomic(self.path, d, indent=1, allow_nan=True)

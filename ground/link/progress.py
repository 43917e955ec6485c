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
            if raw.get("format") != FORMAT or raw.get("version") != VERSION:
                raise ValueError("not a kestrel mission progress file (version 1)")
            raw = {k: v for k, v in raw.items() if k not in ("format", "version")}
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

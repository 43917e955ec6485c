"""Where a mission's episodes come from: the scenario's target generator or replayed tracks.

:func:`load_mission` resolves a scenario name into the mission definition of
:mod:`kestrel.mission` (the one the ground station reads too) and a *track source* with
``tracks(episode)`` / ``labels(episode)``: the targets' true paths, which only the simulator
knows.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from firmware_sim.world.replay import ReplayTracks
from firmware_sim.world.scenarios import get_scenario
from kestrel.cli import InputError
from kestrel.mission.definition import MissionConfig, mission_config
from kestrel.mission.replay import (
    PREFIX,
    read_tracks_csv,
    replay_config,
    targets_per_episode,
    tracks_path,
)
from kestrel.tracks.trajectory import Trajectory


class SpecTracks:
    """Episodes drawn from a scenario spec: episode ``e`` uses ``default_rng([seed, e])``, so
    episodes are reproducible and independent of how many were run before."""

    def __init__(self, spec: Any, n_targets: int, seed: int) -> None:
        self.spec, self.n_targets, self.seed = spec, int(n_targets), int(seed)
        self._labels: dict[int, list[str]] = {}

    def tracks(self, episode: int) -> list[Trajectory]:
        rng = np.random.default_rng([self.seed, int(episode)])
        if hasattr(self.spec, "sample_episode"):
            pairs = self.spec.sample_episode(rng, n_targets=self.n_targets,
                                             id_prefix=f"e{episode}-")
        else:
            pairs = [self.spec.sample_track(rng, t0=0.0, track_id=f"e{episode}-{i}")
                     for i in range(self.n_targets)]
        self._labels[episode] = [lab for _, lab in pairs]
        return [tr for tr, _ in pairs]

    def labels(self, episode: int) -> list[str]:
        if episode not in self._labels:
            self.tracks(episode)
        return self._labels[episode]


class ExplicitTracks:
    """Episodes from given lists of tracks (tests, custom experiments)."""

    def __init__(self, episodes: Sequence[Sequence[Trajectory]]) -> None:
        self.episodes = [list(e) for e in episodes]

    def tracks(self, episode: int) -> list[Trajectory]:
        return self.episodes[episode % len(self.episodes)]

    def labels(self, episode: int) -> list[None]:
        return [None] * len(self.tracks(episode))


def load_mission(scenario: str | Any, seed: int = 0, info: str | None = None,
                 n_targets: int | None = None, **overrides: Any) -> tuple[MissionConfig, Any]:
    """Resolve ``"corridor"|"blocks"|"city"|"tracks:FILE"`` (or a ScenarioSpec) into a
    :class:`MissionConfig` and a track source with ``tracks(episode)``/``labels(episode)``.

    Raises :class:`InputError` for an unknown scenario or a bad tracks file."""
    if isinstance(scenario, str) and scenario.startswith(PREFIX):
        path = tracks_path(scenario)
        tracks = read_tracks_csv(path)
        src = ReplayTracks(tracks, targets_per_episode(len(tracks), info, n_targets),
                           seed=seed)
        cfg = replay_config(tracks, f"{PREFIX}{path.name}", info, n_targets, **overrides)
        return cfg, src
    if isinstance(scenario, str):
        try:
            spec = get_scenario(scenario)
        except ValueError as exc:
            raise InputError(str(exc)) from None
    else:
        spec = scenario
    cfg = mission_config(spec.name, info, n_targets, **overrides)
    return cfg, SpecTracks(spec, cfg.n_targets, seed)

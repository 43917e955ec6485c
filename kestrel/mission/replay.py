"""The mission definition over replayed tracks (``tracks:FILE``, trajectory CSV).

Both ends read the same file: the vehicle replays its tracks as the targets' true paths, the
ground station derives the same :class:`~kestrel.mission.definition.MissionConfig` from it.
Values the thesis does not give, chosen here: the city's proportions (§3.3.3) scaled to the
data's extent — 20 cells along the longer side (padded by 5 %), r_obs ≈ 1.5/3.16 and
r_int ≈ 0.25/3.16 of that side; one step = the tracks' median sampling period; the episode
cap = the longest track's steps (at most 2000); 3 targets per episode (1 with full
information) and the ground alert network on, as the partial-information city.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from kestrel.cli import InputError
from kestrel.mission.definition import MILE_M, MissionConfig
from kestrel.mission.rewards import InterceptTrackReward
from kestrel.tracks.track_csv import read_tracks
from kestrel.tracks.trajectory import Trajectory

PREFIX = "tracks:"


def read_tracks_csv(path: str | Path) -> list[Trajectory]:
    """Read a trajectory CSV with :func:`kestrel.tracks.track_csv.read_tracks`; keep tracks
    with at least two fixes. Bad input raises :class:`InputError` ("FILE:LINE: reason")."""
    if not Path(path).is_file():
        raise InputError(f"{path}: no such file")
    tracks = [tr for tr in read_tracks(path) if len(tr) >= 2]
    if not tracks:
        raise InputError(f"{path}: no track with at least two fixes")
    return tracks


def tracks_path(scenario: str) -> Path:
    """The file of a ``tracks:FILE`` scenario (InputError when it names none)."""
    path = scenario[len(PREFIX):]
    if not path:
        raise InputError("tracks: needs a file, e.g. tracks:data/trips.csv")
    return Path(path)


def targets_per_episode(n_tracks: int, info: str | None, n_targets: int | None) -> int:
    """Targets of one replayed episode: ``n_targets`` (default 3, 1 with full information),
    at most the number of tracks."""
    return min(int(n_targets or (1 if info == "full" else 3)), n_tracks)


def replay_config(tracks: Sequence[Trajectory], name: str, info: str | None = None,
                  n_targets: int | None = None, **overrides: Any) -> MissionConfig:
    """Mission definition for replaying ``tracks`` (values in the module docstring)."""
    xy = np.concatenate([tr.xy for tr in tracks])
    x0, y0 = float(xy[:, 0].min()), float(xy[:, 1].min())
    x1, y1 = float(xy[:, 0].max()), float(xy[:, 1].max())
    side = max(x1 - x0, y1 - y0, 1.0)
    pad = 0.05 * side
    b = (x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    side = max(b[2] - b[0], b[3] - b[1])
    cell = side / 20
    city_side = math.sqrt(10.0) * MILE_M
    info = info or "partial"
    r_int = side * 0.25 * MILE_M / city_side
    r_obs = side * 1.5 * MILE_M / city_side if info == "partial" else math.inf
    dt = float(np.median(np.concatenate([np.diff(tr.t) for tr in tracks])))
    durations = [tr.t[-1] - tr.t[0] for tr in tracks]
    max_steps = int(min(2000, math.ceil(max(durations) / dt) + 1))
    cfg = MissionConfig(name, b, cell, dt, r_int, r_obs,
                        n_targets or targets_per_episode(len(tracks), info, None), info,
                        InterceptTrackReward(r_int, r_obs),
                        (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])), max_steps=max_steps,
                        alert_network=True)
    return replace(cfg, **overrides) if overrides else cfg

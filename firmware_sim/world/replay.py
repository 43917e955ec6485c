"""Replay of real tracks (trajectory CSV ``track_id,t_s,x_m,y_m``) as the targets' true paths.

DESIGN.md format: one row per sample, extra columns ignored, gzip allowed, irregular
timestamps normal. Episode ``e`` uses ``targets_per_episode`` consecutive tracks of a seeded
permutation of all tracks (wrapping around), each shifted to start at ``t = 0`` — so all
targets of an episode start together, as in the thesis's multi-target scenarios (§3.3.3).

Parsing is :func:`kestrel.tracks.track_csv.read_tracks` (the one reader of the format).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kestrel.cli import InputError
from kestrel.tracks.track_csv import read_tracks
from kestrel.tracks.trajectory import Trajectory


def read_tracks_csv(path: str | Path) -> list[Trajectory]:
    """Read a trajectory CSV with :func:`kestrel.tracks.track_csv.read_tracks`; keep tracks with at
    least two fixes. Bad input raises :class:`InputError` ("FILE:LINE: reason")."""
    if not Path(path).is_file():
        raise InputError(f"{path}: no such file")
    tracks = [tr for tr in read_tracks(path) if len(tr) >= 2]
    if not tracks:
        raise InputError(f"{path}: no track with at least two fixes")
    return tracks


class ReplayTracks:
    """Episodes of real tracks: ``tracks(episode) -> list[Trajectory]`` (times from 0).

    Parameters
    ----------
    tracks : list of Trajectory
    targets_per_episode : int
    seed : int — order of the tracks (a permutation drawn with ``default_rng(seed)``).
    """

    def __init__(self, tracks: list[Trajectory], targets_per_episode: int = 1,
                 seed: int = 0) -> None:
        if targets_per_episode < 1:
            raise ValueError("targets_per_episode must be >= 1")
        self.all_tracks = list(tracks)
        self.targets_per_episode = min(int(targets_per_episode), len(self.all_tracks))
        self.order = np.random.default_rng(seed).permutation(len(self.all_tracks))

    def tracks(self, episode: int) -> list[Trajectory]:
        k = self.targets_per_episode
        n = len(self.all_tracks)
        out = []
        for j in range(k):
            tr = self.all_tracks[int(self.order[(episode * k + j) % n])]
            out.append(Trajectory(tr.track_id, tr.t - tr.t[0], tr.xy))
        return out

    def labels(self, episode: int) -> list[int | None]:
        return [None] * self.targets_per_episode

    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) over all tracks."""
        xy = np.concatenate([tr.xy for tr in self.all_tracks])
        return (float(xy[:, 0].min()), float(xy[:, 1].min()),
                float(xy[:, 0].max()), float(xy[:, 1].max()))

    def median_dt(self) -> float:
        dts = np.concatenate([np.diff(tr.t) for tr in self.all_tracks])
        return float(np.median(dts))

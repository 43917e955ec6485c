"""Replay of real tracks (trajectory CSV ``track_id,t_s,x_m,y_m``) as the targets' true paths.

One row per sample, extra columns ignored, gzip allowed, irregular timestamps normal (the file
is read by :func:`kestrel.mission.replay.read_tracks_csv`, which the ground station also uses
to derive the same mission definition). Episode ``e`` uses ``targets_per_episode``
consecutive tracks of a seeded permutation of all tracks (wrapping around), each shifted to
start at ``t = 0`` — so all targets of an episode start together, as in the thesis's
multi-target scenarios (§3.3.3).
"""

from __future__ import annotations

import numpy as np

from kestrel.tracks.trajectory import Trajectory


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

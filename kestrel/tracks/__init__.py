"""Trajectories: the :class:`Trajectory` every motion model sees and the track CSV format.

- :mod:`kestrel.tracks.trajectory` — :class:`Trajectory` (time-stamped positions, observed mask).
- :mod:`kestrel.tracks.track_csv` — read/write ``track_id,t_s,x_m,y_m`` CSV and
  ``track_id,pattern`` label files (gzip allowed, extra columns kept or ignored).
"""

from kestrel.tracks.trajectory import Trajectory

__all__ = ["Trajectory"]

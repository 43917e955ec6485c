"""Trajectory data: the trajectory CSV of DESIGN.md and loaders that convert other sources to it.

- :mod:`ground.data.tracks` — read/write ``track_id,t_s,x_m,y_m`` CSV and ``track_id,pattern``
  label files.
- :mod:`ground.data.ais` — tracktable ``.traj`` AIS vessel tracks (lon/lat) → local metric
  trips (optional extra ``ais`` for the example data).
"""

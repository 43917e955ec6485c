"""Loaders that turn other trajectory sources into kestrel's track CSV form.

- :mod:`ground.data.ais` — tracktable ``.traj`` AIS vessel tracks (lon/lat) → local metric
  trips (optional extra ``ais`` for the example data).
"""

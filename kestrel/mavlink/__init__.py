"""The MAVLink contract shared by the simulated vehicle and the ground station.

- :mod:`kestrel.mavlink.signing` — MAVLink 2 signing-key files (one reader for both ends).
"""

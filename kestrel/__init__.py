"""What kestrel's programs share: the contracts they speak to each other and common plumbing.

``firmware_sim`` (simulated hardware), ``onboard`` (software next to the charger) and
``ground`` (the ground station) never import each other; each imports only this package.

- :mod:`kestrel.cli` — one-line errors and exit codes for every command line.
- :mod:`kestrel.atomic` — atomic file writes (the one way state is stored).
- :mod:`kestrel.progress` — progress bars; :mod:`kestrel.recording` — headless rerun files.
- :mod:`kestrel.geo` — the one local-frame ↔ geodetic projection.
- :mod:`kestrel.tracks` — the :class:`~kestrel.tracks.Trajectory` type and the track CSV.
- :mod:`kestrel.can` — the CAN contract: bus factory, DBC file, codec, counter and CRC.
- :mod:`kestrel.mavlink` — the MAVLink contract: datagram parsing, signing keys, events.
- :mod:`kestrel.loopback` — loopback only: the address check every socket goes through.
- :mod:`kestrel.mission` — the mission contract both ends of a MAVLink mission read.
"""

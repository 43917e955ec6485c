"""The MAVLink contract shared by the simulated vehicle and the ground station.

- :mod:`kestrel.mavlink.dialect` — pymavlink set to MAVLink 2 / ``common``; text fields.
- :mod:`kestrel.mavlink.connection` — :func:`open_connection` (signing included) and the
  default URLs :data:`DEFAULT_VEHICLE_URL` / :data:`DEFAULT_GCS_URL`.
- :mod:`kestrel.mavlink.datagram` — per-datagram parsing on pymavlink's ``parse_buffer``
  and :class:`Receiver`, the non-blocking reader that counts malformed input.
- :mod:`kestrel.mavlink.dispatch` — :class:`Dispatch`, table-driven handling by message type.
- :mod:`kestrel.mavlink.events` — every STATUSTEXT the vehicle sends: formatter and parser.
- :mod:`kestrel.mavlink.targets` — target ids (ICAO address, callsign) and ADS-B velocity.
- :mod:`kestrel.mavlink.signing` — MAVLink 2 signing-key files (the one key reader).
"""

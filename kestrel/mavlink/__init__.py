"""The MAVLink contract shared by the simulated vehicle and the ground station.

- :mod:`kestrel.mavlink.dialect` — pymavlink set to MAVLink 2 / ``common``; text fields.
- :mod:`kestrel.mavlink.connection` — :func:`open_connection`, signing included, loopback
  only unless allowed (:func:`check_url`); :func:`one_datagram` sends messages as one
  datagram.
- :mod:`kestrel.mavlink.datagram` — per-datagram parsing on pymavlink's ``parse_buffer``
  and :class:`Receiver`, the non-blocking reader that counts malformed input.
- :mod:`kestrel.mavlink.dispatch` — :class:`Dispatch`, table-driven handling by message type.
- :mod:`kestrel.mavlink.events` — every STATUSTEXT the vehicle sends: formatter and parser.
- :mod:`kestrel.mavlink.targets` — target ids (ICAO address, callsign) and ADS-B velocity.
- :mod:`kestrel.mavlink.signing` — MAVLink 2 signing-key files (the one key reader).
- :mod:`kestrel.mavlink.faultproxy` — :class:`FaultProxy`, a seeded UDP relay on loopback
  that loses, corrupts, duplicates and reorders datagrams (tests and benchmarks).

The default connection strings (here, so command lines name them without loading pymavlink):
the vehicle sends to where ground stations listen, UDP port 14550 on the loopback interface
(the port MAVProxy and QGroundControl listen on).
"""

DEFAULT_VEHICLE_URL = "udpout:127.0.0.1:14550"
DEFAULT_GCS_URL = "udpin:127.0.0.1:14550"

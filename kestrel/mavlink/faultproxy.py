"""A seeded UDP fault proxy between a vehicle and a ground station, on loopback.

:class:`FaultProxy` relays datagrams vehicle ⇄ ground through two sockets bound to
``127.0.0.1`` and applies the faults of a :class:`FaultProfile` to each datagram, in each
direction with its own random stream (``default_rng([seed, direction])``), so one seed gives one
fault sequence per direction whatever the other direction does:

* **loss** — each datagram is dropped with probability ``loss``;
* **burst loss** — a two-state Gilbert–Elliott channel: from the good state the channel turns
  bad with probability ``burst_enter`` per datagram and back with ``burst_exit``; in the bad
  state every datagram is dropped. The long-run share of the bad state is
  ``burst_enter / (burst_enter + burst_exit)`` and a burst lasts ``1 / burst_exit`` datagrams
  on average;
* **corruption** — 1–3 random bytes of the datagram are XOR-ed with a random non-zero byte
  (MAVLink's CRC-16 rejects the frame at the receiver);
* **duplication** — the datagram is sent twice;
* **reordering** — the datagram is held back and sent after the next datagram in the same
  direction (or after ``hold_s`` when none follows); the datagram after a held one is never
  held itself, so every reordered datagram swaps places with exactly one other.

Every datagram's fate is counted by direction, MAVLink message type and fate in
:attr:`FaultProxy.tally` (the type read from the frame header before any corruption;
COMMAND_LONG and COMMAND_ACK also under ``COMMAND_LONG/<command id>``): the tests compare a
link's retry counter with the command frames the proxy really lost. Directions are
``"to_ground"`` and ``"to_vehicle"``; fates ``relayed``, ``dropped``, ``burst_dropped``,
``corrupted``, ``duplicated``, ``reordered``.

The vehicle sends to :attr:`FaultProxy.vehicle_port` (``udpout:127.0.0.1:<vehicle_port>``);
the proxy sends on to the ground station listening on ``ground_port``
(``udpin:127.0.0.1:<ground_port>``) and answers go back to wherever the vehicle sent from.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass, fields

import numpy as np

from kestrel.cli import InputError
from kestrel.mavlink.dialect import mavlink

LOOPBACK = "127.0.0.1"
DIRECTIONS = ("to_ground", "to_vehicle")
#: fates that keep a datagram from its receiver
UNDELIVERED = ("dropped", "burst_dropped", "corrupted")
_COMMAND_IDS = {76: "COMMAND_LONG", 75: "COMMAND_INT", 77: "COMMAND_ACK"}


@dataclass(frozen=True)
class FaultProfile:
    """The faults applied to each datagram (probabilities per datagram; module docstring).

    loss, corrupt, duplicate, reorder : independent probabilities; burst_enter, burst_exit :
    the Gilbert–Elliott transition probabilities (``burst_enter = 0``: no bursts);
    hold_s : the longest a reordered datagram waits for a successor."""

    loss: float = 0.0
    corrupt: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    burst_enter: float = 0.0
    burst_exit: float = 0.5
    hold_s: float = 0.02

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "hold_s":
                if not 0 < v <= 1:
                    raise InputError(f"fault profile: hold_s must be in (0, 1] s, got {v}")
            elif not 0 <= v <= 1:
                raise InputError(f"fault profile: {f.name} must be a probability, got {v}")
        if self.burst_enter > 0 and self.burst_exit <= 0:
            raise InputError("fault profile: burst_exit must be > 0 when bursts are on")

    @property
    def mean_loss(self) -> float:
        """Long-run share of datagrams dropped (independent loss and bursts together)."""
        bad = (self.burst_enter / (self.burst_enter + self.burst_exit)
               if self.burst_enter > 0 else 0.0)
        return 1.0 - (1.0 - self.loss) * (1.0 - bad)


def frame_kind(data: bytes) -> tuple[str, int | None]:
    """(MAVLink message type name or ``"?"``, command id for COMMAND_* frames) of the first
    frame of a datagram, read from its header (MAVLink 2 or 1)."""
    if len(data) >= 10 and data[0] == 0xFD:
        msgid = data[7] | data[8] << 8 | data[9] << 16
        payload = data[10:10 + data[1]]
    elif len(data) >= 6 and data[0] == 0xFE:
        msgid = data[5]
        payload = data[6:6 + data[1]]
    else:
        return "?", None
    cls = mavlink.mavlink_map.get(msgid)
    name = "?" if cls is None else cls.msgname
    kind = _COMMAND_IDS.get(msgid)
    if kind is None:
        return name, None
    payload = payload.ljust(32, b"\x00")  # MAVLink 2 trims trailing zero bytes
    offset = 0 if kind == "COMMAND_ACK" else 28
    return name, struct.unpack_from("<H", payload, offset)[0]


class _Direction:
    """One direction's random stream, burst state and held (reordered) datagram."""

    def __init__(self, profile: FaultProfile, seed: int, index: int) -> None:
        self.p = profile
        self.rng = np.random.default_rng([seed, index])
        self.bad = False
        self.held: tuple[bytes, float] | None = None

    def fates(self, data: bytes) -> tuple[list[str], list[bytes]]:
        """What happens to ``data``: its fates and the copies to send now."""
        p, rng = self.p, self.rng
        u = rng.random(5)  # one draw per fault, always five: the stream stays aligned
        if p.burst_enter > 0:
            self.bad = (u[0] >= p.burst_exit) if self.bad else (u[0] < p.burst_enter)
            if self.bad:
                return ["burst_dropped"], []
        if u[1] < p.loss:
            return ["dropped"], []
        fates: list[str] = []
        if u[2] < p.corrupt:
            b = bytearray(data)
            for pos in rng.integers(0, len(b), size=int(rng.integers(1, 4))):
                b[pos] ^= int(rng.integers(1, 256))
            data = bytes(b)
            fates.append("corrupted")
        copies = [data]
        if u[3] < p.duplicate:
            copies.append(data)
            fates.append("duplicated")
        if u[4] < p.reorder:
            fates.append("reordered")
        return fates or ["relayed"], copies


class FaultProxy(threading.Thread):
    """Seeded fault-injecting UDP relay vehicle ⇄ ground on 127.0.0.1 (module docstring).

    Use as a context manager, or :meth:`start` and :meth:`stop`."""

    def __init__(self, ground_port: int, profile: FaultProfile, seed: int) -> None:
        super().__init__(name="mavlink-fault-proxy", daemon=True)
        self.ground = (LOOPBACK, int(ground_port))
        self.profile = profile
        self.seed = int(seed)
        self.vside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vside.bind((LOOPBACK, 0))
        self.vehicle_port: int = self.vside.getsockname()[1]
        self.gside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gside.bind((LOOPBACK, 0))
        self.vehicle_addr: tuple[str, int] | None = None
        self.tally: Counter[tuple[str, str, str]] = Counter()
        self._dirs = {d: _Direction(profile, self.seed, i) for i, d in enumerate(DIRECTIONS)}
        self._lock = threading.Lock()
        self._halt = threading.Event()

    # -- counts ------------------------------------------------------------------------------
    def count(self, direction: str, msg: str, *fates: str) -> int:
        """How many datagrams of ``msg`` (a type name, or ``COMMAND_LONG/<id>``) going
        ``direction`` had any of ``fates``."""
        with self._lock:
            return sum(self.tally[(direction, msg, f)] for f in fates)

    def undelivered(self, direction: str, msg: str) -> int:
        """Datagrams of ``msg`` going ``direction`` their receiver never got intact."""
        return self.count(direction, msg, *UNDELIVERED)

    def totals(self, direction: str | None = None) -> dict[str, int]:
        """Datagrams per fate over all message types, in ``direction`` (None: both)."""
        out: Counter[str] = Counter()
        with self._lock:
            for (d, msg, fate), n in self.tally.items():
                if "/" not in msg and direction in (None, d):
                    out[fate] += n
        return dict(out)

    # -- relay -------------------------------------------------------------------------------
    def run(self) -> None:
        while not self._halt.is_set():
            r, _, _ = select.select([self.vside, self.gside], [], [], self._wait_s())
            for s in r:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:  # ICMP port unreachable from a ground not yet listening
                    continue
                if s is self.vside:
                    self.vehicle_addr = addr
                    self._relay("to_ground", data)
                elif self.vehicle_addr is not None:
                    self._relay("to_vehicle", data)
            self._release_due(time.monotonic())

    def _wait_s(self) -> float:
        due = [h[1] for h in (d.held for d in self._dirs.values()) if h is not None]
        return 0.05 if not due else max(0.0, min(due) - time.monotonic())

    def _out(self, direction: str) -> tuple[socket.socket, tuple[str, int] | None]:
        if direction == "to_ground":
            return self.gside, self.ground
        return self.vside, self.vehicle_addr

    def _send(self, direction: str, data: bytes) -> None:
        sock, dest = self._out(direction)
        if dest is None:
            return
        try:
            sock.sendto(data, dest)
        except OSError:  # the receiver is not listening (yet, or any more)
            pass

    def _relay(self, direction: str, data: bytes) -> None:
        d = self._dirs[direction]
        name, command = frame_kind(data)
        fates, copies = d.fates(data)
        held, d.held = d.held, None
        if "reordered" in fates and (held is not None or not copies):
            # the datagram after a held one goes straight out (then the held one): one
            # datagram at a time is out of order
            fates = [f for f in fates if f != "reordered"] or ["relayed"]
        with self._lock:
            for fate in fates:
                self.tally[(direction, name, fate)] += 1
                if command is not None:
                    self.tally[(direction, f"{name}/{command}", fate)] += 1
        if "reordered" in fates:
            for extra in copies[1:]:
                self._send(direction, extra)
            d.held = (copies[0], time.monotonic() + self.profile.hold_s)
        else:
            for c in copies:
                self._send(direction, c)
        if held is not None:  # the held datagram goes after its successor
            self._send(direction, held[0])

    def _release_due(self, now: float) -> None:
        for direction, d in self._dirs.items():
            if d.held is not None and d.held[1] <= now:
                data, d.held = d.held[0], None
                self._send(direction, data)

    def stop(self) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(2)
        self.vside.close()
        self.gside.close()

    def __enter__(self) -> FaultProxy:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

"""DBC-defined frames, encoded and decoded with cantools, with end-to-end protection.

Every frame kestrel puts on the bus is defined once, in ``kestrel.dbc``. Frames whose DBC
definition has a ``Counter`` and a ``CRC`` signal are *protected*: the encoder fills in the
rolling counter (one stream per message and ``PackId``) and the CRC-8 of
:mod:`kestrel.can.e2e`; the decoder checks both.

The decoder never raises on bus input. Each frame ends up in exactly one :class:`FrameStats`
bucket (``ok`` or one of the fault kinds); faulty frames are dropped and logged (the first
few of each kind at WARNING, the rest at DEBUG). A frame that arrives after a counter gap is
kept (its content is valid) and the gap is counted in ``lost``; a frame whose counter is behind
its stream (a replay of an earlier frame) is dropped as ``stale``.

Several senders of one message: a message with the DBC attribute ``KestrelNodes`` = N is
accepted from N consecutive J1939 source addresses, the one in its DBC id and the N - 1
above it (node n sends with id ``frame_id + n``; a rack's DAQ nodes, one per shelf of up to
256 packs). :class:`DecodedFrame` says which ``node`` sent a frame, the CRC covers the id
actually sent, and every node has its own counter streams.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path

import can
import cantools
from cantools.database.can import Message as DbcMessage

from kestrel.can.e2e import CounterStatus, CounterTracker, crc8_sae_j1850

log = logging.getLogger(__name__)

DBC_PATH = Path(str(resources.files("kestrel.can").joinpath("kestrel.dbc")))
"""Path of the single DBC file every process on the bus loads."""

_WARN_FIRST = 10


@dataclass
class FrameStats:
    """Counts of received frames by outcome (bounded memory: plain integers)."""

    ok: int = 0
    unknown_id: int = 0
    bad_dlc: int = 0
    bad_crc: int = 0
    duplicate: int = 0
    stale: int = 0
    lost: int = 0
    out_of_range: int = 0
    not_data: int = 0

    FAULTS = ("unknown_id", "bad_dlc", "bad_crc", "duplicate", "stale", "out_of_range",
              "not_data")

    @property
    def bad(self) -> int:
        """Frames dropped for any reason (loss is counted separately: those never arrived)."""
        return sum(getattr(self, name) for name in self.FAULTS)

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in ("ok", *self.FAULTS, "lost")}


@dataclass(frozen=True)
class DecodedFrame:
    """One valid frame: message name, physical signal values, receive timestamp."""

    name: str
    signals: Mapping[str, float]
    timestamp: float
    counter_status: CounterStatus = CounterStatus.OK
    node: int = 0  # sender offset from the DBC id's source address (KestrelNodes)


@dataclass
class FrameCodec:
    """Encoder and validating decoder for the frames of one DBC file.

    Parameters
    ----------
    dbc_path:
        The DBC file; defaults to kestrel's own :data:`DBC_PATH`.
    """

    dbc_path: Path = DBC_PATH
    stats: FrameStats = field(default_factory=FrameStats)
    _tx_counters: dict[tuple[str, int], int] = field(default_factory=dict)
    _rx_counters: CounterTracker = field(default_factory=CounterTracker)
    _warned: dict[str, int] = field(default_factory=dict)

    @cached_property
    def db(self) -> cantools.database.can.Database:
        return cantools.database.load_file(str(self.dbc_path), strict=True)

    @cached_property
    def _by_id(self) -> dict[tuple[int, bool], tuple[DbcMessage, int]]:
        out = {}
        for m in self.db.messages:
            for node in range(self.nodes(m.name)):
                out[(m.frame_id + node, m.is_extended_frame)] = (m, node)
        return out

    def nodes(self, name: str) -> int:
        """How many consecutive source addresses may send message ``name``."""
        attr = self.message(name).dbc.attributes.get("KestrelNodes")
        return 1 if attr is None else int(attr.value)

    @cached_property
    def _protected(self) -> frozenset[str]:
        names = set()
        for m in self.db.messages:
            sig = {s.name: s for s in m.signals}
            if "Counter" in sig and "CRC" in sig:
                crc = sig["CRC"]
                if crc.start != 8 * (m.length - 1) or crc.length != 8:
                    raise ValueError(f"{self.dbc_path}: {m.name}.CRC must occupy the last byte")
                names.add(m.name)
        return frozenset(names)

    @cached_property
    def _ranges(self) -> dict[str, list[tuple[str, float, float]]]:
        out: dict[str, list[tuple[str, float, float]]] = {}
        for m in self.db.messages:
            out[m.name] = [
                (s.name, s.minimum, s.maximum)
                for s in m.signals
                if s.minimum is not None and s.maximum is not None
            ]
        return out

    def message(self, name: str) -> DbcMessage:
        return self.db.get_message_by_name(name)

    # ------------------------------------------------------------------ encode
    def encode(
        self,
        name: str,
        signals: Mapping[str, float],
        *,
        timestamp: float = 0.0,
        counter: int | None = None,
        node: int = 0,
    ) -> can.Message:
        """Encode ``signals`` as message ``name`` sent by ``node`` (its id is the DBC id
        plus ``node``, see the module docstring).

        For protected messages the counter (per message, node and ``PackId``) is advanced
        and the CRC computed; pass ``counter`` to force a value (tests, replays of faults).
        Raises ``cantools`` encode errors for values outside the DBC ranges.
        """
        m = self.message(name)
        if not 0 <= node < self.nodes(name):
            raise ValueError(f"{name}: node {node} outside 0..{self.nodes(name) - 1}")
        frame_id = m.frame_id + node
        values = dict(signals)
        protected = name in self._protected
        if protected:
            key = (name, node, int(values.get("PackId", 0)))
            if counter is None:
                counter = (self._tx_counters.get(key, -1) + 1) % 16
            self._tx_counters[key] = counter
            values["Counter"] = counter
            values["CRC"] = 0
        data = bytearray(m.encode(values, scaling=True, padding=False, strict=True))
        if protected:
            data[-1] = crc8_sae_j1850(frame_id.to_bytes(4, "big") + bytes(data[:-1]))
        return can.Message(
            arbitration_id=frame_id,
            is_extended_id=m.is_extended_frame,
            data=bytes(data),
            timestamp=timestamp,
        )

    # ------------------------------------------------------------------ decode
    def _fault(self, kind: str, msg: can.Message, detail: str = "") -> None:
        setattr(self.stats, kind, getattr(self.stats, kind) + 1)
        n = self._warned.get(kind, 0)
        self._warned[kind] = n + 1
        level = logging.WARNING if n < _WARN_FIRST else logging.DEBUG
        log.log(level, "dropped frame (%s) id=0x%X dlc=%d %s", kind, msg.arbitration_id,
                len(msg.data or b""), detail)

    def decode(self, msg: can.Message) -> DecodedFrame | None:
        """Validate and decode one received frame; ``None`` if it was dropped."""
        if msg.is_error_frame or msg.is_remote_frame:
            self._fault("not_data", msg)
            return None
        found = self._by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if found is None:
            self._fault("unknown_id", msg)
            return None
        m, node = found
        data = bytes(msg.data or b"")
        if len(data) != m.length:
            self._fault("bad_dlc", msg, f"expected {m.length}")
            return None
        protected = m.name in self._protected
        if protected and crc8_sae_j1850(msg.arbitration_id.to_bytes(4, "big") + data[:-1]) \
                != data[-1]:
            self._fault("bad_crc", msg)
            return None
        try:
            values = m.decode(data, decode_choices=False, scaling=True)
        except Exception as exc:  # noqa: BLE001 - any decode failure is a bad frame
            self._fault("bad_dlc", msg, str(exc))
            return None
        for sig, lo, hi in self._ranges[m.name]:
            v = values[sig]
            if v < lo - 1e-9 or v > hi + 1e-9:
                self._fault("out_of_range", msg, f"{m.name}.{sig}={v}")
                return None
        status = CounterStatus.OK
        if protected:
            status, lost = self._rx_counters.check(
                (m.name, node, int(values.get("PackId", 0))), int(values["Counter"])
            )
            if status is CounterStatus.DUPLICATE:
                self._fault("duplicate", msg)
                return None
            if status is CounterStatus.STALE:
                self._fault("stale", msg, "counter behind the stream (replayed or late)")
                return None
            self.stats.lost += lost
        self.stats.ok += 1
        return DecodedFrame(m.name, values, float(msg.timestamp or 0.0), status, node)

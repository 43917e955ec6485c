"""The monitor's frames (PackHealth, PackLife, ReplacementAlert, MonitorHeartbeat, MonitorStatus).

A pack index ``p`` (``256 * shelf + PackId``) goes on the wire as ``PackId = p % 256`` and
``Shelf = p // 256``. Counts saturate at their field's maximum.

Values are clipped into the DBC ranges before encoding, so a model output such as a negative
or huge remaining life can never make the encoder raise: remaining cycles are rounded and
clipped to 0..65535, probabilities to 0..1, the behaviour id ``-1`` (a behaviour not seen in
training, the ``M+1`` term of eq. 4.8) is sent as 255 and real ids are clipped to 0..254.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

from kestrel.can import FrameCodec

NEW_BEHAVIOUR_ID = 255


@dataclass(frozen=True)
class HealthReport:
    """One completed cycle's prediction, as sent in PackHealth + PackLife."""

    pack_id: int
    cycle: int
    behaviour_id: int  # -1 = new behaviour
    median: float
    p10: float
    prob_below_w: float

    def as_dict(self) -> dict[str, float | int]:
        return {
            "pack_id": self.pack_id,
            "cycle": self.cycle,
            "behaviour_id": self.behaviour_id,
            "median": self.median,
            "p10": self.p10,
            "prob_below_w": self.prob_below_w,
        }


def _u16(x: float) -> int:
    return int(min(max(round(float(x)), 0), 0xFFFF))


def _prob(x: float) -> float:
    return min(max(float(x), 0.0), 1.0)


def wire_behaviour(bid: int) -> int:
    return NEW_BEHAVIOUR_ID if bid < 0 else min(int(bid), NEW_BEHAVIOUR_ID - 1)


def _address(pack: int) -> dict[str, int]:
    return {"PackId": int(pack) % 256, "Shelf": int(pack) // 256}


def health_frames(codec: FrameCodec, r: HealthReport, *, timestamp: float, missed: int = 0
                  ) -> list[can.Message]:
    """PackHealth followed by PackLife (same PackId; their counters advance together);
    ``missed`` is the pack's count of cycles never seen on the bus."""
    health = codec.encode(
        "PackHealth",
        {
            **_address(r.pack_id),
            "Cycle": _u16(r.cycle),
            "BehaviourId": wire_behaviour(r.behaviour_id),
            "ProbReplace": _prob(r.prob_below_w),
            "MissedCycles": min(int(missed), 0xFF),
        },
        timestamp=timestamp,
    )
    life = codec.encode(
        "PackLife",
        {**_address(r.pack_id), "RemainingMedian": _u16(r.median),
         "RemainingP10": _u16(r.p10)},
        timestamp=timestamp,
    )
    return [health, life]


def alert_frame(
    codec: FrameCodec, pack_id: int, cycle: int, prob: float, threshold_w: float,
    *, timestamp: float,
) -> can.Message:
    return codec.encode(
        "ReplacementAlert",
        {
            **_address(pack_id),
            "Cycle": _u16(cycle),
            "ProbReplace": _prob(prob),
            "ThresholdCycles": _u16(threshold_w),
        },
        timestamp=timestamp,
    )


def heartbeat_frame(
    codec: FrameCodec, *, packs: int, bad_frames: int, uptime_s: float, degraded: bool,
    started: bool, timestamp: float,
) -> can.Message:
    state = 2 if degraded else (1 if started else 0)
    return codec.encode(
        "MonitorHeartbeat",
        {
            "PacksTracked": min(int(packs), 255),
            "BadFrames": min(int(bad_frames), 0xFFFF),
            "Uptime": min(int(uptime_s), 0xFFFFFF),
            "State": state,
        },
        timestamp=timestamp,
    )


def status_frame(codec: FrameCodec, *, packs: int, missed: int, rejected: int,
                 timestamp: float) -> can.Message:
    """MonitorStatus: packs tracked, cycles missed (all packs), rests rejected."""
    return codec.encode(
        "MonitorStatus",
        {"PacksTracked": min(int(packs), 0xFFF), "CyclesMissed": min(int(missed), 0xFFFFFF),
         "RestsRejected": min(int(rejected), 0xFFFF)},
        timestamp=timestamp,
    )

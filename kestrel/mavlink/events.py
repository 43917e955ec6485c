"""The vehicle's STATUSTEXT events: one definition of each text, its formatter and its parser.

Every text the simulated vehicle sends is a :class:`TextFormat`: ``fmt(**fields)`` formats it
(``str.format`` template), ``fmt.parse(text)`` reads the fields back (None if the text is not
of that format) and :func:`parse_status_text` finds the format of any received text. The
mission events the ground station acts on are :data:`EPISODE_START`, :data:`EPISODE_END`
(the vehicle's episode total, rounded to an integer as sent) and :data:`INTERCEPT`
(thesis §3.3.1: a target within r_int is intercepted). The battery replacement alert
(:data:`BATTERY_REPLACE`, thesis chapter 4's replacement decision) is written by the battery
gateway into the vehicle's battery file and sent by the vehicle as is.

STATUSTEXT carries at most :data:`MAX_TEXT` characters; :func:`split_text` cuts longer text.
"""

from __future__ import annotations

import re
import string
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from kestrel.mavlink.dialect import mavlink

MAX_TEXT = 50
_INT = r"-?\d+"
_FLOAT = r"-?(?:\d+(?:\.\d*)?|inf|nan)"


@dataclass(frozen=True)
class TextFormat:
    """One STATUSTEXT format.

    kind : the event's name (``TextEvent.kind`` on the ground); template : ``str.format``
    template (``{name:d}`` integers, ``{name:.Nf}`` numbers, ``{name}`` text);
    severity : MAV_SEVERITY it is sent with; patterns : regular expressions for text fields
    (default: any text)."""

    kind: str
    template: str
    severity: int = mavlink.MAV_SEVERITY_INFO
    patterns: Mapping[str, str] = field(default_factory=dict)

    def __call__(self, **fields: Any) -> str:
        return self.template.format(**fields)

    @cached_property
    def _regex(self) -> tuple[re.Pattern[str], dict[str, type]]:
        parts, types = [], {}
        for literal, name, spec, _conv in string.Formatter().parse(self.template):
            parts.append(re.escape(literal))
            if name is None:
                continue
            if spec.endswith("d"):
                pattern, types[name] = _INT, int
            elif spec.endswith("f"):
                pattern, types[name] = _FLOAT, float
            else:
                pattern, types[name] = self.patterns.get(name, ".+?"), str
            parts.append(f"(?P<{name}>{pattern})")
        return re.compile("".join(parts)), types

    def parse(self, text: str) -> dict[str, Any] | None:
        """The fields of ``text`` if it is of this format, else None."""
        regex, types = self._regex
        m = regex.fullmatch(text)
        if m is None:
            return None
        return {k: types[k](v) for k, v in m.groupdict().items()}


@dataclass(frozen=True)
class StatusEvent:
    """A parsed STATUSTEXT: its format's ``kind`` and the ``fields`` read from it."""

    kind: str
    fields: dict[str, Any]


_W, _C = mavlink.MAV_SEVERITY_WARNING, mavlink.MAV_SEVERITY_CRITICAL
_CALLSIGN = {"callsign": r"TGT\d+"}

# mission events (thesis §3.3.1 episodes and interceptions)
EPISODE_START = TextFormat("episode_start", "EPISODE {episode:d} start ({n_targets:d} targets)")
EPISODE_END = TextFormat("episode_end", "EPISODE {episode:d} end reward {reward:.0f}")
INTERCEPT = TextFormat("intercept", "{callsign} intercepted", patterns=_CALLSIGN)
DURATION_REACHED = TextFormat("duration_reached", "Simulation duration reached")
# the episode's roster (which targets, when; never where): a header, then one text per target
ROSTER_HEADER = TextFormat("roster_header",
                           "ROSTER {episode:d} {n_targets:d} targets {n_steps:d} steps")
ROSTER_ENTRY = TextFormat("roster_entry",
                          "ROSTER {episode:d} #{index:d} {first:d} {last:d} {track_id}")
# the ground-station heartbeat failsafe
FAILSAFE_HOVER = TextFormat("failsafe_hover",
                            "GCS failsafe: no heartbeat {silent_s:.1f}s, hovering", _C)
FAILSAFE_RTL = TextFormat("failsafe_rtl", "GCS failsafe: RTL", _C)
FAILSAFE_CLEARED = TextFormat("failsafe_cleared", "GCS failsafe cleared",
                              mavlink.MAV_SEVERITY_NOTICE)
# link and parameters
REJECTED_UNSIGNED = TextFormat("rejected_unsigned",
                               "Rejected {count:d} unsigned/badly signed msgs", _W)
PARAM_REJECTED = TextFormat("param_rejected", "Param {name} rejected: out of range", _W)
# arming, take-off, landing, guidance (ArduCopter's wording)
ARM_REFUSED = TextFormat("arm_refused", "Arm: Mode not armable ({mode})", _W)
ARMED = TextFormat("armed", "Arming motors")
DISARM_REFUSED = TextFormat("disarm_refused", "Disarm denied: vehicle is flying", _W)
DISARMED = TextFormat("disarmed", "Disarming motors")
TAKEOFF = TextFormat("takeoff", "Takeoff to {alt_m:.1f} m")
FENCE_REJECTED = TextFormat("fence_rejected", "Guided target outside fence, rejected", _W)
LANDED = TextFormat("landed", "Landed, disarming")
# the battery replacement alert (thesis chapter 4), relayed from the battery file
BATTERY_REPLACE = TextFormat(
    "battery_replace",
    "Pack {pack_id:d} replace: P(rem<{threshold_cycles:d})={probability:.2f} cyc {cycle:d}", _W)

FORMATS: tuple[TextFormat, ...] = (
    EPISODE_START, EPISODE_END, INTERCEPT, DURATION_REACHED, ROSTER_HEADER, ROSTER_ENTRY,
    FAILSAFE_HOVER, FAILSAFE_RTL, FAILSAFE_CLEARED, REJECTED_UNSIGNED, PARAM_REJECTED,
    ARM_REFUSED, ARMED, DISARM_REFUSED, DISARMED, TAKEOFF, FENCE_REJECTED, LANDED,
    BATTERY_REPLACE)


def parse_status_text(text: str) -> StatusEvent | None:
    """The event a received STATUSTEXT is (first matching format), or None for free text."""
    for fmt in FORMATS:
        fields = fmt.parse(text)
        if fields is not None:
            return StatusEvent(fmt.kind, fields)
    return None


def split_text(text: str) -> list[str]:
    """``text`` in STATUSTEXT-sized pieces (:data:`MAX_TEXT` characters; one empty piece for
    empty text)."""
    return [text[i:i + MAX_TEXT] for i in range(0, max(len(text), 1), MAX_TEXT)]

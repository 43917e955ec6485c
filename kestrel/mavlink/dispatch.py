"""Table-driven message handling: a table from MAVLink message type name to handler.

Both ends handle what they receive through a :class:`Dispatch` (the vehicle: commands,
setpoints, parameters; the ground station: telemetry, target reports, texts) instead of a
chain of ``if``/``elif`` on the message type.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

Handler = Callable[[Any], Any]


@dataclass(frozen=True)
class Dispatch:
    """Calls the handler registered for a message's type (``msg.get_type()``)."""

    handlers: Mapping[str, Handler]

    def __contains__(self, mtype: str) -> bool:
        return mtype in self.handlers

    def __call__(self, msg: Any, default: Any = None) -> Any:
        """The handler's return value, or ``default`` for a type without a handler."""
        handler = self.handlers.get(msg.get_type())
        return default if handler is None else handler(msg)

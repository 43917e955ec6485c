"""Commands from the ground station, re-sent until the vehicle acknowledges them.

:meth:`Commander.command_long` and :meth:`~Commander.set_mode` are re-sent (COMMAND_LONG
``confirmation`` counting up) until the matching COMMAND_ACK arrives, each try waiting
``timeout_s``, at most ``retries`` tries; then :class:`CommandError` says which command got
no answer. A truthful refusal (any MAV_RESULT)
is an answer, not a reason to retry. Setpoints (:meth:`~Commander.send_position_target`) are
fire-and-forget (SET_POSITION_TARGET_LOCAL_NED has no acknowledgement); callers re-send
them. Timing is wall clock.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from ground.link.state import VehicleState, mode_name
from ground.link.transport import Transport
from kestrel.cli import InputError
from kestrel.mavlink.dialect import mavlink, mavutil

#: SET_POSITION_TARGET_LOCAL_NED type_mask: position only (velocity, acceleration, yaw,
#: yaw rate ignored)
POSITION_ONLY_MASK = 0b110111111000
DEFAULT_RETRIES, DEFAULT_TIMEOUT_S = 6, 0.4


class LinkError(RuntimeError):
    """The link could not do what was asked (no vehicle, no acknowledgement, …)."""


class CommandError(LinkError):
    """A command got no COMMAND_ACK after all retries, or was not accepted."""

    def __init__(self, message: str, command: int, result: int | None) -> None:
        super().__init__(message)
        self.command = command
        self.result = result


def command_name(cmd: int) -> str:
    """MAV_CMD name of ``cmd`` (``SET_MODE`` for the SET_MODE message's id)."""
    if cmd == mavlink.MAVLINK_MSG_ID_SET_MODE:
        return "SET_MODE"
    e = mavlink.enums["MAV_CMD"].get(cmd)
    return e.name if e is not None else str(cmd)


def result_name(result: int | None) -> str:
    """MAV_RESULT name of ``result`` ("no answer" for None)."""
    if result is None:
        return "no answer"
    e = mavlink.enums["MAV_RESULT"].get(result)
    return e.name if e is not None else str(result)


class Commander:
    """Sends commands through ``transport`` to the vehicle ``target()`` names and waits for
    their COMMAND_ACK (fed by :meth:`on_command_ack` under ``cond``)."""

    def __init__(self, transport: Transport, state: VehicleState, cond: threading.Condition,
                 target: Callable[[], tuple[int, int]], stats: Counter[str]) -> None:
        self.transport = transport
        self.state = state
        self._cond = cond
        self._target = target
        self.stats = stats
        self._acks: deque[tuple[float, int, int]] = deque(maxlen=256)  # (wall, cmd, result)

    def on_command_ack(self, m: Any) -> None:
        """COMMAND_ACK handler (called under ``cond``): answers addressed to us."""
        if getattr(m, "target_system", 0) in (0, self.transport.sysid):
            self._acks.append((time.monotonic(), int(m.command), int(m.result)))

    def command_long(self, command: int, *params: float, retries: int = DEFAULT_RETRIES,
                     timeout_s: float = DEFAULT_TIMEOUT_S, require_accepted: bool = False
                     ) -> int:
        """Send COMMAND_LONG until its COMMAND_ACK; returns the MAV_RESULT.

        Raises :class:`CommandError` after ``retries`` unanswered tries (or, with
        ``require_accepted``, when the result is not MAV_RESULT_ACCEPTED)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError("COMMAND_LONG takes at most 7 parameters")
        ts, tc = self._target()

        def send(conf: int) -> None:
            self.transport.send(lambda m: m.command_long_send(ts, tc, command, conf, *p))

        return self._with_ack(command, send, (retries, timeout_s), require_accepted)

    def set_mode(self, mode: str | int, *, via: str = "command", retries: int = DEFAULT_RETRIES,
                 timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        """Change flight mode (ArduCopter custom_mode name or number) and wait for the
        acknowledgement; ``via="command"`` sends COMMAND_LONG MAV_CMD_DO_SET_MODE,
        ``via="set_mode"`` the SET_MODE message (acknowledged with COMMAND_ACK command 11,
        as ArduPilot does). Raises :class:`CommandError` unless accepted."""
        number = self.mode_number(mode)
        flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if via == "command":
            self.command_long(mavlink.MAV_CMD_DO_SET_MODE, flag, number, retries=retries,
                              timeout_s=timeout_s, require_accepted=True)
        elif via == "set_mode":
            ts, _ = self._target()

            def send(_conf: int) -> None:
                self.transport.send(lambda m: m.set_mode_send(ts, flag, number))

            self._with_ack(mavlink.MAVLINK_MSG_ID_SET_MODE, send, (retries, timeout_s), True)
        else:
            raise ValueError("via must be 'command' or 'set_mode'")
        with self._cond:  # accepted: believe it until the next HEARTBEAT says otherwise
            self.state.custom_mode = number
            self.state.mode = mode_name(self.state.vehicle_type
                                        or mavlink.MAV_TYPE_HELICOPTER, number)

    def mode_number(self, mode: str | int) -> int:
        """The custom_mode number of a mode name (ArduCopter's names); InputError if none."""
        if isinstance(mode, int):
            return mode
        vt = self.state.vehicle_type if self.state.vehicle_type is not None \
            else mavlink.MAV_TYPE_HELICOPTER
        mapping = mavutil.mode_mapping_byname(vt) or mavutil.mode_mapping_acm
        try:
            return int(mapping[mode.upper()])
        except KeyError:
            raise InputError(f"unknown flight mode {mode!r}") from None

    def send_position_target(self, x_east: float, y_north: float, alt_m: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, position only) to world (x east,
        y north) at ``alt_m`` above home — fire-and-forget."""
        ts, tc = self._target()
        tb = int(self.state.sim_time_ms or 0) & 0xFFFFFFFF
        self.transport.send(lambda m: m.set_position_target_local_ned_send(
            tb, ts, tc, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK, float(y_north),
            float(x_east), -float(alt_m), 0, 0, 0, 0, 0, 0, 0, 0))
        self.stats["tx_setpoint"] += 1

    def _with_ack(self, command: int, send: Callable[[int], None],
                  tries: tuple[int, float], require_accepted: bool) -> int:
        retries, timeout_s = tries
        if retries < 1 or not timeout_s > 0:
            raise ValueError("retries must be >= 1 and timeout_s > 0")
        name = command_name(command)
        for attempt in range(retries):
            t_sent = time.monotonic()
            send(attempt)
            self.stats["commands_sent"] += 1
            if attempt:
                self.stats["command_retries"] += 1
            result = self._wait_ack(command, t_sent, timeout_s)
            if result is not None:
                if require_accepted and result != mavlink.MAV_RESULT_ACCEPTED:
                    raise CommandError(f"{name}: vehicle answered {result_name(result)}",
                                       command, result)
                return result
        self.stats["commands_unanswered"] += 1
        raise CommandError(f"{name}: no COMMAND_ACK after {retries} tries "
                           f"({timeout_s:g} s each) on {self.transport.url}", command, None)

    def _wait_ack(self, command: int, since: float, timeout_s: float) -> int | None:
        end = since + timeout_s
        with self._cond:
            while True:
                for wall, cmd, result in reversed(self._acks):
                    if wall < since:
                        break
                    if cmd == command:
                        return result
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

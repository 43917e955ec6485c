"""The vehicle's command handlers: COMMAND_LONG, COMMAND_INT and SET_MODE, each answered
with COMMAND_ACK (ArduCopter semantics).

Commands are looked up in a table from MAV_CMD to handler (:attr:`Commands.table`); an
unknown command is MAV_RESULT_UNSUPPORTED. SET_MODE is acknowledged with COMMAND_ACK command
11 (its message id), as ArduPilot does. Messages a command asks for (HOME_POSITION,
MAV_CMD_REQUEST_MESSAGE) go out after its COMMAND_ACK. A command rejected for its signature
is answered MAV_RESULT_DENIED.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from firmware_sim.heli.context import HeliContext
from firmware_sim.heli.failsafe import GcsFailsafe
from firmware_sim.heli.guidance import Guidance
from firmware_sim.heli.telemetry import Telemetry
from firmware_sim.heli.vehicle import ACCEPTED, DENIED, FORCE_MAGIC, LAND, RTL, UNSUPPORTED
from kestrel.mavlink import events
from kestrel.mavlink.dialect import mavlink

#: a command handler: (param1..param7, the message) → MAV_RESULT
CommandHandler = Callable[[list[float], Any], int]


class Commands:
    """Runs commands on ``ctx.vehicle``; ``telemetry`` serves message requests,
    ``guidance`` DO_REPOSITION, ``failsafe`` learns of mode changes."""

    def __init__(self, ctx: HeliContext, telemetry: Telemetry, guidance: Guidance,
                 failsafe: GcsFailsafe) -> None:
        self.ctx = ctx
        self.telemetry = telemetry
        self.guidance = guidance
        self.failsafe = failsafe
        self._deferred: list[Callable[[], None]] = []
        self.table: dict[int, CommandHandler] = {
            mavlink.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mavlink.MAV_CMD_NAV_TAKEOFF: lambda p, _m: ctx.vehicle.takeoff(float(p[6])),
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda _p, _m: self.set_mode(RTL),
            mavlink.MAV_CMD_NAV_LAND: lambda _p, _m: self.set_mode(LAND),
            mavlink.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._get_home_position,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._autopilot_capabilities,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                lambda p, _m: telemetry.set_interval(int(p[0]), float(p[1])),
        }

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        """Message type → handler, for the vehicle's dispatch table."""
        return {"COMMAND_LONG": self.on_command_long, "COMMAND_INT": self.on_command_int,
                "SET_MODE": self.on_set_mode}

    # -- messages --------------------------------------------------------------------------
    def on_command_long(self, msg: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
             msg.param7]
        self.ack(msg.command, self.run(msg.command, p, msg), msg)
        self._run_deferred()

    def on_command_int(self, msg: Any) -> None:
        if msg.command == mavlink.MAV_CMD_DO_REPOSITION:  # only as COMMAND_INT, as ArduPilot
            result = self.guidance.reposition(msg)
        else:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
            result = self.run(msg.command, p, msg)
        self.ack(msg.command, result, msg)
        self._run_deferred()

    def on_set_mode(self, msg: Any) -> None:
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = UNSUPPORTED
        else:
            result = self.set_mode(int(msg.custom_mode))
        self.ack(mavlink.MAVLINK_MSG_ID_SET_MODE, result, msg)

    def on_rejected(self, msg: Any) -> None:
        """A message rejected for its signature: a command addressed to us is DENIED; the
        ground station is told how many were rejected (first, then every 50th)."""
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and self.ctx.addressed_to_us(msg):
            self.ack(msg.command, DENIED, msg)
        stats = self.ctx.stats
        n = stats["rejected_badsig"] + stats["rejected_unsigned"]
        if n == 1 or n % 50 == 0:
            self.ctx.texts.put(events.REJECTED_UNSIGNED(count=n),
                               events.REJECTED_UNSIGNED.severity)

    def ack(self, command: int, result: int, msg: Any) -> None:
        self.ctx.mav.command_ack_send(command, result, 0, 0, msg.get_srcSystem(),
                                      msg.get_srcComponent())
        self.ctx.stats[f"ack_{result}"] += 1

    # -- commands --------------------------------------------------------------------------
    def run(self, command: int, p: list[float], msg: Any) -> int:
        """Run ``command`` with parameters ``p``; its MAV_RESULT."""
        handler = self.table.get(command)
        return UNSUPPORTED if handler is None else handler(p, msg)

    def set_mode(self, mode: int) -> int:
        result = self.ctx.vehicle.set_mode(mode)
        if result == ACCEPTED:
            self.failsafe.mode_accepted(mode)
        return result

    def _do_set_mode(self, p: list[float], _msg: Any) -> int:
        if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED
        return self.set_mode(int(p[1]))

    def _arm_disarm(self, p: list[float], _msg: Any) -> int:
        return self.ctx.vehicle.arm(p[0] > 0.5, force=int(p[1]) == FORCE_MAGIC)

    def _change_speed(self, p: list[float], _msg: Any) -> int:
        ok = p[1] > 0 and self.ctx.params.set("WPNAV_SPEED", p[1] * 100.0)
        self.ctx.vehicle.apply_params()
        return ACCEPTED if ok else DENIED

    def _get_home_position(self, _p: list[float], _msg: Any) -> int:
        self._deferred.append(lambda: self.telemetry.send("HOME_POSITION"))
        return ACCEPTED

    def _request_message(self, p: list[float], _msg: Any) -> int:
        msgid = int(p[0])
        if not self.telemetry.can_send(msgid):
            return UNSUPPORTED
        self._deferred.append(lambda: self.telemetry.send_id(msgid))
        return ACCEPTED

    def _autopilot_capabilities(self, _p: list[float], _msg: Any) -> int:
        self._deferred.append(lambda: self.telemetry.send("AUTOPILOT_VERSION"))
        return ACCEPTED

    def _run_deferred(self) -> None:
        """Messages a command asked for go out after its COMMAND_ACK."""
        pending, self._deferred = self._deferred, []
        for fn in pending:
            fn()

"""The parameter protocol and a minimal MAVFTP, so ground stations load the vehicle quickly.

Parameters: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET over the
:class:`~firmware_sim.heli.params.ParamStore` (values REAL32); an out-of-range PARAM_SET is
refused with a STATUSTEXT warning and answered with the unchanged value. MAVFTP: every
request is answered NAK ``UnknownCommand``, so MAVProxy and QGroundControl fall back to the
parameter protocol at once instead of timing out.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from firmware_sim.heli.context import HeliContext
from kestrel.mavlink import events
from kestrel.mavlink.dialect import as_text, mavlink

FTP_NAK, FTP_ACK = 129, 128
FTP_ERR_UNKNOWN_COMMAND = 7


class Microservices:
    """Parameter and file-transfer handlers on ``ctx.params``."""

    def __init__(self, ctx: HeliContext) -> None:
        self.ctx = ctx

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        """Message type → handler, for the vehicle's dispatch table."""
        return {"PARAM_REQUEST_LIST": self._param_request_list,
                "PARAM_REQUEST_READ": self._param_request_read,
                "PARAM_SET": self._param_set,
                "FILE_TRANSFER_PROTOCOL": self._file_transfer_protocol}

    def _param_request_list(self, _msg: Any) -> None:
        for i, name in enumerate(self.ctx.params.names):
            self._send_param(name, i)

    def _param_request_read(self, msg: Any) -> None:
        params = self.ctx.params
        names = params.names
        name = as_text(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(names[msg.param_index], msg.param_index)
        elif name in params:
            self._send_param(name, names.index(name))

    def _param_set(self, msg: Any) -> None:
        ctx = self.ctx
        name = as_text(msg.param_id)
        if name not in ctx.params:
            ctx.stats["param_unknown"] += 1
            return
        if not ctx.params.set(name, float(msg.param_value)):
            ctx.stats["param_rejected"] += 1
            ctx.texts.put(events.PARAM_REJECTED(name=name), events.PARAM_REJECTED.severity)
        ctx.vehicle.apply_params()
        self._send_param(name, ctx.params.names.index(name))

    def _send_param(self, name: str, index: int) -> None:
        params = self.ctx.params
        self.ctx.mav.param_value_send(name.encode(), float(params[name]),
                                      mavlink.MAV_PARAM_TYPE_REAL32, len(params.names), index)

    def _file_transfer_protocol(self, msg: Any) -> None:
        payload = bytes(msg.payload)
        if len(payload) < 12:
            self.ctx.stats["ftp_malformed"] += 1
            return
        seq, session, opcode = struct.unpack_from("<HBB", payload, 0)
        if opcode in (FTP_ACK, FTP_NAK):
            return
        reply = bytearray(251)
        struct.pack_into("<HBBBBBBI", reply, 0, (seq + 1) & 0xFFFF, session, FTP_NAK, 1,
                         opcode, 0, 0, 0)
        reply[12] = FTP_ERR_UNKNOWN_COMMAND
        self.ctx.stats["ftp_nak"] += 1
        self.ctx.mav.file_transfer_protocol_send(0, msg.get_srcSystem(),
                                                 msg.get_srcComponent(), list(reply))

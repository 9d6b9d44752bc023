"""The Modbus server's connection handler: a malformed request is answered or dropped quietly.

pymodbus 3.16 handles most bad requests itself, but not quietly, and not all of them: a wrong
protocol id or unit id is logged as an error followed by a hex dump of the last 20 frames; a
PDU its decoder rejects with a plain ``ModbusException`` (a Write File Record whose record
length is odd) escapes ``data_received``, so asyncio logs a traceback and drops the
connection; a request its datastore code cannot serve (a Diagnostics "change ASCII delimiter"
with two words of data) is logged with a traceback; a response it cannot encode is lost without
an answer. A PLC, a port scanner or a broken gateway can send any of these every poll.

:class:`GuardedTcpServer` gives each connection a :class:`GuardedHandler` instead, which frames
the MBAP header itself, hands pymodbus one whole frame at a time, and turns every failure into
a Modbus exception answer (or, when the stream cannot be framed, a closed connection), logging
one warning line per peer at most every :data:`WARN_INTERVAL_S` seconds.
"""

from __future__ import annotations

import logging
import struct
import time
from collections import OrderedDict

from pymodbus.constants import ExcCodes
from pymodbus.exceptions import NoSuchIdException
from pymodbus.pdu import ExceptionResponse
from pymodbus.server import ModbusTcpServer
from pymodbus.server.requesthandler import ServerRequestHandler

from dropwatch.api import error_text

log = logging.getLogger("dropwatch_plugins.modbus.server")

MBAP = struct.Struct(">HHHB")  # transaction id, protocol id, length (unit + PDU), unit id
MAX_LENGTH = 254  # the unit id and a PDU of at most 253 bytes (Modbus TCP's 260-byte ADU)
WARN_INTERVAL_S = 60.0  # one warning line per peer in this time, however many bad requests
MAX_PEERS = 256  # peers whose warning times are remembered (a scan of many addresses)


class PeerWarnings:
    """Rate-limits the warning lines of bad requests: per peer host, the first at once, then at
    most one per ``interval_s`` saying how many were not logged in between."""

    def __init__(self, interval_s: float = WARN_INTERVAL_S) -> None:
        self.interval_s = interval_s
        self._peers: OrderedDict[str, tuple[float, int]] = OrderedDict()  # last time, unlogged

    def warn(self, peer: str, what: str) -> None:
        now = time.monotonic()
        last, unlogged = self._peers.pop(peer, (None, 0))
        if last is not None and now - last < self.interval_s:
            self._peers[peer] = (last, unlogged + 1)
            return
        more = f" ({unlogged} more since the last warning)" if unlogged else ""
        log.warning("Modbus server: bad request from %s: %s%s", peer, what, more)
        self._peers[peer] = (now, 0)
        while len(self._peers) > MAX_PEERS:
            self._peers.popitem(last=False)


class GuardedHandler(ServerRequestHandler):
    """pymodbus's per-connection handler, fed one complete, well-framed MBAP frame at a time."""

    def _peer(self) -> str:
        name = self.transport.get_extra_info("peername") if self.transport else None
        return str(name[0]) if name else "an unknown peer"

    def _warn(self, what: str) -> None:
        self.server.peer_warnings.warn(self._peer(), what)

    def _answer(self, function_code: int, code: ExcCodes, unit: int, tid: int) -> None:
        if self.transport is not None:  # the peer may have gone before its answer
            self.server_send(ExceptionResponse(function_code & 0x7F, code, unit, tid), None)

    def callback_data(self, data: bytes, addr: tuple | None = None) -> int:
        used = 0
        while len(data) - used >= MBAP.size:
            tid, protocol, length, unit = MBAP.unpack_from(data, used)
            if protocol != 0 or length > MAX_LENGTH:
                # no frame boundary can be trusted after this: not a Modbus TCP client
                self._warn(f"protocol id {protocol}, length {length} (Modbus TCP: protocol id "
                           f"0, length 2..{MAX_LENGTH}); connection closed")
                self.transport.close()
                return len(data)
            end = used + 6 + length
            if len(data) < end:
                break  # the rest of the frame is still on its way
            frame, used = data[used:end], end
            if length < 2:
                self._warn(f"frame of transaction {tid} has no function code; dropped")
                continue
            try:
                super().callback_data(frame, addr)
            except Exception as exc:  # pymodbus's decoder raised what its handler does not catch
                self._warn(f"function {frame[7]} not decodable ({error_text(exc)}); answered "
                           "ILLEGAL_VALUE")
                self._answer(frame[7], ExcCodes.ILLEGAL_VALUE, unit, tid)
        return used

    async def handle_request(self, pdu, addr: tuple | None = None) -> None:
        fc, unit, tid = pdu.function_code, pdu.dev_id, pdu.transaction_id
        try:
            response = await pdu.datastore_update(self.server.context, unit)
            response.transaction_id, response.dev_id = tid, unit
            self.framer.buildFrame(response)  # raises now if pymodbus cannot encode it
        except NoSuchIdException:
            self._warn(f"unit {unit} is not served here; answered GATEWAY_NO_RESPONSE")
            self._answer(fc, ExcCodes.GATEWAY_NO_RESPONSE, unit, tid)
        except Exception as exc:  # pymodbus's own code failed on this request
            self._warn(f"function {fc} failed in pymodbus ({error_text(exc)}); answered "
                       "DEVICE_FAILURE")
            self._answer(fc, ExcCodes.DEVICE_FAILURE, unit, tid)
        else:
            if self.transport is not None:
                self.server_send(response, addr)


class GuardedTcpServer(ModbusTcpServer):
    """``ModbusTcpServer`` whose connections are handled by :class:`GuardedHandler`."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.peer_warnings = PeerWarnings()

    def callback_new_connection(self):
        return GuardedHandler(self, self.trace_packet, self.trace_pdu, self.trace_connect)

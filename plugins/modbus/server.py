"""The ``modbus_server`` alarm: dropwatch as a Modbus TCP server (slave) a PLC polls.

pymodbus 3.16's server runs on asyncio; it gets a thread and an event loop of its own here, so
``deliver`` and ``observe`` (called on dropwatch's threads) only ever touch the lock-protected
:class:`RegisterImage`, and the server copies a snapshot of it into its datastore on every read
through the SimDevice ``action`` callback — the 3.16 way to serve live values (the
ModbusServerContext/ModbusDeviceContext datastores are deprecated there). Each connection is
handled by :mod:`.guard`'s handler, so a malformed request gets a Modbus exception answer (or
its connection is closed) and one rate-limited warning line, never a traceback or a hex dump.
"""

from __future__ import annotations

import asyncio
import logging
import threading

from pydantic import Field
from pymodbus.constants import ExcCodes
from pymodbus.simulator import DataType, SimData, SimDevice

from dropwatch.api import CycleRecord, Event, EventKind, RigContext, Settings

from . import regmap
from .guard import GuardedTcpServer
from .words import U16, WordOrder

log = logging.getLogger(__name__)

COIL_ACK = 0  # coil the PLC sets to acknowledge every alarm
START_TIMEOUT_S = 5.0


class ModbusServerSettings(Settings):
    host: str = Field("127.0.0.1", description="Interface to listen on. 127.0.0.1: this "
                      "machine only; 0.0.0.0 exposes the server to every network the machine is "
                      "on (Modbus has no authentication: firewall it).")
    port: int = Field(5020, ge=0, le=65535, description="TCP port. 502 is the Modbus standard "
                      "but needs root (or CAP_NET_BIND_SERVICE); 0 picks a free port.")
    unit_id: int = Field(1, ge=0, le=255, description="Modbus unit (slave) id the server answers; "
                         "0 answers every unit id.")
    word_order: WordOrder = Field("big", description="Register order of 32-bit values: big = "
                                  "ABCD (high word first), little = CDAB. Bytes within a "
                                  "register are always big-endian.")
    events: list[EventKind] = Field(list(regmap.ALARM_BITS), description="Event kinds that set "
                                    "their alarm bit and count; other kinds are ignored.")
    measurements: bool = Field(True, description="Update position, velocity, counts, landing "
                               "error, flight time, volume and diameter from every monitoring "
                               "cycle (observe).")
    acknowledge: bool = Field(True, description="Let the PLC clear alarm bits (holding register "
                              "2 or coil 0); false makes both read-only.")
    heartbeat_s: float = Field(1.0, gt=0.0, description="Period of the heartbeat counter "
                               "(holding register 3), s.")
    stale_after_s: float = Field(5.0, gt=0.0, description="The running status bit clears when "
                                 "no event or measurement arrived for this long, s.")


def _device(unit_id: int, acknowledge: bool, action, size: int = regmap.SIZE) -> SimDevice:
    """Separate blocks per table (the tuple form), so coil and discrete-input numbers are bit
    numbers and the input registers can mirror the holding registers."""
    regs = lambda address, n, readonly=True: SimData(  # noqa: E731
        address, values=[0] * n, datatype=DataType.REGISTERS, readonly=readonly)
    holding = [regs(0, regmap.ACK), regs(regmap.ACK, 1, readonly=not acknowledge),
               regs(regmap.ACK + 1, size - regmap.ACK - 1)]
    coils = [SimData(0, count=16, values=False, datatype=DataType.BITS)]
    inputs = [SimData(0, count=32, values=False, datatype=DataType.BITS)]
    return SimDevice(unit_id, simdata=(coils, inputs, holding, [regs(0, size)]),
                     action=action)


class ModbusServerAlarm:
    def __init__(self, settings: ModbusServerSettings, context: RigContext | None = None) -> None:
        self.settings = settings
        self.image = regmap.RegisterImage(settings.word_order, settings.events,
                                          settings.stale_after_s,
                                          head=getattr(context, "head", None))
        self.port: int | None = None  # the bound port, once listening (settings.port may be 0)
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"modbus-server-{settings.port}")
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            raise TimeoutError(f"Modbus server on {settings.host}:{settings.port} did not start "
                               f"within {START_TIMEOUT_S:g} s")
        if self._error is not None:
            raise OSError(f"cannot listen on {settings.host}:{settings.port}: "
                          f"{self._error}") from self._error

    # --- dropwatch's side (delivery thread and loop thread) ---

    def deliver(self, event: Event) -> None:
        self.image.apply_event(event)  # local: cannot fail, so never asks for a retry

    def observe(self, record: CycleRecord) -> None:
        if self.settings.measurements:
            self.image.apply_record(record)

    def close(self) -> None:
        """Stop listening, drop the PLC's connections and free the port; idempotent."""
        if self._loop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(START_TIMEOUT_S)

    # --- the server thread ---

    def _run(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # surfaced by the constructor if it happens at start
            self._error = exc
            if self._ready.is_set():
                log.exception("Modbus server on port %s stopped", self.port)
        finally:
            self._ready.set()

    async def _serve(self) -> None:
        s = self.settings
        # one whole frame at a time; malformed requests answered quietly (guard.py)
        server = GuardedTcpServer(_device(s.unit_id, s.acknowledge, self._action,
                                          self.image.register_count),
                                 address=(s.host, s.port))
        await server.serve_forever(background=True)  # raises if it cannot listen
        try:
            self.port = server.transport.sockets[0].getsockname()[1]
            self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
            self._ready.set()
            log.info("Modbus server listening on %s:%d (unit %d)", s.host, self.port, s.unit_id)
            while not self._stop.is_set():
                try:
                    await asyncio.wait_for(self._stop.wait(), s.heartbeat_s)
                except asyncio.TimeoutError:
                    self.image.tick()
        finally:
            await server.shutdown()

    async def _action(self, function_code: int, start_address: int, address: int, count: int,
                      registers: list[int], set_values) -> ExcCodes | None:
        """Called by pymodbus for every request, after it validated the addresses, with the
        table's registers to modify in place. Reads get a fresh snapshot; writes are looked at
        for an acknowledgement and otherwise left to pymodbus (so a write's echo is what the PLC
        wrote; the next read shows the image again)."""
        if set_values is None:
            if function_code in (3, 4, 23):
                registers[:self.image.register_count] = self.image.registers()
            elif function_code == 2:
                registers[:2] = self.image.bits()
            elif function_code == 1:
                registers[0] = 0  # the acknowledge coil always reads back 0
            return None
        if function_code in (5, 15):  # coils: bit addresses
            if not self.settings.acknowledge:
                return ExcCodes.ILLEGAL_ADDRESS
            if address <= COIL_ACK < address + len(set_values) and set_values[COIL_ACK - address]:
                self.image.acknowledge(U16)
        elif function_code in (6, 16, 23) and address <= regmap.ACK < address + len(set_values):
            self.image.acknowledge(int(set_values[regmap.ACK - address]))
        return None

"""The ``modbus_client`` alarm: dropwatch as a Modbus TCP client (master) writing into a PLC.

For each event of a configured kind it sets the kind's coil, writes the event's registers
(correction steps of the head and the drive voltage, cycle, kind) and, last, increments the
``sequence`` register: the PLC acts when ``sequence`` changes, and by then everything else of
that event is in place. The core retries ``deliver`` until it succeeds, so a retry of one event
reuses its sequence number, and after a reconnect the count resumes from what the PLC holds: a
PLC never sees one event twice as two, nor a restart of dropwatch as no change.
"""

from __future__ import annotations

import logging
from typing import Annotated, Literal

from pydantic import Field, model_validator
from pymodbus.client import ModbusTcpClient
from pymodbus.exceptions import ModbusException

from dropwatch.api import (CorrectionCommand, CorrectionSpec, Event, EventKind, RigContext,
                           Settings, TargetRefused)

from .regmap import ALARM_BITS
from .words import U16, WordOrder, f32, u32, width

log = logging.getLogger(__name__)

Address = Annotated[int, Field(ge=0, le=65535)]
RegisterName = Literal["sequence", "kind", "cycle", "correction_dx_um", "correction_dy_um",
                       "correction_dz_um", "correction_d_drive_V"]
KINDS: dict[str, str] = {"sequence": "u16", "kind": "u16", "cycle": "u32",
                         "correction_dx_um": "f32", "correction_dy_um": "f32",
                         "correction_dz_um": "f32", "correction_d_drive_V": "f32"}
CORRECTIONS = {"correction_dx_um": "dx_um", "correction_dy_um": "dy_um",
               "correction_dz_um": "dz_um", "correction_d_drive_V": "d_drive_V"}


class PlcError(ConnectionError):
    """The PLC cannot be reached (no connection within the timeout); the message names it."""


class PlcRefused(TargetRefused):
    """The PLC answered with a Modbus exception (a wrong address, a register it protects):
    sending the same request again cannot succeed, so the event is parked, not retried."""


class ModbusClientSettings(Settings):
    host: str = Field(description="The PLC's address (host name or IP).")
    port: int = Field(502, ge=1, le=65535, description="The PLC's Modbus TCP port.")
    unit_id: int = Field(1, ge=0, le=255, description="Unit (slave) id of the requests.")
    timeout_s: float = Field(2.0, gt=0.0, description="Longest wait to connect and for each "
                             "reply, s; a deliver fails (and is retried) after it.")
    word_order: WordOrder = Field("big", description="Register order of 32-bit values: big = "
                                  "ABCD, little = CDAB.")
    events: list[EventKind] = Field(list(ALARM_BITS), description="Event kinds written to the "
                                    "PLC; other kinds are ignored.")
    coils: dict[EventKind, Address] = Field({}, description="Coil set to 1 on an event of the "
                                            "kind (the PLC resets it), e.g. {out_of_tolerance: "
                                            "0}; kinds may share a coil.")
    registers: dict[RegisterName, Address] = Field({}, description="Holding register (first of "
                                                   "two for 32-bit values) of each value: "
                                                   "sequence, kind, cycle, correction_d?_um (µm), "
                                                   "correction_d_drive_V (V); values not listed "
                                                   "are not written.")

    max_step_um: float = Field(5.0, gt=0, description="Largest correction step written per "
                               "axis, µm (when correction registers are configured).")
    max_offset_um: float = Field(100.0, gt=0, description="Largest running correction per "
                                 "axis, µm.")
    max_drive_step_V: float = Field(1.0, gt=0, description="Largest drive-voltage step, V.")
    max_drive_offset_V: float = Field(5.0, gt=0, description="Largest running drive-voltage "
                                      "change, V.")

    @model_validator(mode="after")
    def _head_axes_together(self):
        # a head step counted on an axis whose register is missing would never reach the PLC
        have = [r in self.registers for r in ("correction_dx_um", "correction_dy_um")]
        if any(have) and not all(have):
            raise ValueError("registers: correction_dx_um and correction_dy_um go together "
                             "(a correction has both); give both or neither")
        return self

    @model_validator(mode="after")
    def _no_overlap(self):
        taken: dict[int, str] = {}
        for name, address in self.registers.items():
            for a in range(address, address + width(KINDS[name])):
                if a in taken:
                    raise ValueError(f"registers: {name} at {address} overlaps {taken[a]}")
                if a > 65535:
                    raise ValueError(f"registers: {name} at {address} runs past 65535")
                taken[a] = name
        return self


class ModbusClientAlarm:
    def __init__(self, settings: ModbusClientSettings, context: RigContext | None = None) -> None:
        self.settings = s = settings
        self._where = f"PLC {s.host}:{s.port} unit {s.unit_id}"
        # retries=0: one bounded attempt per request; the core's outbox does the retrying.
        self._client = ModbusTcpClient(s.host, port=s.port, timeout=s.timeout_s, retries=0,
                                       name="dropwatch-plc")
        # A PLC that gets correction registers applies the steps: a correction target whose
        # sequence register lets the PLC skip a repeat, so a retry is safe.
        head = "correction_dx_um" in s.registers  # with dy: checked with the settings
        drive = "correction_d_drive_V" in s.registers
        self.correction_spec = None
        if EventKind.CORRECTION in s.events and (head or drive):
            self.correction_spec = CorrectionSpec(
                mode="relative", head=head, drive=drive, max_step_um=s.max_step_um,
                max_offset_um=s.max_offset_um, max_drive_step_V=s.max_drive_step_V,
                max_drive_offset_V=s.max_drive_offset_V,
                # the PLC acts once per sequence change, and a retry in this run reuses the
                # number; after a restart the number would be new: a doubt is parked then
                dedupes_in_run="sequence" in s.registers)
        self._sequence: int | None = None  # what the PLC's sequence register holds
        # (identity, sequence number) of the latest event: its retries and redeliveries reuse it
        self._pending: tuple[object, int] | None = None

    def deliver(self, event: Event) -> None:
        if event.kind not in self.settings.events or (
                event.kind is EventKind.CORRECTION and self.correction_spec is not None):
            return
        self._write(event)

    def apply_correction(self, command: CorrectionCommand) -> None:
        """A correction the core planned: its step in the correction registers, the sequence
        last (the PLC acts on its change; a retry of this command reuses its number)."""
        details = {"event_id": f"correction-{command.seq}", "dx_um": command.step_um[0],
                   "dy_um": command.step_um[1], "dz_um": command.step_um[2],
                   "d_drive_V": command.d_drive_V}
        self._write(Event(EventKind.CORRECTION, command.cycle, 0.0, "", details))

    def _write(self, event: Event) -> None:
        try:
            self._connect()
            number = self._number(event)
            for address in sorted({a for k, a in self.settings.coils.items() if k is event.kind}):
                self._check(self._client.write_coil(address, True,
                                                    device_id=self.settings.unit_id),
                            f"coil {address}")
            for address, words in self._blocks(event, number):
                self._check(self._client.write_registers(address, words,
                                                         device_id=self.settings.unit_id),
                            f"holding registers {address}–{address + len(words) - 1}")
        except (PlcError, PlcRefused):
            raise
        except (ModbusException, OSError) as exc:  # the link broke mid-request
            self._client.close()  # a half-dead socket must not serve the retry
            raise ConnectionError(f"{self._where}: {exc}") from exc
        self._sequence = number  # _pending stays: a redelivery of this event rewrites it

    def _connect(self) -> None:
        if self._client.connected:
            return
        if not self._client.connect():
            raise PlcError(f"{self._where}: cannot connect within {self.settings.timeout_s:g} s")
        address = self.settings.registers.get("sequence")
        if address is not None:  # resume from the PLC's count, not from 0
            try:
                reply = self._check(self._client.read_holding_registers(
                    address, count=1, device_id=self.settings.unit_id),
                    f"holding register {address}")
            except PlcRefused:
                self._client.close()  # read it again on the next connect
                raise
            self._sequence = reply.registers[0]
        log.info("%s: connected", self._where)

    def _number(self, event: Event) -> int:
        """This event's sequence number: the one it already got if this is a retry or a
        redelivery (at-least-once), so the PLC sees the sequence change once per event."""
        identity = event.details.get("event_id") or repr(event.to_dict())
        if self._pending is None or self._pending[0] != identity:
            self._pending = (identity, ((self._sequence or 0) + 1) & U16)
        return self._pending[1]

    def _blocks(self, event: Event, number: int) -> list[tuple[int, list[int]]]:
        """(address, words) writes: adjacent values merged into one request (written together),
        the sequence register alone and last."""
        values: dict[str, float | int] = {"kind": ALARM_BITS.index(event.kind) + 1,
                                          "cycle": event.cycle}
        if event.kind is EventKind.CORRECTION:
            values |= {r: float(event.details.get(d, 0.0)) for r, d in CORRECTIONS.items()}
        order = self.settings.word_order
        words: dict[int, int] = {}
        for name, value in values.items():
            if (address := self.settings.registers.get(name)) is None:
                continue
            kind = KINDS[name]
            encoded = [int(value) & U16] if kind == "u16" else (
                u32(value, order) if kind == "u32" else f32(value, order))
            words.update(zip(range(address, address + len(encoded)), encoded))
        blocks: list[tuple[int, list[int]]] = []
        for address in sorted(words):
            if blocks and blocks[-1][0] + len(blocks[-1][1]) == address:
                blocks[-1][1].append(words[address])
            else:
                blocks.append((address, [words[address]]))
        if (address := self.settings.registers.get("sequence")) is not None:
            blocks.append((address, [number]))
        return blocks

    def _check(self, reply, what: str):
        if reply.isError():
            raise PlcRefused(f"{self._where} refused the access to {what}: Modbus exception "
                           f"{getattr(reply, 'exception_code', '?')}")
        return reply

    def close(self) -> None:
        self._client.close()

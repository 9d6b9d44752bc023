"""The register map the ``modbus_server`` alarm serves, and the state behind it.

Addresses are 0-based protocol (PDU) addresses; a PLC manual or mbpoll's ``-r`` numbers them from
1 (holding register 0 is reference 1, or 40001). The same 77 registers are served as holding
registers (function 3) and mirrored as input registers (function 4); only ``ACK`` is writable
(holding register, functions 6/16). docs/plugins/modbus.md is the user's copy of this table:
change both together, and bump ``LAYOUT_VERSION`` when an address moves. Registers added after
the end move nothing, so they keep the version: a PLC program written for the 49 registers of
version 1 reads the same values at the same addresses. On a rig with a head of many nozzles the
head block (:mod:`.nozzle_map`: per-nozzle slots and the nozzle-status bitmap) follows, from 77.
"""

from __future__ import annotations

import enum
import threading
import time
from typing import Callable, Iterable

from dropwatch.api import CycleRecord, DropletStatus, Event, EventKind, RecentEvents

from . import nozzle_map
from .words import U16, U32, WordOrder, f32, u32

_NAN = float("nan")

# One alarm bit per event kind, in a fixed order a PLC program relies on: a new kind gets the
# next free bit, never an existing one (tests check every EventKind has a bit).
ALARM_BITS: tuple[EventKind, ...] = (
    EventKind.OUT_OF_TOLERANCE, EventKind.MISSING_DROPLET, EventKind.DETECTOR_FAILURE,
    EventKind.CAMERA_FAULT, EventKind.LINK_LOST, EventKind.PLUGIN_FAULT,
    EventKind.QUEUE_OVERFLOW, EventKind.CORRECTION, EventKind.PROCESS_DRIFT,
    EventKind.CORRECTION_LIMIT, EventKind.NOZZLE_FAULT, EventKind.TRIGGER_MISMATCH,
    EventKind.STORAGE_FAULT,
)
BIT = {kind: 1 << i for i, kind in enumerate(ALARM_BITS)}
# A correction is news, not an alarm. process_drift is one: a warning (the process mean moved,
# the loop is correcting it) a PLC wants to show or log; one that stops only on faults masks it.
ALARM_MASK = U16 & ~BIT[EventKind.CORRECTION]


class Status(enum.IntFlag):
    RUNNING = 1 << 0  # an event or a measurement arrived within stale_after_s
    CALIBRATED = 1 << 1  # a monitoring cycle was observed (dropwatch only monitors calibrated)
    LAST_OK = 1 << 2  # every droplet of the last observed cycle was located
    ALARM = 1 << 3  # an alarm bit other than correction is set
    POSITION_CURRENT = 1 << 4  # X/Y/Z are from the last observed cycle, not an older one
    VELOCITY_CURRENT = 1 << 5  # the velocity is from the last observed cycle
    PROCESS_CURRENT = 1 << 6  # landing error and flight time are from the last observed cycle
    SIZE_CURRENT = 1 << 7  # volume and diameter are from the last observed cycle


STATUS, ALARMS, ACK, HEARTBEAT = 0, 1, 2, 3  # uint16 each
DROPLETS, LOCATED, CYCLE, UPDATED = 4, 6, 8, 10  # uint32 each
X, Y, Z, VX, VY, VZ, SPEED, DX, DY, DZ = range(12, 32, 2)  # float32 each
COUNTERS = 32  # uint32 per alarm bit 0–7, in ALARM_BITS order: 32–47
LAYOUT = 48  # uint16 LAYOUT_VERSION
# Appended after LAYOUT so that nothing of the first 49 registers moves:
COUNTERS_HIGH = 49  # uint32 per alarm bit 8–15: 49–64 (bits no kind has yet read 0)
DRIVE = 65  # float32: the last correction's drive-voltage step, V
ERROR_X, ERROR_Y = 67, 69  # float32: landing error from the nozzle's target, µm (NaN: not known)
FLIGHT = 71  # float32: flight time to the substrate, µs (NaN: not known)
VOLUME = 73  # float32: the last sized cycle's mean droplet volume, pL (NaN: none sized yet)
DIAMETER = 75  # float32: its equivalent sphere's diameter, µm (NaN: none sized yet)
SIZE = 77
LAYOUT_VERSION = 1
SEEN_IDS = 4096  # event ids remembered to ignore the redeliveries of at-least-once delivery


def counter_address(bit: int) -> int:
    """First register of the event counter of alarm bit ``bit`` (0–15)."""
    return COUNTERS + 2 * bit if bit < 8 else COUNTERS_HIGH + 2 * (bit - 8)


def _number(value) -> float:
    """A detail as a float32 value: NaN for anything not a number (it must not stop delivery)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return _NAN


class RegisterImage:
    """What the registers say, updated from events and cycle records on dropwatch's threads and
    read as one consistent snapshot by the server thread (one lock, so a float's two registers
    never come from two different updates)."""

    def __init__(self, word_order: WordOrder, kinds: Iterable[EventKind], stale_after_s: float,
                 clock: Callable[[], float] = time.time, head=None) -> None:
        self.word_order = word_order
        # a head of many nozzles (a HeadLayout): its block after the one-nozzle map
        self.nozzles = nozzle_map.NozzleImage(head) if head is not None else None
        self.register_count = nozzle_map.size(head) if head is not None else SIZE
        self.kinds = frozenset(kinds)
        self.stale_after_s = stale_after_s
        self.clock = clock  # wall clock: the PLC compares UPDATED with its own time
        self._lock = threading.Lock()
        self._seen = RecentEvents(SEEN_IDS)
        self.alarms = self.heartbeat = self.droplets = self.located = self.cycle = 0
        self.counters = [0] * len(ALARM_BITS)
        self.updated_s: float | None = None
        self.flags = Status(0)  # the bits not derived at read time
        self.position = (0.0, 0.0, 0.0)
        self.velocity = (0.0, 0.0, 0.0, 0.0)
        self.correction = (0.0, 0.0, 0.0, 0.0)  # dx_um, dy_um, dz_um, d_drive_V
        # landing error x, y (µm) and flight time (µs): NaN until a cycle has a process sample
        self.process = (_NAN, _NAN, _NAN)
        self.size = (_NAN, _NAN)  # volume (pL), diameter (µm): NaN until a droplet is sized

    def _duplicate(self, event: Event) -> bool:
        event_id = event.details.get("event_id")
        if event_id in self._seen:
            return True
        self._seen.add(event_id)
        return False

    def apply_event(self, event: Event) -> bool:
        """Latch the event's alarm bit and count it; False if it was ignored (a kind not
        configured, or a redelivery of an event already counted)."""
        if event.kind not in self.kinds:
            return False
        with self._lock:
            if self._duplicate(event):
                return False
            self.alarms |= BIT[event.kind]
            i = ALARM_BITS.index(event.kind)
            self.counters[i] = (self.counters[i] + 1) & U32
            if event.kind is EventKind.CORRECTION:
                d = event.details
                self.correction = tuple(_number(d.get(k, 0.0))
                                        for k in ("dx_um", "dy_um", "dz_um", "d_drive_V"))
            self.updated_s = self.clock()
            return True

    def apply_record(self, record: CycleRecord) -> None:
        """Take one cycle's measurements: counts, the first-delay droplet's position (the one the
        tolerance box checks), the velocity, the process sample's landing error and flight
        time, and the mean volume and diameter of its sized droplets. Values of a cycle that did
        not measure them are kept from the last one that did, with their *_CURRENT bit
        cleared."""
        droplets = record.droplets
        ok = [d.status is DropletStatus.OK for d in droplets]
        with self._lock:
            self.droplets = (self.droplets + len(droplets)) & U32
            self.located = (self.located + sum(ok)) & U32
            self.cycle = record.cycle & U32
            flags = Status.CALIBRATED
            if droplets and all(ok):
                flags |= Status.LAST_OK
            if droplets and ok[0]:
                first = droplets[0]
                self.position = (first.x_um, first.y_um, first.z_um)
                flags |= Status.POSITION_CURRENT
            if record.velocity is not None:
                v = record.velocity
                self.velocity = (v.vx_m_s, v.vy_m_s, v.vz_m_s, v.speed_m_s)
                flags |= Status.VELOCITY_CURRENT
            if record.process is not None:  # its error stays NaN until the target is known
                p = record.process
                self.process = (p.error_x_um, p.error_y_um, p.flight_us)
                flags |= Status.PROCESS_CURRENT
            volume = record.volume_pl
            if volume == volume:  # a droplet of the cycle was sized
                self.size = (volume, record.diameter_um)
                flags |= Status.SIZE_CURRENT
            self.flags = flags
            if self.nozzles is not None:
                self.nozzles.apply(record)
            self.updated_s = self.clock()

    def acknowledge(self, mask: int) -> None:
        """The PLC clears the alarm bits set in ``mask`` (0xFFFF: all). Counters keep counting."""
        with self._lock:
            self.alarms &= ~mask & U16

    def tick(self) -> None:
        with self._lock:
            self.heartbeat = (self.heartbeat + 1) & U16

    def _status(self, now: float) -> int:
        status = self.flags
        if self.updated_s is not None and now - self.updated_s <= self.stale_after_s:
            status |= Status.RUNNING
        if self.alarms & ALARM_MASK:
            status |= Status.ALARM
        return int(status)

    def bits(self) -> tuple[int, int]:
        """(status word, alarm word), for the discrete inputs."""
        with self._lock:
            return self._status(self.clock()), self.alarms

    def registers(self) -> list[int]:
        """All ``register_count`` registers, from one consistent state."""
        o = self.word_order
        regs = [0] * self.register_count

        def put(address: int, words: list[int]) -> None:
            regs[address:address + len(words)] = words

        with self._lock:
            put(STATUS, [self._status(self.clock()), self.alarms, 0, self.heartbeat])
            for address, value in zip((DROPLETS, LOCATED, CYCLE, UPDATED),
                                      (self.droplets, self.located, self.cycle,
                                       int(self.updated_s or 0))):
                put(address, u32(value, o))
            floats = zip((X, Y, Z, VX, VY, VZ, SPEED, DX, DY, DZ, DRIVE, ERROR_X, ERROR_Y,
                          FLIGHT, VOLUME, DIAMETER),
                         (*self.position, *self.velocity, *self.correction, *self.process,
                          *self.size), strict=True)
            for address, value in floats:
                put(address, f32(value, o))
            for bit, count in enumerate(self.counters):
                put(counter_address(bit), u32(count, o))
            if self.nozzles is not None:
                self.nozzles.put(regs, o)
        regs[LAYOUT] = LAYOUT_VERSION
        return regs

"""The head block of the register map: served after the 77 registers of a rig of one nozzle
(which it moves nothing of) when the rig has a head of many nozzles (``RigContext.head``).

``HEAD_NOZZLES`` … ``FAULTY``: counts; then ``NOZZLE_SLOTS`` slots of ``SLOT_WIDTH`` registers,
one per monitored nozzle in the head's order (the first ``NOZZLE_SLOTS`` of them), each: the
nozzle's 1-based index in the head (0: an empty slot), its status bits, speed, landing error
x and y, volume; then the nozzle-status bitmap, one bit per nozzle of the head (bit ``k % 16``
of register ``BITMAP + k // 16`` for the nozzle of 0-based index ``k``: A1 is bit 0 of
``BITMAP``), set while that nozzle is monitored and jetting (its last cycle located a droplet,
and it has no nozzle_fault). A nozzle not monitored reads 0: not known to jet. The head's size
sets the bitmap's, so the map is ``BITMAP + ceil(nozzles / 16)`` registers.
docs/plugins/modbus.md is the user's copy of this table.
"""

from __future__ import annotations

import enum

from dropwatch.api import CycleRecord, HeadLayout

from .words import U16, WordOrder, f32

_NAN = float("nan")

BASE = 77  # the first register after the one-nozzle map (regmap.SIZE)
HEAD_NOZZLES, MONITORED, FAULTY = 77, 78, 79  # uint16 each
SLOTS = 80
NOZZLE_SLOTS = 64
SLOT_WIDTH = 10  # index u16, status u16, speed, error x, error y, volume: float32 each
INDEX, STATUS, SPEED, ERROR_X, ERROR_Y, VOLUME = 0, 1, 2, 4, 6, 8  # offsets in a slot
BITMAP = SLOTS + NOZZLE_SLOTS * SLOT_WIDTH  # 720


class NozzleStatus(enum.IntFlag):
    JETTING = 1 << 0  # the last cycle located a droplet of it, and it has no fault
    CLOGGED = 1 << 1  # nozzle_fault "clogged": no droplet in clog_cycles cycles in a row
    MISSING = 1 << 2  # nozzle_fault "missing": misses too many droplets over the window
    VELOCITY_CURRENT = 1 << 3  # speed is from the last cycle
    PROCESS_CURRENT = 1 << 4  # landing error is from the last cycle
    SIZE_CURRENT = 1 << 5  # volume is from the last cycle


FAULT_BITS = {"clogged": NozzleStatus.CLOGGED, "missing": NozzleStatus.MISSING}


def slot_address(slot: int) -> int:
    """First register of monitored nozzle ``slot`` (0-based)."""
    return SLOTS + SLOT_WIDTH * slot


def size(layout: HeadLayout) -> int:
    """Registers of the whole map on a rig with this head."""
    return BITMAP + (len(layout) + 15) // 16


class NozzleImage:
    """The head block's state; guarded by the RegisterImage's lock."""

    def __init__(self, layout: HeadLayout) -> None:
        self.layout = layout
        self.monitored: list[str] = []
        # per monitored nozzle: [status, speed, error x, error y, volume], values kept from
        # the last cycle that measured them
        self.slots: dict[str, list] = {}

    def apply(self, record: CycleRecord) -> None:
        if not record.nozzles:
            return
        fresh = [c.nozzle for c in record.nozzles
                 if c.nozzle in self.layout and c.nozzle not in self.slots]
        if fresh:  # a pattern fires some nozzles a cycle: the slots follow the head's order
            self.monitored = sorted({*self.monitored, *fresh}, key=self.layout.index)
        for c in record.nozzles:
            if c.nozzle not in self.layout:
                continue
            slot = self.slots.setdefault(c.nozzle, [0, _NAN, _NAN, _NAN, _NAN])
            status = NozzleStatus(0)
            if c.jetting:
                status |= NozzleStatus.JETTING
            status |= FAULT_BITS.get(c.fault, NozzleStatus(0))
            if c.velocity is not None:
                slot[1] = c.velocity.speed_m_s
                status |= NozzleStatus.VELOCITY_CURRENT
            if c.process is not None and c.process.landed:
                slot[2], slot[3] = c.process.error_x_um, c.process.error_y_um
                status |= NozzleStatus.PROCESS_CURRENT
            volume = c.volume_pl
            if volume == volume:
                slot[4] = volume
                status |= NozzleStatus.SIZE_CURRENT
            slot[0] = int(status)

    def put(self, regs: list[int], o: WordOrder) -> None:
        """Write the block into ``regs`` (the whole map's registers)."""
        regs[HEAD_NOZZLES] = len(self.layout) & U16
        regs[MONITORED] = len(self.monitored) & U16
        regs[FAULTY] = sum(not self.slots[n][0] & NozzleStatus.JETTING
                           for n in self.monitored) & U16
        for k, nozzle in enumerate(self.monitored[:NOZZLE_SLOTS]):
            a = slot_address(k)
            status, speed, ex, ey, volume = self.slots[nozzle]
            regs[a + INDEX] = self.layout.index(nozzle) + 1
            regs[a + STATUS] = status
            for offset, value in ((SPEED, speed), (ERROR_X, ex), (ERROR_Y, ey),
                                  (VOLUME, volume)):
                regs[a + offset:a + offset + 2] = f32(value, o)
        for k in range(len(self.monitored), NOZZLE_SLOTS):  # empty slots: index 0, NaN values
            a = slot_address(k)
            for offset in (SPEED, ERROR_X, ERROR_Y, VOLUME):
                regs[a + offset:a + offset + 2] = f32(_NAN, o)
        for nozzle in self.monitored:
            if self.slots[nozzle][0] & NozzleStatus.JETTING:
                k = self.layout.index(nozzle)
                regs[BITMAP + k // 16] |= 1 << (k % 16)

"""modbus_server on a head of many nozzles: the per-nozzle slots and the nozzle-status bitmap
after the one-nozzle map, read by Debian's mbpoll and a pymodbus client."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from pymodbus.client import ModbusTcpClient

from dropwatch.api import HeadLayout, NozzleRow, RigContext
from dropwatch.types import (CycleRecord, Droplet, DropletStatus, NozzleCycle, Polarity,
                             ProcessSample, Velocity)
from dropwatch_plugins.modbus import nozzle_map, regmap
from dropwatch_plugins.modbus.server import ModbusServerAlarm, ModbusServerSettings

from test_modbus_server import mbpoll

HEAD = HeadLayout([NozzleRow("A", 20, 100.0), NozzleRow("B", 20, 100.0, offset_um=(0, 500, 0))])
needs_mbpoll = pytest.mark.skipif(shutil.which("mbpoll") is None,
                                  reason="mbpoll is not installed (apt-get install mbpoll)")


def _nozzle(nozzle, speed=None, fault="", volume=float("nan"), error=None):
    status = DropletStatus.OK if speed is not None else DropletStatus.MISSING
    droplets = tuple(Droplet(3, 0, 0.0, t, status, 1.0, 2.0, -3.0, volume_pl=volume,
                             nozzle=nozzle) for t in (400.0, 700.0))
    velocity = Velocity(0.0, 0.0, -speed) if speed is not None else None
    process = (ProcessSample(nozzle, 1.0, 2.0, error_x_um=error[0], error_y_um=error[1])
               if error else None)
    return NozzleCycle(nozzle, droplets, velocity, process, fault)


def head_record():
    cycles = (_nozzle("A3", 6.0, error=(0.5, -1.25)), _nozzle("A4", 6.25, volume=10.5),
              _nozzle("A5", fault="clogged"), _nozzle("A6", 5.5), _nozzle("B17", 6.5))
    return CycleRecord(3, 0.0, tuple(d for c in cycles for d in c.droplets), None, (),
                       {"total_s": 0.01}, None, cycles)


@pytest.fixture
def head_server():
    context = RigContext(Polarity.DARK, (), Path("."), head=HEAD)
    server = ModbusServerAlarm(ModbusServerSettings(port=0, heartbeat_s=60), context)
    server.observe(head_record())
    yield server
    server.close()


def test_the_head_block_starts_where_the_one_nozzle_map_ends():
    assert nozzle_map.BASE == regmap.SIZE
    assert nozzle_map.size(HEAD) == nozzle_map.BITMAP + 3  # 40 nozzles: three registers


@needs_mbpoll
def test_mbpoll_reads_the_nozzle_status_bitmap_one_bit_per_nozzle_of_the_head(head_server):
    b = nozzle_map.BITMAP + 1  # mbpoll's references are 1-based
    # A3, A4, A6 jet (bits 2, 3, 5 of the first register), A5 is clogged, B17 (index 36) jets;
    # the nozzles not watched read 0
    assert mbpoll(head_server.port, b, 3, "4:hex") == {b: "0x002C", b + 1: "0x0000",
                                                       b + 2: "0x0010"}
    counts = nozzle_map.HEAD_NOZZLES + 1
    assert mbpoll(head_server.port, counts, 3, "4") == {counts: "40", counts + 1: "5",
                                                        counts + 2: "1"}


@needs_mbpoll
def test_mbpoll_reads_each_watched_nozzles_slot(head_server):
    a3, a5 = nozzle_map.slot_address(0) + 1, nozzle_map.slot_address(2) + 1
    S = nozzle_map.NozzleStatus
    assert mbpoll(head_server.port, a3, 2, "4") == {
        a3: "3", a3 + 1: str(int(S.JETTING | S.VELOCITY_CURRENT | S.PROCESS_CURRENT))}
    assert mbpoll(head_server.port, a3 + 2, 3, "4:float", "-B") == {
        a3 + 2: "6", a3 + 4: "0.5", a3 + 6: "-1.25"}
    a4 = nozzle_map.slot_address(1) + 1
    assert mbpoll(head_server.port, a4 + nozzle_map.VOLUME, 1, "4:float", "-B") == {
        a4 + nozzle_map.VOLUME: "10.5"}
    assert mbpoll(head_server.port, a5, 2, "4") == {a5: "5", a5 + 1: str(int(S.CLOGGED))}
    assert mbpoll(head_server.port, a5 + 2, 1, "4:float", "-B") == {a5 + 2: "nan"}


def test_a_read_past_the_bitmap_is_an_illegal_address_and_the_first_77_are_as_before(
        head_server):
    client = ModbusTcpClient("127.0.0.1", port=head_server.port, timeout=2, retries=0)
    assert client.connect()
    try:
        end = nozzle_map.size(HEAD)
        assert client.read_holding_registers(end - 3, count=3, device_id=1).registers == \
            [0x2C, 0, 0x10]
        assert client.read_holding_registers(end - 3, count=4, device_id=1).isError()
        first = client.read_holding_registers(0, count=regmap.SIZE, device_id=1).registers
        assert first[regmap.LAYOUT] == regmap.LAYOUT_VERSION
        assert first[regmap.CYCLE + 1] == 3  # the cycle, big word order
    finally:
        client.close()


def test_with_firing_patterns_every_nozzle_keeps_its_slot_in_the_heads_order():
    image = regmap.RegisterImage("big", regmap.ALARM_BITS, 5.0, head=HEAD)
    odd = (_nozzle("A5", fault="clogged"), _nozzle("A3", 6.0))
    even = (_nozzle("A4", 6.25), _nozzle("A6", 5.5))
    for cycle, nozzles in enumerate((odd, even, odd)):
        image.apply_record(CycleRecord(cycle, 0.0, tuple(d for c in nozzles for d in c.droplets),
                                       None, (), {"total_s": 0.01}, None, nozzles))
    regs = image.registers()
    assert regs[nozzle_map.MONITORED] == 4 and regs[nozzle_map.FAULTY] == 1
    slots = [regs[nozzle_map.slot_address(k) + nozzle_map.INDEX] for k in range(5)]
    assert slots == [3, 4, 5, 6, 0]
    assert regs[nozzle_map.BITMAP] == 0b101100  # A3, A4, A6

"""modbus_server and the closed loop: the process event kinds' bits and counters, the drive part
of the last correction and the landing error, polled by a real pymodbus client (and mbpoll).
Addresses are written out as numbers: they are what a PLC program was written against."""

from __future__ import annotations

import math
import shutil

import pytest
from pymodbus.client import ModbusTcpClient

from dropwatch_plugins.modbus import regmap
from dropwatch_plugins.modbus.server import ModbusServerAlarm, ModbusServerSettings

from test_modbus_server import mbpoll

F32 = ModbusTcpClient.DATATYPE.FLOAT32
U32 = ModbusTcpClient.DATATYPE.UINT32
LANDED = {"landing_x_um": 101.5, "landing_y_um": -7.0, "error_x_um": 1.5, "error_y_um": -0.25,
          "flight_us": 412.5}


@pytest.fixture
def server():
    s = ModbusServerAlarm(ModbusServerSettings(port=0, heartbeat_s=60))
    yield s
    s.close()


@pytest.fixture
def client(server):
    c = ModbusTcpClient("127.0.0.1", port=server.port, timeout=2, retries=0)
    assert c.connect()
    yield c
    c.close()


def read(client, address=0, count=regmap.SIZE):
    reply = client.read_holding_registers(address, count=count, device_id=1)
    assert not reply.isError(), reply
    return reply.registers


def f32(regs, address):
    return ModbusTcpClient.convert_from_registers(regs[address:address + 2], F32)


def u32(regs, address):
    return ModbusTcpClient.convert_from_registers(regs[address:address + 2], U32)


def test_the_process_kinds_have_bits_8_to_10_and_counters_after_the_layout_word(server, client,
                                                                                 make_event):
    server.deliver(make_event("process_drift", event_id="d1"))
    server.deliver(make_event("process_drift", event_id="d1"))  # redelivered: counted once
    server.deliver(make_event("process_drift", event_id="d2"))
    server.deliver(make_event("correction_limit", event_id="l1"))
    server.deliver(make_event("nozzle_fault", event_id="n1"))
    regs = read(client)
    assert len(regs) == 77 and regs[1] == 0b111_0000_0000
    assert [u32(regs, a) for a in (49, 51, 53, 55)] == [2, 1, 1, 0]
    # the 49 registers of the first layout are where they were
    assert regs[48] == 1 and [u32(regs, a) for a in range(32, 48, 2)] == [0] * 8
    bits = client.read_discrete_inputs(16, count=16, device_id=1).bits
    assert bits[8:11] == [True, True, True] and not any(bits[:8])
    assert not client.write_register(2, 0b1_0000_0000, device_id=1).isError()  # ack drift
    assert read(client, 1, 1) == [0b110_0000_0000]


def test_a_process_drift_alone_is_an_alarm_a_correction_alone_is_not(server, client, make_event):
    server.deliver(make_event("correction", event_id="c", dx_um=1.0))
    assert not read(client)[0] & regmap.Status.ALARM
    server.deliver(make_event("process_drift", event_id="d"))
    assert read(client)[0] & regmap.Status.ALARM


@pytest.mark.parametrize("word_order", ["big", "little"])
def test_the_last_correction_shows_its_drive_step_at_65(make_event, word_order):
    s = ModbusServerAlarm(ModbusServerSettings(port=0, heartbeat_s=60, word_order=word_order))
    c = ModbusTcpClient("127.0.0.1", port=s.port, timeout=2, retries=0)
    try:
        assert c.connect()
        s.deliver(make_event("correction", event_id="c1", dx_um=2.0, d_drive_V=-0.375))
        regs = read(c)
        # -0.375 is 0xBEC0_0000: the raw words show the word order, independently of a decoder
        assert regs[65:67] == ([0xBEC0, 0] if word_order == "big" else [0, 0xBEC0])
        assert regs[26:28] == ([0x4000, 0] if word_order == "big" else [0, 0x4000])  # dx 2.0
        s.deliver(make_event("correction", event_id="c2", dx_um=1.0))  # no drive part: 0 V
        assert read(c, 65, 2) == [0, 0]
    finally:
        c.close()
        s.close()


def test_landing_error_and_flight_time_come_from_the_cycles_process_sample(server, client,
                                                                           make_record):
    S = regmap.Status
    regs = read(client)
    assert all(math.isnan(f32(regs, a)) for a in (67, 69, 71))  # nothing measured yet
    assert not regs[0] & S.PROCESS_CURRENT
    server.observe(make_record(cycle=1, process=LANDED))
    regs = read(client)
    assert [f32(regs, a) for a in (67, 69, 71)] == [1.5, -0.25, 412.5]
    assert regs[0] & S.PROCESS_CURRENT
    server.observe(make_record(cycle=2))  # nothing landed: the last values stay, not current
    regs = read(client)
    assert [f32(regs, a) for a in (67, 69, 71)] == [1.5, -0.25, 412.5]
    assert not regs[0] & S.PROCESS_CURRENT and regs[0] & S.POSITION_CURRENT
    server.observe(make_record(cycle=3, process={**LANDED, "error_x_um": math.nan,
                                                 "error_y_um": math.nan}))
    regs = read(client)  # landed, but the target is not known yet: the error is NaN
    assert math.isnan(f32(regs, 67)) and math.isnan(f32(regs, 69)) and f32(regs, 71) == 412.5
    assert regs[0] & S.PROCESS_CURRENT


@pytest.mark.skipif(shutil.which("mbpoll") is None,
                    reason="mbpoll is not installed (Debian: apt-get install mbpoll)")
def test_mbpoll_reads_the_drive_step_landing_error_and_counters(server, make_event,
                                                                make_record):
    server.deliver(make_event("correction", event_id="c", d_drive_V=0.125))
    server.deliver(make_event("nozzle_fault", event_id="n"))
    server.observe(make_record(process=LANDED))
    # references are addresses + 1; -B: word_order big
    assert mbpoll(server.port, 66, 4, "4:float", "-B") == {66: "0.125", 68: "1.5", 70: "-0.25",
                                                           72: "412.5"}
    assert mbpoll(server.port, 50, 3, "4:int", "-B") == {50: "0", 52: "0", 54: "1"}

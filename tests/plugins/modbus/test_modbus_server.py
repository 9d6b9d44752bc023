"""modbus_server: a real pymodbus client (and Debian's mbpoll) polls the served register map."""

from __future__ import annotations

import math
import re
import shutil
import socket
import subprocess
import time

import pytest
from pymodbus.client import ModbusTcpClient
from pymodbus.exceptions import ModbusException

from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.types import EventKind
from dropwatch_plugins.modbus import regmap
from dropwatch_plugins.modbus.server import ModbusServerAlarm, ModbusServerSettings

F32 = ModbusTcpClient.DATATYPE.FLOAT32
U32 = ModbusTcpClient.DATATYPE.UINT32


@pytest.fixture
def start():
    """start(**settings) → a running ModbusServerAlarm on a free loopback port; closed after."""
    started = []

    def run(**settings):
        server = ModbusServerAlarm(ModbusServerSettings(**{"port": 0, **settings}))
        started.append(server)
        return server

    yield run
    for server in started:
        server.close()


@pytest.fixture
def plc():
    """plc(port) → a connected pymodbus client, closed after."""
    clients = []

    def connect(port):
        client = ModbusTcpClient("127.0.0.1", port=port, timeout=2, retries=0)
        assert client.connect()
        clients.append(client)
        return client

    yield connect
    for client in clients:
        client.close()


def holding(client, address=0, count=regmap.SIZE, unit=1):
    reply = client.read_holding_registers(address, count=count, device_id=unit)
    assert not reply.isError(), reply
    return reply.registers


def decode(regs, address, data_type, word_order):
    return ModbusTcpClient.convert_from_registers(regs[address:address + 2], data_type,
                                                  word_order=word_order)


def feed(server, make_event, make_record):
    server.deliver(make_event("out_of_tolerance", 4, event_id="e1"))
    server.deliver(make_event("out_of_tolerance", 4, event_id="e1"))  # a redelivery: once
    server.deliver(make_event("out_of_tolerance", 5, event_id="e2"))
    server.deliver(make_event("correction", 5, event_id="e3", dx_um=1.5, dy_um=-2.25, dz_um=0.5))
    server.observe(make_record(cycle=4))
    server.observe(make_record(cycle=5))


@pytest.mark.parametrize("word_order", ["big", "little"])
def test_register_map_after_events_and_cycles(start, plc, make_event, make_record, word_order):
    server = start(word_order=word_order, heartbeat_s=60)
    feed(server, make_event, make_record)
    client = plc(server.port)
    regs = holding(client)
    S = regmap.Status
    assert regs[regmap.STATUS] == S.RUNNING | S.CALIBRATED | S.LAST_OK | S.ALARM | \
        S.POSITION_CURRENT | S.VELOCITY_CURRENT
    assert regs[regmap.ALARMS] == 0b1000_0001  # out_of_tolerance (bit 0), correction (bit 7)
    assert regs[regmap.ACK] == 0 and regs[regmap.LAYOUT] == 1
    # dx = 1.5 is 0x3FC0_0000: the raw words show the word order, independently of any decoder
    assert regs[regmap.DX:regmap.DX + 2] == ([0x3FC0, 0] if word_order == "big" else [0, 0x3FC0])
    u32 = {name: decode(regs, getattr(regmap, name), U32, word_order)
           for name in ("DROPLETS", "LOCATED", "CYCLE", "UPDATED")}
    assert u32["DROPLETS"] == 4 and u32["LOCATED"] == 4 and u32["CYCLE"] == 5
    assert abs(u32["UPDATED"] - time.time()) < 5
    floats = {name: decode(regs, getattr(regmap, name), F32, word_order)
              for name in ("X", "Y", "Z", "VX", "VY", "VZ", "SPEED", "DX", "DY", "DZ")}
    assert floats == pytest.approx({"X": 12.5, "Y": -3.25, "Z": -550.0, "VX": 0.0125,
                                    "VY": -0.0625, "VZ": -1.0, "SPEED": math.sqrt(1.0040625),
                                    "DX": 1.5, "DY": -2.25, "DZ": 0.5}, rel=1e-6)
    counters = [decode(regs, regmap.counter_address(bit), U32, word_order) for bit in range(16)]
    assert counters == [2, 0, 0, 0, 0, 0, 0, 1] + [0] * 8  # bits no kind has yet read 0
    # the input registers mirror the holding registers; discrete inputs carry the two words
    mirror = client.read_input_registers(0, count=regmap.SIZE, device_id=1)
    assert mirror.registers == regs
    bits = client.read_discrete_inputs(0, count=32, device_id=1).bits
    assert bits[:16] == [bool(regs[0] >> i & 1) for i in range(16)]
    assert bits[16:] == [bool(regs[1] >> i & 1) for i in range(16)]


def test_a_cycle_that_missed_a_droplet_keeps_the_last_values(start, plc, make_record):
    server = start(heartbeat_s=60)
    server.observe(make_record(cycle=1))
    server.observe(make_record(cycle=2, first=(99.0, 0.0, 0.0), missing_second=True))
    regs = holding(plc(server.port))
    S = regmap.Status
    assert regs[regmap.STATUS] & (S.LAST_OK | S.VELOCITY_CURRENT) == 0
    assert regs[regmap.STATUS] & S.POSITION_CURRENT  # the first-delay droplet was located
    assert decode(regs, regmap.X, F32, "big") == 99.0
    assert decode(regs, regmap.VZ, F32, "big") == -1.0  # from cycle 1
    assert decode(regs, regmap.LOCATED, U32, "big") == 3


MBPOLL_LINE = re.compile(r"^\[(\d+)\]:\s+(\S+)\s*$", re.M)


def mbpoll(port, ref, count, data_type, *extra):
    """Poll once with mbpoll; {1-based reference: text value}."""
    out = subprocess.run(["mbpoll", "-m", "tcp", "-p", str(port), "-a", "1", "-r", str(ref),
                          "-c", str(count), "-t", data_type, *extra, "-1", "127.0.0.1"],
                         capture_output=True, text=True, timeout=10)
    assert out.returncode == 0, out.stdout + out.stderr
    return {int(r): v for r, v in MBPOLL_LINE.findall(out.stdout)}


@pytest.mark.skipif(shutil.which("mbpoll") is None,
                    reason="mbpoll is not installed (Debian: apt-get install mbpoll)")
@pytest.mark.parametrize("word_order", ["big", "little"])
def test_mbpoll_reads_the_same_registers(start, make_event, make_record, word_order):
    server = start(word_order=word_order, heartbeat_s=60)
    feed(server, make_event, make_record)
    # mbpoll numbers references from 1: protocol address a is reference a + 1
    assert mbpoll(server.port, 1, 4, "4") == {1: "63", 2: "129", 3: "0", 4: "0"}
    order = ["-B"] if word_order == "big" else []  # mbpoll's 32-bit default is CDAB
    assert mbpoll(server.port, regmap.X + 1, 3, "4:float", *order) == {
        regmap.X + 1: "12.5", regmap.Y + 1: "-3.25", regmap.Z + 1: "-550"}
    assert mbpoll(server.port, regmap.DROPLETS + 1, 3, "4:int", *order) == {
        regmap.DROPLETS + 1: "4", regmap.LOCATED + 1: "4", regmap.CYCLE + 1: "5"}
    assert mbpoll(server.port, regmap.DX + 1, 1, "3:float", *order) == {regmap.DX + 1: "1.5"}
    # and the write path: values after the host are written (function 6 for one register)
    out = subprocess.run(["mbpoll", "-m", "tcp", "-p", str(server.port), "-a", "1", "-r",
                          str(regmap.ACK + 1), "-t", "4", "-1", "127.0.0.1", "1"],
                         capture_output=True, text=True, timeout=10)
    assert out.returncode == 0 and "Written 1 references" in out.stdout, out.stdout + out.stderr
    assert mbpoll(server.port, 1, 2, "4") == {1: "55", 2: "128"}  # no alarm left: bit 3 off


def test_the_plc_acknowledges_alarms(start, plc, make_event):
    server = start(heartbeat_s=60)
    for i, kind in enumerate(("out_of_tolerance", "missing_droplet", "camera_fault")):
        server.deliver(make_event(kind, event_id=f"a{i}"))
    client = plc(server.port)
    assert holding(client, regmap.ALARMS, 1) == [0b1011]
    reply = client.write_register(regmap.ACK, 0b0001, device_id=1)  # clear out_of_tolerance
    assert not reply.isError() and reply.registers == [0b0001]  # the echo is what was written
    assert holding(client, regmap.ALARMS, 2) == [0b1010, 0]  # the ack register reads 0 again
    assert holding(client)[regmap.STATUS] & regmap.Status.ALARM
    assert not client.write_coil(0, True, device_id=1).isError()  # coil 0: clear them all
    regs = holding(client)
    assert regs[regmap.ALARMS] == 0 and not regs[regmap.STATUS] & regmap.Status.ALARM
    assert client.read_coils(0, count=1, device_id=1).bits[0] is False
    assert decode(regs, regmap.COUNTERS, U32, "big") == 1  # counters are not cleared
    server.deliver(make_event("out_of_tolerance", event_id="a3"))  # a new event latches again
    assert holding(client, regmap.ALARMS, 1) == [0b0001]


def test_everything_else_is_read_only(start, plc, make_event):
    server = start(acknowledge=False, heartbeat_s=60)
    server.deliver(make_event("missing_droplet", event_id="x"))
    client = plc(server.port)
    for address in (regmap.STATUS, regmap.ALARMS, regmap.ACK, regmap.X):
        reply = client.write_register(address, 0xFFFF, device_id=1)
        assert reply.isError() and reply.exception_code == 2, address  # illegal data address
    assert client.write_coil(0, True, device_id=1).isError()
    assert holding(client, regmap.ALARMS, 1) == [0b10]


def test_events_not_configured_are_ignored(start, plc, make_event):
    server = start(events=["out_of_tolerance"], heartbeat_s=60)
    server.deliver(make_event("missing_droplet", event_id="m"))
    server.deliver(make_event("out_of_tolerance", event_id="o"))
    assert holding(plc(server.port), regmap.ALARMS, 1) == [0b1]


def test_a_correction_is_latched_but_is_not_an_alarm(start, plc, make_event):
    server = start(heartbeat_s=60)
    server.deliver(make_event("correction", event_id="c", dx_um=-4.0, dy_um=0.0, dz_um=0.0))
    regs = holding(plc(server.port))
    assert regs[regmap.ALARMS] == 0b1000_0000 and not regs[regmap.STATUS] & regmap.Status.ALARM
    assert decode(regs, regmap.DX, F32, "big") == -4.0


def test_heartbeat_counts_and_running_goes_stale(start, plc, make_record, wait_until):
    server = start(heartbeat_s=0.05, stale_after_s=0.3)
    client = plc(server.port)
    assert not holding(client)[regmap.STATUS] & regmap.Status.RUNNING  # nothing arrived yet
    server.observe(make_record())
    assert holding(client)[regmap.STATUS] & regmap.Status.RUNNING
    first = holding(client, regmap.HEARTBEAT, 1)[0]
    wait_until(lambda: holding(client, regmap.HEARTBEAT, 1)[0] >= first + 3, 3, "heartbeats")
    wait_until(lambda: not holding(client)[regmap.STATUS] & regmap.Status.RUNNING, 3, "stale")
    assert holding(client)[regmap.STATUS] & regmap.Status.CALIBRATED  # that one stays


def test_other_unit_ids_get_an_exception(start, plc):
    server = start(unit_id=7, heartbeat_s=60)
    client = plc(server.port)
    assert holding(client, 0, 1, unit=7)
    assert client.read_holding_registers(0, count=1, device_id=1).isError()


def test_close_stops_the_server_and_frees_the_port(start, plc, make_event):
    server = start(heartbeat_s=0.05)
    port = server.port
    client = plc(port)
    holding(client)  # a PLC is connected while we close
    server.close()
    assert not server._thread.is_alive()
    with pytest.raises(ModbusException):
        holding(client)  # its connection was dropped
    with socket.socket() as probe:
        assert probe.connect_ex(("127.0.0.1", port)) != 0  # nobody listens any more
    again = start(port=port, heartbeat_s=60)  # dropwatch restarting on its configured port
    again.deliver(make_event("camera_fault", event_id="c"))
    assert holding(plc(port), regmap.ALARMS, 1) == [0b1000]
    server.close()  # closing twice is harmless


def test_a_port_in_use_fails_at_start(start):
    first = start()
    with pytest.raises(OSError, match="cannot listen"):
        start(port=first.port)


def test_every_event_kind_has_its_own_bit():
    assert sorted(regmap.ALARM_BITS) == sorted(EventKind) and len(regmap.ALARM_BITS) <= 16
    assert len(set(regmap.ALARM_BITS)) == len(regmap.ALARM_BITS)


def test_a_storage_fault_is_an_alarm_on_bit_12_counted_at_57(start, plc, make_event):
    # Appended after trigger_mismatch (bit 11), so a PLC program's existing bits do not move.
    server = start(heartbeat_s=60)
    server.deliver(make_event("trigger_mismatch", event_id="t"))
    server.deliver(make_event("storage_fault", event_id="s", store="outbox"))
    regs = holding(plc(server.port))
    assert regs[1] == 1 << 11 | 1 << 12 and regs[0] & regmap.Status.ALARM
    assert [decode(regs, a, U32, "big") for a in (55, 57, 59)] == [1, 1, 0]


def test_both_types_are_registered_through_the_entry_point():
    registry = build_registry(make_plugin_manager())
    assert {"modbus_server", "modbus_client"} <= set(registry.names("alarm"))
    assert registry.get("alarm", "modbus_server").factory is ModbusServerAlarm

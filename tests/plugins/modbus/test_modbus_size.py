"""modbus_server and droplet size: the cycle's mean volume (pL) at 73 and diameter (µm) at 75,
float32 as every measurement, NaN until a droplet is sized, status bit 7 when current; polled by
a real pymodbus client and by mbpoll. Addresses are written out: a PLC program uses them."""

from __future__ import annotations

import dataclasses
import math
import shutil

import pytest
from pymodbus.client import ModbusTcpClient

from dropwatch_plugins.modbus import regmap
from dropwatch_plugins.modbus.server import ModbusServerAlarm, ModbusServerSettings

from test_modbus_server import mbpoll

F32 = ModbusTcpClient.DATATYPE.FLOAT32


def sized(record, volumes_pl, diameters_um):
    """``record`` with its droplets sized (NaN: that droplet not sized)."""
    droplets = tuple(dataclasses.replace(d, volume_pl=v, diameter_um=dia)
                     for d, v, dia in zip(record.droplets, volumes_pl, diameters_um))
    return dataclasses.replace(record, droplets=droplets)


@pytest.fixture
def serve():
    started = []

    def run(**settings):
        server = ModbusServerAlarm(ModbusServerSettings(port=0, heartbeat_s=60, **settings))
        client = ModbusTcpClient("127.0.0.1", port=server.port, timeout=2, retries=0)
        assert client.connect()
        started.append((server, client))
        return server, client

    yield run
    for server, client in started:
        client.close()
        server.close()


def read(client):
    reply = client.read_holding_registers(0, count=77, device_id=1)
    assert not reply.isError(), reply
    return reply.registers


def f32(regs, address, word_order="big"):
    return ModbusTcpClient.convert_from_registers(regs[address:address + 2], F32,
                                                  word_order=word_order)


@pytest.mark.parametrize("word_order", ["big", "little"])
def test_volume_and_diameter_are_served_at_73_and_75(serve, make_record, word_order):
    server, client = serve(word_order=word_order)
    regs = read(client)
    assert len(regs) == 77 and regs[48] == 1  # appended: the layout version stays 1
    assert math.isnan(f32(regs, 73, word_order)) and math.isnan(f32(regs, 75, word_order))
    assert not regs[0] & (1 << 7)
    server.observe(sized(make_record(cycle=1), (112.5, 113.5), (59.75, 60.25)))
    regs = read(client)
    assert f32(regs, 73, word_order) == 113.0 and f32(regs, 75, word_order) == 60.0
    assert regs[0] & (1 << 7)
    # 113.0 is 0x42E2_0000: the raw words show the word order, independently of a decoder
    assert regs[73:75] == ([0x42E2, 0] if word_order == "big" else [0, 0x42E2])
    # one droplet sized: its own values
    server.observe(sized(make_record(cycle=2), (math.nan, 120.0), (math.nan, 61.0)))
    regs = read(client)
    assert f32(regs, 73, word_order) == 120.0 and f32(regs, 75, word_order) == 61.0
    # a cycle not sized keeps the last values, and says they are not current
    server.observe(make_record(cycle=3))
    regs = read(client)
    assert f32(regs, 73, word_order) == 120.0 and not regs[0] & (1 << 7)
    assert regs[0] & regmap.Status.POSITION_CURRENT


def test_with_measurements_off_the_volume_stays_nan(serve, make_record):
    server, client = serve(measurements=False)
    server.observe(sized(make_record(), (113.0, 113.0), (60.0, 60.0)))
    regs = read(client)
    assert math.isnan(f32(regs, 73)) and math.isnan(f32(regs, 75))


def test_a_read_past_the_volume_registers_is_refused(serve):
    _, client = serve()
    assert client.read_holding_registers(75, count=2, device_id=1).registers == [0x7FC0, 0]
    assert client.read_holding_registers(77, count=1, device_id=1).isError()


@pytest.mark.skipif(shutil.which("mbpoll") is None,
                    reason="mbpoll is not installed (Debian: apt-get install mbpoll)")
def test_mbpoll_reads_the_volume_and_diameter(serve, make_record):
    server, _ = serve()
    server.observe(sized(make_record(), (113.25, 113.25), (60.125, 60.125)))
    # references are addresses + 1; -B: word_order big
    assert mbpoll(server.port, 74, 2, "4:float", "-B") == {74: "113.25", 76: "60.125"}
    assert mbpoll(server.port, 74, 2, "3:float", "-B") == {74: "113.25", 76: "60.125"}

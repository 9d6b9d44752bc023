"""modbus_server under malformed requests (issue 15): each is answered with a Modbus exception
or its connection is closed, one warning line per peer (no traceback, no hex dump of frames),
and good clients (pyModbusTCP, mbpoll) are served throughout."""

from __future__ import annotations

import logging
import shutil
import socket
import struct
import subprocess

import pytest
from pyModbusTCP.client import ModbusClient

from dropwatch_plugins.modbus import guard
from dropwatch_plugins.modbus.server import ModbusServerAlarm, ModbusServerSettings


@pytest.fixture
def server():
    alarm = ModbusServerAlarm(ModbusServerSettings(port=0, heartbeat_s=60))
    yield alarm
    alarm.close()


def adu(pdu: bytes, unit: int = 1, tid: int = 7, protocol: int = 0, length=None) -> bytes:
    length = len(pdu) + 1 if length is None else length
    return struct.pack(">HHHB", tid, protocol, length, unit) + pdu


def exchange(port: int, frame: bytes, timeout_s: float = 1.0) -> bytes | None:
    """Send one raw frame on a new connection; the reply's bytes, b'' if the server closed the
    connection, None if it kept it open without answering."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as sock:
        sock.sendall(frame)
        try:
            return sock.recv(300)
        except TimeoutError:
            return None


def good_read(port: int) -> list[int]:
    client = ModbusClient(host="127.0.0.1", port=port, unit_id=1, timeout=2.0)
    try:
        regs = client.read_holding_registers(0, 4)
        assert regs is not None, f"pyModbusTCP read failed: {client.last_error_as_txt}"
        return regs
    finally:
        client.close()


def noise(caplog) -> list[str]:
    """Log lines other than our one-line warnings: pymodbus's errors, asyncio's tracebacks."""
    return [f"{r.name}: {r.getMessage()[:200]}" for r in caplog.records
            if r.levelno >= logging.WARNING and (r.name != guard.log.name or r.exc_info
                                                 or "\n" in r.getMessage())]


def warnings_(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == guard.log.name]


def test_write_file_record_of_odd_length_is_answered_illegal_value(server, caplog):
    # pymodbus's decoder raises ModbusException, which escaped data_received: asyncio logged
    # "Fatal error: protocol.data_received() call failed" with a traceback and dropped the PLC
    pdu = bytes.fromhex("1502006c021ef002e300")
    assert exchange(server.port, adu(pdu)) == adu(b"\x95\x03", length=3)
    assert noise(caplog) == []
    assert len(warnings_(caplog)) == 1 and "not decodable" in warnings_(caplog)[0]


def test_diagnostic_request_pymodbus_cannot_serve_is_answered_device_failure(server, caplog):
    # Diagnostics 08/0003 (change ASCII delimiter) with two words: a TypeError inside
    # pymodbus, logged as "Datastore unable to fulfill request" + traceback + frame dump
    assert exchange(server.port, adu(bytes.fromhex("0800032ec10202"))) == adu(b"\x88\x04",
                                                                             length=3)
    assert noise(caplog) == []
    assert "failed in pymodbus (TypeError: unsupported operand" in warnings_(caplog)[0]


def test_response_pymodbus_cannot_encode_is_answered_not_lost(server, caplog):
    # Diagnostics 08/0015 echoes a tuple pymodbus cannot pack: the answer was silently lost
    assert exchange(server.port, adu(bytes.fromhex("080015020200"))) == adu(b"\x88\x04",
                                                                           length=3)
    assert noise(caplog) == []


@pytest.mark.parametrize("frame", [adu(b"\x03\x00\x00\x00\x01", protocol=5),
                                   b"\xff" * 300,
                                   adu(b"\x03\x00\x00\x00\x01", length=0x1000)],
                         ids=["protocol_id_5", "garbage", "length_past_modbus_tcp"])
def test_an_unframeable_stream_closes_its_connection_quietly(server, caplog, frame):
    # was: "Invalid Modbus protocol id" + a hex dump of the last frames, or a connection
    # waiting for 4 KB that never come
    assert exchange(server.port, frame) == b""
    assert noise(caplog) == []
    assert "connection closed" in warnings_(caplog)[0]


def test_a_frame_without_function_code_is_dropped_and_the_next_one_served(server, caplog):
    frames = adu(b"", length=1) + adu(b"\x03\x00\x00\x00\x01", tid=9)
    reply = exchange(server.port, frames)
    assert reply[:2] == b"\x00\x09" and reply[7:9] == b"\x03\x02"
    assert noise(caplog) == []


def test_an_unknown_unit_is_answered_gateway_no_response_quietly(server, caplog):
    # was: "requested device id does not exist: 7" + a hex dump of the last 20 frames
    assert exchange(server.port, adu(b"\x03\x00\x00\x00\x01", unit=7)) == adu(
        b"\x83\x0b", unit=7, length=3)
    assert noise(caplog) == []


def test_a_flood_of_bad_requests_gives_one_warning_per_peer_and_good_clients_are_served(
        server, caplog):
    bad = [adu(bytes.fromhex("0800032ec10202")), adu(bytes.fromhex("1502006c021ef002e300")),
           adu(b"\x03\x00\x00\x00\x01", unit=7), adu(b"\x03", protocol=1), b"\x00" * 9,
           adu(b"\x63\x00\x00\x00\x01"), adu(b"\x03\x00\x00\x00\x00")]
    for frame in bad * 5:
        exchange(server.port, frame, timeout_s=0.3)
    assert noise(caplog) == []
    assert len(warnings_(caplog)) == 1, warnings_(caplog)
    assert good_read(server.port) == [0, 0, 0, 0]
    if shutil.which("mbpoll"):  # Debian's mbpoll, installed in CI
        out = subprocess.run(["mbpoll", "-m", "tcp", "-p", str(server.port), "-a", "1", "-r",
                              "1", "-c", "2", "-1", "127.0.0.1"], capture_output=True,
                             text=True, timeout=10)
        assert out.returncode == 0 and "[1]:" in out.stdout, out.stdout + out.stderr


def test_peer_warnings_are_rate_limited_and_count_what_they_skipped(monkeypatch, caplog):
    now = [100.0]
    monkeypatch.setattr(guard.time, "monotonic", lambda: now[0])
    warnings = guard.PeerWarnings(interval_s=60)
    for _ in range(5):
        warnings.warn("10.0.0.9", "bad")
    warnings.warn("10.0.0.8", "bad")
    now[0] += 61
    warnings.warn("10.0.0.9", "worse")
    assert warnings_(caplog) == [
        "Modbus server: bad request from 10.0.0.9: bad",
        "Modbus server: bad request from 10.0.0.8: bad",
        "Modbus server: bad request from 10.0.0.9: worse (4 more since the last warning)"]

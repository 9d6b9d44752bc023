"""The closed loop's corrections leave through the real correction targets: the G-code target
over a pty to a Marlin firmware emulator, and the Modbus client into an independent Modbus
server (pyModbusTCP), while the simulated printer applies them to the simulated head."""

import json
import socket
import sqlite3
import struct
from pathlib import Path

import numpy as np
import pytest
from pyModbusTCP.server import ModbusServer

from dropwatch.config import load_yaml
from emulators.marlin import Marlin
from emulators.pty_peer import PtyPeer
from helpers import monitor_rig

DEMO = Path(__file__).resolve().parents[2] / "configs" / "sim-closed-loop.yaml"
CYCLES = 160


def closed_loop_run(tmp_path, extra_alarms, on_cycle=None, drive_step_at_droplet=None):
    """The demo rig with a fast drift and a short baseline, its corrections applied by the sim
    printer and sent to ``extra_alarms``; returns the record's correction events' details."""
    data, _ = load_yaml(DEMO)
    data["strobe"].update(drift_um_per_1000=[40.0, -20.0, 0.0],
                          drive_step_at_droplet=drive_step_at_droplet)
    data["process"].update(subgroup_cycles=5, baseline_subgroups=5)
    data["alarms"] = [{"type": "sim"}, *extra_alarms]
    dispatcher = monitor_rig(data, tmp_path, CYCLES, on_cycle)
    db = sqlite3.connect(tmp_path / "run.sqlite")
    corrections = [{**json.loads(d), "cycle": c} for c, d in db.execute(
        "SELECT cycle, details FROM events WHERE kind = 'correction' ORDER BY rowid")]
    last = db.execute("SELECT landing_error_x_um, landing_error_y_um FROM cycles WHERE "
                      "landing_error_x_um IS NOT NULL ORDER BY cycle DESC LIMIT 10").fetchall()
    return corrections, last, dispatcher


def test_corrections_reach_a_marlin_printer_as_its_home_offset(tmp_path):
    marlin = Marlin(busy_interval_s=None)
    peer = PtyPeer(marlin, link=tmp_path / "ttyPRINTER")
    marlin.attach(peer.send)
    printer = {"type": "gcode", "name": "printer", "port": peer.port, "connect_delay_s": 0,
               "timeout_s": 2.0, "corrections": True, "flavor": "marlin",
               "min_interval_s": 0, "max_step_um": 5.0, "max_offset_um": 100.0}
    try:
        corrections, last, dispatcher = closed_loop_run(tmp_path, [printer])
    finally:
        peer.close()
    assert len(corrections) >= 3  # the drift of ~13 µm needs several 2 µm steps
    m206 = [c for c in marlin.executed if c.startswith("M206")]
    assert len(m206) == len(corrections)  # every correction once, in order
    # M206 carries the running offset: the printer ends where the confirmed steps add up to
    total_um = dispatcher.ledger.load("printer").total_um
    steps = [float(line.split()[1][1:]) for line in m206]
    assert steps[-1] == pytest.approx(total_um[0] / 1000, abs=1e-4)
    for axis, total in zip("XY", total_um):
        assert marlin.home_offset[axis] == pytest.approx(total / 1000, abs=1e-4)
    # against the drift (+40, −20 µm per 1000 droplets): x pulled back twice as far as y
    x, y = total_um[0], total_um[1]
    assert x < -5.0 and y > 2.0 and 1.3 < -x / y < 3.0
    # the sim printer applied the same steps: the landing error is held near the target
    assert max(abs(e) for row in last for e in row) < 5.0
    assert all(w.stats.failures == 0 for w in dispatcher.workers)


def test_the_loop_holds_while_the_printer_cannot_take_a_correction(tmp_path):
    """Anti-windup: with the printer's cable out, the loop does not pile up corrections that
    would all apply at once when it is back; it proposes again once the printer took the last."""
    marlin = Marlin(busy_interval_s=None)
    peer = PtyPeer(marlin, link=tmp_path / "ttyPRINTER")
    marlin.attach(peer.send)
    out = (60, 110)

    def on_cycle(record, stats):
        if record.cycle == out[0]:
            peer.hangup()
        if record.cycle == out[1]:
            peer.reopen()

    printer = {"type": "gcode", "name": "printer", "port": peer.port, "connect_delay_s": 0,
               "timeout_s": 0.5, "corrections": True, "min_interval_s": 0}
    try:
        corrections, _, dispatcher = closed_loop_run(tmp_path, [printer], on_cycle)
    finally:
        peer.close()
    during = [c for c in corrections if out[0] < c["cycle"] < out[1]]
    assert len(during) <= 1  # the one the cable cut off, and nothing piled up behind it
    assert any(c["cycle"] > out[1] for c in corrections)  # and correcting again afterwards
    assert len([c for c in marlin.executed if c.startswith("M206")]) == len(corrections)
    assert dispatcher.workers[-1].stats.failures >= 1  # the cable really was out


def test_the_drive_voltage_step_reaches_the_printer_as_its_drive_command(tmp_path):
    """The drive sags by 1 V mid-run: the loop raises the voltage back through the printer's own
    drive command (a custom M-code of this build), and the speed returns to its target."""
    marlin = Marlin(busy_interval_s=None)
    marlin.custom.add("M1001")
    peer = PtyPeer(marlin, link=tmp_path / "ttyPRINTER")
    marlin.attach(peer.send)
    printer = {"type": "gcode", "name": "printer", "port": peer.port, "connect_delay_s": 0,
               "timeout_s": 2.0, "corrections": True, "min_interval_s": 0,
               "drive_template": "M1001 D{d_drive_V:.3f} O{drive_offset_V:.3f}"}
    try:
        # ~200 droplets go to calibration: the step comes about cycle 60
        corrections, _, _ = closed_loop_run(tmp_path, [printer], drive_step_at_droplet=320)
    finally:
        peer.close()
    drive = [c for c in marlin.executed if c.startswith("M1001")]
    sent_V = [float(line.split()[1][1:]) for line in drive]
    wanted_V = [c["d_drive_V"] for c in corrections if c["d_drive_V"]]
    assert sent_V == pytest.approx(wanted_V, abs=1e-3) and sent_V  # each step, once, in order
    assert float(drive[-1].split()[2][1:]) == pytest.approx(sum(sent_V), abs=2e-3)
    assert 0.6 < sum(sent_V) < 1.3  # the 1 V sag taken back (within the speed deadband)
    db = sqlite3.connect(tmp_path / "run.sqlite")
    speeds = [s for (s,) in db.execute("SELECT speed_m_s FROM cycles WHERE cycle >= ? AND "
                                       "speed_m_s IS NOT NULL", (CYCLES - 20,))]
    assert abs(np.mean(speeds) - 1.0) < 0.01  # back at speed (it sagged by 0.05 m/s)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_corrections_reach_a_plc_over_modbus(tmp_path):
    port = _free_port()
    server = ModbusServer("127.0.0.1", port, no_block=True)
    server.start()
    plc = {"type": "modbus_client", "name": "plc", "host": "127.0.0.1", "port": port,
           "timeout_s": 2.0, "events": ["correction"],
           "registers": {"sequence": 0, "correction_dx_um": 10, "correction_dy_um": 12}}
    try:
        corrections, _, _ = closed_loop_run(tmp_path, [plc])
        words = server.data_bank.get_holding_registers(0, 14)
    finally:
        server.stop()
    assert corrections
    assert words[0] == len(corrections)  # the PLC's sequence counts every correction once

    def f32(hi, lo):
        return struct.unpack(">f", struct.pack(">HH", hi, lo))[0]

    assert f32(*words[10:12]) == pytest.approx(corrections[-1]["dx_um"], abs=1e-4)
    assert f32(*words[12:14]) == pytest.approx(corrections[-1]["dy_um"], abs=1e-4)

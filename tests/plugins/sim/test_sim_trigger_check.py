"""The strobe-camera agreement on the simulated rig: a dropped or doubled frame raises exactly one
trigger_mismatch and its droplet is not measured; a clean run raises none."""

from __future__ import annotations

import sqlite3

import pytest

from dropwatch.cli.main import main
from dropwatch.config import load_yaml, parse_config
from dropwatch.geometry.calibration import load_calibration
from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from dropwatch.monitor.loop import Monitor
from dropwatch.monitor.rig import build_rig
from dropwatch.storage.recorder import Recorder
from dropwatch.types import EventKind

CYCLES = 5


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    path = tmp_path_factory.mktemp("cal") / "cal.yaml"
    assert main(["calibrate", "--out", str(path)]) == 0
    return load_calibration(path)


def monitor_run(tmp_path, registry, calibration, **camera):
    """CYCLES cycles of the embedded sim rig (no calibration jets: droplet 1 is cycle 0's first),
    with the sim camera's settings ``camera``; (events, droplet statuses per cycle)."""
    data, _ = load_yaml(None)
    data["camera"].update(camera)
    config = parse_config(data, registry, "sim.yaml")
    rig = build_rig(config, registry)
    recorder = Recorder(tmp_path / "run.sqlite")
    dispatcher = Dispatcher(rig.alarms, tmp_path / "outbox.sqlite", DeliveryPolicy())
    try:
        stats = Monitor(rig, calibration, config.core.monitor, recorder, dispatcher).run(CYCLES)
    finally:
        dispatcher.close()
        recorder.close()
        rig.close()
    db = sqlite3.connect(tmp_path / "run.sqlite")
    events = db.execute("SELECT cycle, kind, message FROM events ORDER BY rowid").fetchall()
    statuses = [[] for _ in range(CYCLES)]
    for cycle, status, x in db.execute("SELECT cycle, status, x_um FROM droplets ORDER BY rowid"):
        statuses[cycle].append(status)
        assert (x is not None) == (status == "ok")  # a position only from a frame measured
    speeds = dict(db.execute("SELECT cycle, speed_m_s FROM cycles"))
    assert stats.cycles == CYCLES
    return events, statuses, speeds


def test_a_clean_run_raises_no_mismatch(tmp_path, registry, calibration):
    events, statuses, _ = monitor_run(tmp_path, registry, calibration)
    assert not [e for e in events if e[1] == EventKind.TRIGGER_MISMATCH.value]
    assert statuses == [["ok", "ok"]] * CYCLES


def test_a_dropped_frame_is_one_mismatch_and_its_cycle_is_not_measured(tmp_path, registry,
                                                                      calibration):
    # droplet 5 is cycle 2's first: the camera misses its trigger (a camera fault); the next
    # frame comes two flashes but one exposure later, so it cannot be trusted as its flash
    events, statuses, speeds = monitor_run(tmp_path, registry, calibration,
                                           drop_frame_at_droplet=5)
    mismatches = [e for e in events if e[1] == EventKind.TRIGGER_MISMATCH.value]
    assert len(mismatches) == 1 and mismatches[0][0] == 2
    assert "2 flash(es) but 1 exposure(s)" in mismatches[0][2]
    assert statuses[2] == ["no_frame", "wrong_flash"]
    assert speeds[2] is None  # no velocity from a frame that is not its flash
    assert all(s == ["ok", "ok"] for c, s in enumerate(statuses) if c != 2)


def test_a_doubled_frame_is_one_mismatch_and_not_measured(tmp_path, registry, calibration):
    events, statuses, _ = monitor_run(tmp_path, registry, calibration,
                                      double_frame_at_droplet=3)
    mismatches = [e for e in events if e[1] == EventKind.TRIGGER_MISMATCH.value]
    assert len(mismatches) == 1 and mismatches[0][0] == 1
    assert "1 flash(es) but 2 exposure(s)" in mismatches[0][2]
    assert statuses[1] == ["wrong_flash", "ok"]
    assert all(s == ["ok", "ok"] for c, s in enumerate(statuses) if c != 1)

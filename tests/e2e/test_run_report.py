"""`dropwatch run --report DIR`: the process report of the run just made, as a user reads it, and
checked against what the record holds."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from cli_helpers import run

REPO = Path(__file__).resolve().parents[2]
TOLERANCE_UM = 5.0
CYCLES = 150


def demo_config(tmp_path, **changes):
    """configs/sim-closed-loop.yaml made short: a 20-cycle baseline, a drift ten times the
    demo's and the drive step at about cycle 90, so 150 cycles hold the whole story."""
    data = yaml.safe_load((REPO / "configs" / "sim-closed-loop.yaml").read_text())
    data["strobe"].update(drift_um_per_1000=[30.0, 10.0, 0.0], drive_step_at_droplet=200)
    data["process"].update(baseline_subgroups=4, landing_tolerance_um=TOLERANCE_UM)
    data["calibration"]["frames_per_point"] = 1
    data["alarms"] = [{"type": "sim"}]  # the printer applies corrections; no log to flood stderr
    data.update(changes)
    data = {k: v for k, v in data.items() if v is not None}
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    """One `dropwatch run --cycles 150 --report report` of the short closed-loop demo."""
    cwd = tmp_path_factory.mktemp("run-report")
    config = demo_config(cwd)
    proc = subprocess.run([sys.executable, "-m", "dropwatch", "run", str(config), "--cycles",
                           str(CYCLES), "--report", "report", "--save-calibration", "cal.yaml"],
                          cwd=cwd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return cwd, proc.stderr


def test_report_is_written_with_its_figures_and_plots(reported):
    cwd, stderr = reported
    out = cwd / "report"
    assert "process report:" in stderr and (out / "report.html").is_file()
    doc = json.loads((out / "report.json").read_text())
    section = doc["sections"]["process"]
    assert section["figures"]["cycles"] == CYCLES
    assert section["plots"] == ["process-landing_error.png", "process-speed.png",
                                "process-offsets.png", "process-volume.png"]
    for name in section["plots"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4


def test_figures_match_the_record(reported):
    cwd, _ = reported
    f = json.loads((cwd / "report" / "report.json").read_text())["sections"]["process"]["figures"]
    db = sqlite3.connect(cwd / "dropwatch-run.sqlite")
    rows = np.array(db.execute("SELECT cycle, landing_error_x_um, landing_error_y_um FROM cycles "
                               "WHERE landing_error_x_um IS NOT NULL AND settling = 0 "
                               "ORDER BY cycle").fetchall())
    settling = db.execute("SELECT count(*) FROM cycles WHERE landing_error_x_um IS NOT NULL "
                          "AND settling = 1").fetchone()[0]
    miss = np.hypot(rows[:, 1], rows[:, 2])
    out = miss > TOLERANCE_UM
    # all but the baseline's 4 × 5 cycles, and the cycles a correction was settling in
    assert f["scored_cycles"] == len(rows) == CYCLES - 20 - settling
    assert f["settling_cycles"] == settling > 0
    assert f["error_rms_um"] == pytest.approx(np.sqrt(np.mean(miss ** 2)))
    assert f["error_max_um"] == pytest.approx(miss.max())
    assert f["out_of_tolerance_cycles"] == out.sum() > 0  # the drive step's transient
    assert f["first_out_of_tolerance_cycle"] == rows[out, 0][0]
    assert f["within_tolerance_fraction"] == pytest.approx(1 - out.mean())
    # The loop raised one landing out_of_tolerance event per such cycle, and corrected.
    landing_events = db.execute("SELECT COUNT(*) FROM events WHERE kind = 'out_of_tolerance' "
                                "AND json_extract(details, '$.landing_um') IS NOT NULL")
    assert landing_events.fetchone()[0] == f["out_of_tolerance_cycles"]
    corrections = [json.loads(d) for (d,) in db.execute(
        "SELECT details FROM events WHERE kind = 'correction' ORDER BY rowid")]
    assert f["corrections"] == len(corrections) > 0
    # The correction in effect at the end is the sum of the steps sent.
    assert f["final_offset_x_um"] == pytest.approx(sum(c["dx_um"] for c in corrections))
    assert f["final_drive_offset_V"] == pytest.approx(sum(c["d_drive_V"] for c in corrections))
    assert f["final_drive_offset_V"] > 0.5  # the loop answered the −1 V step


def test_report_after_ctrl_c_holds_the_cycles_run(reported, tmp_path, capsys):
    """The first Ctrl-C ends the run after its cycle; the report of those cycles is written."""
    cwd, _ = reported
    record = tmp_path / "stopped.sqlite"

    def interrupt_once_monitoring():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                with sqlite3.connect(record) as db:
                    if db.execute("SELECT COUNT(*) FROM cycles").fetchone()[0] >= 30:
                        break
            except sqlite3.Error:
                pass  # not created yet
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGINT)

    thread = threading.Thread(target=interrupt_once_monitoring, daemon=True)
    thread.start()
    code, _, err = run(capsys, "run", demo_config(tmp_path), "--cycles", 5000,
                       "--calibration", cwd / "cal.yaml", "--record", record,
                       "--report", tmp_path / "r")
    thread.join()
    assert code == 130, err  # interrupted: its own status, and the report says so
    recorded = sqlite3.connect(record).execute("SELECT COUNT(*) FROM cycles").fetchone()[0]
    assert 30 <= recorded < 5000
    doc = json.loads((tmp_path / "r" / "report.json").read_text())
    assert doc["sections"]["process"]["figures"]["cycles"] == recorded
    assert doc["end_reason"] == "SIGINT" and doc["sections"]["process"]["figures"]["interrupted"]


def test_report_without_a_process_section_fails_before_calibrating(tmp_path, capsys):
    config = demo_config(tmp_path, process=None, correction=None)
    code, _, err = run(capsys, "run", config, "--cycles", 5, "--report", tmp_path / "r")
    assert code != 0
    assert err.strip().splitlines() == [f"dropwatch: error: --report needs a process section "
                                        f"in {config}"]
    assert not (tmp_path / "dropwatch-run.calibration.yaml").exists()
    assert not (tmp_path / "dropwatch-run.sqlite").exists() and not (tmp_path / "r").exists()


def test_the_run_summary_agrees_with_the_report(reported):
    cwd, stderr = reported
    f = json.loads((cwd / "report" / "report.json").read_text())["sections"]["process"]["figures"]
    text = " ".join(stderr.split())  # the table may wrap a row
    assert (f"RMS {f['error_rms_um']:.2f} µm, max {f['error_max_um']:.2f} µm over "
            f"{f['scored_cycles']} droplets") in text
    assert (f"head ({f['final_offset_x_um']:+.2f}, {f['final_offset_y_um']:+.2f}) µm, drive "
            f"{f['final_drive_offset_V']:+.3f} V") in text
    for name in ("landing_error_x_um", "speed_m_s", "angle_deg", "angle_x_deg", "angle_y_deg"):
        assert f"nozzle 0: {name}" in text

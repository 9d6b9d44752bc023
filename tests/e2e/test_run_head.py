"""`dropwatch run` on the simulated head (configs/sim-head.yaml): it monitors a field's nozzles in
their firing patterns, shows them on the status line, and a dead nozzle among them raises
nozzle_fault naming it and no other."""

import sqlite3
from pathlib import Path

import pytest
import yaml

from dropwatch.cli.main import main

SIM_HEAD = Path(__file__).parents[2] / "configs" / "sim-head.yaml"
# The second field of row A holds A9, which the simulated head has dead.
WATCHED = ["A8", "A9", "A10"]


def head_config(folder: Path) -> Path:
    data = yaml.safe_load(SIM_HEAD.read_text())
    data["calibration"]["frames_per_point"] = 1  # fast: one frame a point
    data["head"]["monitor_nozzles"] = WATCHED
    data["process"]["clog_cycles"] = 2
    data["record"] = {"path": str(folder / "run.sqlite")}
    data["delivery"] = {"outbox_path": str(folder / "outbox.sqlite")}
    path = folder / "head.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_run_on_the_sim_head_monitors_its_nozzles_and_names_the_dead_one(tmp_path, capsys):
    assert "A9" in yaml.safe_load(SIM_HEAD.read_text())["strobe"]["dead_nozzles"]
    assert main(["run", str(head_config(tmp_path)), "--cycles", "4"]) == 0
    err = capsys.readouterr().err
    assert "head 3 nozzles: 2 ok, A9 clogged" in err
    assert (tmp_path / "run.calibration.yaml").exists()
    db = sqlite3.connect(tmp_path / "run.sqlite")
    # fire_every 2: A9 alone, then A8 and A10, in turn; each droplet row names its nozzle
    rows = db.execute("SELECT cycle, nozzle, status FROM droplets WHERE delay_us = 400 "
                      "ORDER BY rowid").fetchall()
    assert rows == [(0, "A9", "missing"), (1, "A8", "ok"), (1, "A10", "ok"),
                    (2, "A9", "missing"), (3, "A8", "ok"), (3, "A10", "ok")]
    faults = db.execute("SELECT cycle, message FROM events WHERE kind = 'nozzle_fault'"
                        ).fetchall()
    assert faults == [(2, "nozzle A9: clogged: no droplet in 2 cycles in a row")]
    speeds = db.execute("SELECT nozzle, speed_m_s FROM nozzle_cycles WHERE speed_m_s IS NOT "
                        "NULL").fetchall()
    assert {n for n, _ in speeds} == {"A8", "A10"}
    assert all(speed == pytest.approx(1.0, abs=0.05) for _, speed in speeds)


def test_a_head_with_a_strobe_that_cannot_choose_nozzles_is_a_one_line_error_at_start(
        tmp_path, capsys, monkeypatch):
    from dropwatch_plugins.sim import devices

    monkeypatch.delattr(devices.SimHeadStrobe, "select_nozzles")
    assert main(["run", str(head_config(tmp_path)), "--cycles", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    # one line, before calibrating (which prints its own line) and before the record's run
    assert len(err) == 1 and err[0].startswith("dropwatch: error: ")
    assert "cannot choose which nozzles fire (no select_nozzles)" in err[0]
    assert not (tmp_path / "run.calibration.yaml").exists()  # as the run above saves it

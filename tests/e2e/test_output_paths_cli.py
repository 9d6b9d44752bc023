"""Every path a command will write, checked before its long work (issue 15 item 5): the record,
the outbox, the run's calibration and ``--report``, and every ``--out`` (simulate, calibrate,
detect, measure, evaluate). A path that cannot be written is exit 2 and one line naming it; the
work (building the rig, calibrating, measuring, evaluating) is a tripwire that must not be
reached. The cases fail for root too: a path under a regular file, a folder where a file goes."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from dropwatch.cli import evaluate_command, offline_commands, run_command
from dropwatch.storage.datasets import Row, write_dataset, write_image
from dropwatch.types import Polarity, ViewRect

from cli_helpers import run, sim_run_config


def tripwire(monkeypatch, module, *names):
    for name in names:
        def reached(*args, _name=name, **kwargs):
            raise AssertionError(f"{_name} was reached: the path was not checked before it")
        monkeypatch.setattr(module, name, reached)


def refused(capsys, *argv) -> str:
    code, _, err = run(capsys, *argv)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert err.startswith("dropwatch: error: "), err
    return err.strip().removeprefix("dropwatch: error: ")


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "a-file"
    path.write_text("not a folder\n")
    return path


@pytest.fixture
def no_rig(monkeypatch):
    tripwire(monkeypatch, run_command, "build_rig")
    tripwire(monkeypatch, offline_commands, "build_rig", "calibrate_rig", "record")
    tripwire(monkeypatch, offline_commands.measure_dataset, "open_replay_rig")


def test_run_report_path_that_is_a_file_is_one_line_before_calibrating(tmp_path, capsys, a_file,
                                                                       no_rig):
    config = sim_run_config(tmp_path)
    assert refused(capsys, "run", config, "--cycles", 1, "--report", a_file) == \
        f"--report {a_file}: is a file, not a folder"
    assert refused(capsys, "run", config, "--cycles", 1, "--report", a_file / "r") == \
        f"--report {a_file / 'r'}: cannot create the folder ({a_file} is a file, not a folder)"
    assert not (tmp_path / "run.sqlite").exists()  # the record was not opened: no empty run


def test_run_save_calibration_under_a_file_is_one_line_before_calibrating(tmp_path, capsys,
                                                                          a_file, no_rig):
    config = sim_run_config(tmp_path)
    assert refused(capsys, "run", config, "--cycles", 1, "--save-calibration",
                   a_file / "cal.yaml") == \
        f"--save-calibration {a_file / 'cal.yaml'}: its folder {a_file} is a file, not a folder"
    assert not (tmp_path / "run.sqlite").exists()


def test_run_record_and_outbox_under_a_file_are_one_line_before_calibrating(tmp_path, capsys,
                                                                            a_file, no_rig):
    """Fixed by issue 14 (the record and outbox are opened before the rig); kept as the
    regression test of issue 15's case, now through the shared path check."""
    config = sim_run_config(tmp_path)
    record = a_file / "run.sqlite"
    assert refused(capsys, "run", config, "--cycles", 1, "--record", record,
                   "--save-calibration", tmp_path / "cal.yaml") == \
        f"record {record}: its folder {a_file} is a file, not a folder"
    text = config.read_text().replace(str(tmp_path / "outbox.sqlite"), str(a_file / "ob.sqlite"))
    config.write_text(text)
    assert refused(capsys, "run", config, "--cycles", 1) == \
        f"outbox {a_file / 'ob.sqlite'}: its folder {a_file} is a file, not a folder"


def test_an_empty_file_as_the_record_is_a_new_record(tmp_path, capsys, sim_calibration):
    """A 0-byte file is an empty SQLite database: the run fills it, as it would a new file."""
    config = sim_run_config(tmp_path)
    record = tmp_path / "empty.sqlite"
    record.write_bytes(b"")
    code, _, err = run(capsys, "run", config, "--cycles", 2, "--record", record,
                       "--calibration", sim_calibration)
    assert code == 0, err
    with sqlite3.connect(record) as db:
        assert db.execute("SELECT count(*) FROM runs").fetchone()[0] == 1
        assert db.execute("SELECT count(*) FROM cycles").fetchone()[0] == 2


def test_calibrate_out_that_is_a_folder_or_under_a_file_is_one_line_before_calibrating(
        tmp_path, capsys, a_file, no_rig):
    config = sim_run_config(tmp_path)
    assert refused(capsys, "calibrate", config, "--out", tmp_path) == \
        f"--out {tmp_path}: is a folder, not a file; use a file path"
    folder = stereo_dataset(tmp_path / "ds")
    assert refused(capsys, "calibrate", "--dataset", folder, "--out", a_file / "cal.yaml") == \
        f"--out {a_file / 'cal.yaml'}: its folder {a_file} is a file, not a folder"


def stereo_dataset(folder):
    views = (ViewRect("real", 0, 0, 8, 6), ViewRect("mirror", 8, 0, 8, 6))
    write_image(folder, "0.png", np.zeros((6, 16), np.uint8))
    return write_dataset(folder, [Row(0, "0.png", (0.0, 0.0, 0.0), 400.0)],
                         polarity=Polarity.DARK, views=views)


def test_detect_and_measure_out_that_cannot_be_written_are_one_line_before_measuring(
        tmp_path, capsys, a_file, no_rig):
    folder = stereo_dataset(tmp_path / "ds")
    assert refused(capsys, "detect", "--dataset", folder, "--out", a_file / "d.csv") == \
        f"--out {a_file / 'd.csv'}: its folder {a_file} is a file, not a folder"
    assert refused(capsys, "measure", "--dataset", folder, "--calibration", tmp_path / "c.yaml",
                   "--out", tmp_path) == \
        f"--out {tmp_path}: is a folder, not a file; use a file path"


def test_simulate_out_under_a_file_is_one_line_before_recording(tmp_path, capsys, a_file,
                                                                no_rig):
    assert refused(capsys, "simulate", "--out", a_file / "ds") == \
        f"--out {a_file / 'ds'}: cannot create the folder ({a_file} is a file, not a folder)"


def test_evaluate_out_that_is_a_file_is_one_line_before_evaluating(tmp_path, capsys, a_file,
                                                                   monkeypatch):
    tripwire(monkeypatch, evaluate_command, "EvalContext", "_run_sections")
    assert refused(capsys, "evaluate", "--quick", "--sections", "timing", "--out", a_file) == \
        f"--out {a_file}: is a file, not a folder"


def test_evaluate_dataset_whose_calibration_file_would_be_a_folder_is_one_line(
        tmp_path, capsys, monkeypatch):
    """With --dataset and no --calibration, the calibration made is saved as
    OUT/calibration.yaml: that path is checked with the report's."""
    tripwire(monkeypatch, evaluate_command, "EvalContext", "_run_sections", "load_dataset")
    out = tmp_path / "report"
    (out / "calibration.yaml").mkdir(parents=True)
    assert refused(capsys, "evaluate", "--dataset", tmp_path / "ds", "--out", out) == \
        f"--out {out / 'calibration.yaml'}: is a folder, not a file; use a file path"

"""`dropwatch run` end to end on the simulated rig, as a newcomer runs it."""

import fcntl
import os
import sqlite3
import subprocess
import sys

import numpy as np
import pytest

from dropwatch.cli.main import main
from dropwatch.plugin_host import build_registry, make_plugin_manager


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "dropwatch", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """One real `dropwatch run` of the embedded default rig, shared by the tests below."""
    cwd = tmp_path_factory.mktemp("run")
    proc = run_cli("run", "--cycles", "12", cwd=cwd)
    return cwd, proc


def test_default_run_calibrates_monitors_and_records(first_run):
    cwd, proc = first_run
    assert proc.returncode == 0, proc.stderr
    assert "calibrated: 27 points" in proc.stderr
    assert "dropwatch run summary" in proc.stderr and "24 of 24" in proc.stderr
    db = sqlite3.connect(cwd / "dropwatch-run.sqlite")
    rows = db.execute("SELECT status, x_um, y_um, z_um, delay_us FROM droplets").fetchall()
    assert len(rows) == 24 and {r[0] for r in rows} == {"ok"}
    first = np.array([r[1:4] for r in rows if r[4] == 400])
    # The stage parks at the cube centre, approached like the calibration: within a micrometre.
    assert np.abs(first).max() < 1.0
    speeds = [r[0] for r in db.execute("SELECT speed_m_s FROM cycles")]
    assert len(speeds) == 12 and np.allclose(speeds, 1.0, atol=0.02)  # sim default 1 m/s at 42 V
    assert (cwd / "dropwatch-run.calibration.yaml").exists()


def test_run_with_saved_calibration_and_a_rig_mismatch(first_run, repo_root, tmp_path, capsys):
    cwd, _ = first_run
    cal = str(cwd / "dropwatch-run.calibration.yaml")
    record = str(tmp_path / "again.sqlite")
    assert main(["run", "--cycles", "2", "--calibration", cal, "--record", record]) == 0
    assert "calibrated:" not in capsys.readouterr().err  # it did not calibrate again
    other = str(repo_root / "configs" / "sim-frontlit.yaml")
    assert main(["run", other, "--cycles", "1", "--calibration", cal, "--record", record]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "made for rig 'sim-backlit-45'" in err[0]


def test_config_error_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "rig.yaml"
    bad.write_text("rig: {name: r}\nscene: {views: {real: [0,0,320,480], mirror: [320,0,320,480]}}\n"
                  "stage: {type: simm}\nstrobe: {type: sim}\ncamera: {type: sim}\n"
                  "detector: {type: paper}\n")
    proc = run_cli("run", str(bad), "--cycles", "1", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    stages = ", ".join(build_registry(make_plugin_manager()).names("stage"))
    assert "sim" in stages and "replay" in stages
    assert lines == [f"dropwatch: error: {bad}: stage.type: 'simm' is not a known stage plugin; "
                     f"valid choices: {stages}"]


@pytest.mark.parametrize("variant", ["sim-frontlit.yaml", "sim-steep-mirror.yaml"])
def test_rig_variants_run(variant, repo_root, tmp_path, capsys):
    record = tmp_path / "v.sqlite"
    assert main(["run", str(repo_root / "configs" / variant), "--cycles", "3",
                 "--record", str(record)]) == 0
    assert "6 of 6" in capsys.readouterr().err


def test_plugins_into_a_reader_that_stops_early_ends_quietly(tmp_path):
    # `dropwatch plugins | head -1`: the pipe closes after the first line. The pipe holds one
    # page, far less than the listing, so the command is still writing when it closes.
    read_end, write_end = os.pipe()
    fcntl.fcntl(write_end, fcntl.F_SETPIPE_SZ, 4096)
    proc = subprocess.Popen([sys.executable, "-m", "dropwatch", "plugins", "--settings"],
                            stdout=write_end, stderr=subprocess.PIPE, cwd=tmp_path)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as reader:
        first = reader.readline()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 1
    assert first.startswith(b"stage.type:") and err == ""

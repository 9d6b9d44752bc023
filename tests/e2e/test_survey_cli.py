"""`dropwatch survey` (issue 17) on the simulated head (configs/sim-head.yaml: 2 rows of 32
nozzles, 2 dead, 2 weak, 2 misdirected planted): it finds exactly the planted nozzles, its
per-nozzle speeds and angles agree with the simulator's truth, it writes the map, the printer
files and the trims, it resumes an interrupted survey, and bad input is one line.

Bounds: one nozzle's own precision. Speed and angles: within 4 standard errors of a nozzle's
mean over its cycles, a droplet's two-delay speed scattering by √2·0.25 µm / 300 µm = 0.12 %
(the droplets' 0.25 µm jitter over the 300 µm between the delays at 1 m/s) and its angle by
0.068° per axis: what one nozzle of the one-nozzle rig scatters by (20 cycles: 0.038 % and
0.009–0.014°, measured). Volume: within 2 %, the sweep's
bound for one droplet (the fitted calibration's scale): every nozzle's, so no sizer window held a
neighbouring droplet (fire_every 2: 80 px apart)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from dropwatch.cli.common import EXIT_INPUT
from dropwatch.config import load_config
from dropwatch.monitor.rig import build_rig
from dropwatch.plugin_host import build_registry, make_plugin_manager

from dropwatch.cli.main import main

from cli_helpers import read_csv, run

REPO = Path(__file__).resolve().parents[2]
SIM_HEAD = REPO / "configs" / "sim-head.yaml"
DROPLETS = 3
JITTER_UM, DT_US = 0.25, 300.0
ANGLE_SE_DEG = math.degrees(math.sqrt(2) * JITTER_UM / DT_US) / math.sqrt(DROPLETS)
SPEED_REL = math.sqrt(2) * JITTER_UM / DT_US / math.sqrt(DROPLETS) * 4
VOLUME_REL = 0.02


def truth_of(config_path) -> dict:
    registry = build_registry(make_plugin_manager())
    rig = build_rig(load_config(config_path, registry), registry)
    try:
        return rig.strobe.nozzle_truth()
    finally:
        rig.close()


@pytest.fixture(scope="module")
def head_calibration(tmp_path_factory) -> str:
    """One calibration of the simulated head's rig: the 27-point cube on one frame a point
    (a calibration depends on the camera and the views alone, which this config shares)."""
    folder = tmp_path_factory.mktemp("sim-head-cal")
    data = yaml.safe_load(SIM_HEAD.read_text())
    data["calibration"]["frames_per_point"] = 1
    (folder / "rig.yaml").write_text(yaml.safe_dump(data))
    cal = folder / "cal.yaml"
    assert main(["calibrate", str(folder / "rig.yaml"), "--out", str(cal)]) == 0
    return str(cal)


@pytest.fixture(scope="module")
def surveyed(tmp_path_factory, head_calibration):
    out = tmp_path_factory.mktemp("survey") / "out"
    t0 = time.monotonic()
    code = main(["survey", str(SIM_HEAD), "--calibration", head_calibration, "--out", str(out),
                 "--droplets", str(DROPLETS)])
    assert code == 0
    return {"out": out, "rows": read_csv(out / "survey.csv"), "truth": truth_of(SIM_HEAD),
            "seconds": time.monotonic() - t0}


def test_the_survey_finds_exactly_the_planted_nozzles(surveyed):
    found = {r["nozzle"]: r["state"] for r in surveyed["rows"] if r["state"] != "ok"}
    planted = {n: t["state"] for n, t in surveyed["truth"].items() if t["state"] != "ok"}
    assert set(planted.values()) == {"dead", "weak", "misdirected"}
    assert found == planted
    assert [r["nozzle"] for r in surveyed["rows"]] == list(surveyed["truth"])
    fields = json.loads((surveyed["out"] / "survey.json").read_text())["fields_surveyed"]
    assert len(fields) == 12  # and every droplet of every frame went to its own nozzle:
    assert all(f["strays"] == 0 and f["ambiguous_frames"] == 0 for f in fields)


def test_speeds_angles_and_volumes_agree_with_the_truth(surveyed):
    errors = []
    for r in surveyed["rows"]:
        t = surveyed["truth"][r["nozzle"]]
        if t["speed_m_s"] is None:
            assert r["speed_m_s"] == "" and float(r["jetting_fraction"]) == 0.0
            continue
        errors.append((float(r["speed_m_s"]) / t["speed_m_s"] - 1,
                       float(r["angle_x_deg"]) - t["angle_x_deg"],
                       float(r["angle_y_deg"]) - t["angle_y_deg"],
                       float(r["volume_pl"]) / t["volume_pl"] - 1))
    e = np.abs(np.array(errors))
    assert len(e) == 62
    assert e[:, 0].max() < SPEED_REL, e[:, 0].max()
    assert e[:, 1:3].max() < 4 * ANGLE_SE_DEG, e[:, 1:3].max()
    assert e[:, 3].max() < VOLUME_REL, e[:, 3].max()


def test_the_printer_files_mask_the_bad_nozzles(surveyed):
    out = surveyed["out"]
    bad = {n for n, t in surveyed["truth"].items() if t["state"] != "ok"}
    rows = dict(ln.split() for ln in (out / "nozzle-mask.txt").read_text().splitlines()
                if not ln.startswith("#"))
    masked = {f"{row}{i + 1}" for row, digits in rows.items() for i, d in enumerate(digits)
              if d == "0"}
    assert masked == bad and all(len(d) == 32 for d in rows.values())
    macro = (out / "dropwatch_nozzle_mask.cfg").read_text()
    assert "[gcode_macro DROPWATCH_NOZZLE_MASK]" in macro
    page = (out / "survey.html").read_text()
    assert page.count("class='n' style=") == 64 + 5  # every nozzle, and the legend's five


def test_the_trims_come_from_the_measured_drive_slope(surveyed):
    """The sim strobe exposes drive_voltage_V: the slope is measured (the sim's speed rises by
    speed_per_volt_m_s 0.05 per volt) and each trim brings its nozzle to the median speed."""
    doc = json.loads((surveyed["out"] / "survey.json").read_text())
    assert doc["speed_per_volt_m_s"] == pytest.approx(0.05, rel=0.05)
    trims = read_csv(surveyed["out"] / "trims.csv")
    assert len(trims) == 62
    median = doc["limits"]["median_speed_m_s"]
    for t in trims:
        assert float(t["speed_m_s"]) + doc["speed_per_volt_m_s"] * float(t["trim_V"]) == \
            pytest.approx(median, abs=1e-5)


def small_head(folder: Path, count: int = 6) -> Path:
    """sim-head with rows of ``count`` nozzles (6: one field a row) and no planted faults."""
    data = yaml.safe_load(SIM_HEAD.read_text())
    for row in data["head"]["rows"]:
        row["count"] = count
    data["strobe"].update(dead_nozzles=[], weak_nozzles={}, misdirected_nozzles={})
    path = folder / "small-head.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def recording(ticks):
    """A stand-in for the console's progress bar that keeps every (done, total) it is given."""
    import contextlib

    @contextlib.contextmanager
    def bar(console, label):
        yield lambda done, total: ticks.append((done, total))
    return bar


def test_an_interrupted_survey_resumes_from_its_finished_fields(tmp_path, capsys,
                                                                 monkeypatch, head_calibration):
    from dropwatch.survey.procedure import Surveyor

    config, out = small_head(tmp_path, 12), tmp_path / "out"  # 4 fields
    real, calls = Surveyor.survey_field, []

    def stopping(self, field, **kw):
        calls.append(field.number)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, field, **kw)

    args = ["survey", config, "--calibration", head_calibration, "--out", out, "--droplets", 2,
            "--speed-per-volt-m-s", 0.05]
    monkeypatch.setattr(Surveyor, "survey_field", stopping)
    code, _, err = run(capsys, *args)
    assert code == 130
    assert "survey-state.json holds 2 of 4 finished fields" in err and len(err.splitlines()) == 1
    first = (out / "survey-state.json").read_text()
    surveyed_now, ticks = [], []
    monkeypatch.setattr(Surveyor, "survey_field",
                        lambda self, f, **kw: surveyed_now.append(f.number) or real(self, f, **kw))
    monkeypatch.setattr("dropwatch.cli.survey_command.progress_bar", recording(ticks))
    code, _, err = run(capsys, *args)
    assert code == 0, err
    assert surveyed_now == [3, 4]
    # the bar counts cycles: 4 fields × 2 patterns × 2 droplets; a finished field at once
    assert ticks[:3] == [(4, 16), (8, 16), (9, 16)] and ticks[-1] == (16, 16)
    assert "resuming" in err and "2 of 4 fields done" in err
    before, after = json.loads(first)["fields"], json.loads(
        (out / "survey-state.json").read_text())["fields"]
    assert set(after) == {"1", "2", "3", "4"} and after["1"] == before["1"]
    assert len(read_csv(out / "survey.csv")) == 24


def test_a_state_of_another_survey_is_refused_with_resume_and_replaced_without(
        tmp_path, capsys, monkeypatch, head_calibration):
    from dropwatch.survey.procedure import Surveyor

    config, out = small_head(tmp_path), tmp_path / "out"
    base = ["survey", config, "--calibration", head_calibration, "--out", out,
            "--speed-per-volt-m-s", 0.05]
    assert run(capsys, *base, "--droplets", 1)[0] == 0
    code, _, err = run(capsys, *base, "--droplets", 2, "--resume")
    assert code == EXIT_INPUT and len(err.splitlines()) == 1
    assert "--resume:" in err and "another config, calibration or --droplets" in err
    surveyed_now = []
    real = Surveyor.survey_field
    monkeypatch.setattr(Surveyor, "survey_field",
                        lambda self, f, **kw: surveyed_now.append(f.number) or real(self, f, **kw))
    code, _, err = run(capsys, *base, "--droplets", 2)
    assert code == 0 and "starting afresh" in err and surveyed_now == [1, 2]


def test_off_a_terminal_it_prints_one_summary_line(tmp_path, capsys, head_calibration):
    code, out, err = run(capsys, "survey", small_head(tmp_path), "--calibration",
                         head_calibration, "--out", tmp_path / "o", "--droplets", 1,
                         "--speed-per-volt-m-s", 0.05)
    assert code == 0 and out == ""
    assert len(err.splitlines()) == 1 and err.startswith("survey: 12 nozzles in 2 fields")


def test_a_config_without_a_head_is_one_line(tmp_path, capsys):
    code, _, err = run(capsys, "survey", "--out", tmp_path / "o")
    assert code == EXIT_INPUT and len(err.splitlines()) == 1
    assert "head: missing section" in err


def test_a_strobe_that_cannot_fire_patterns_is_one_line(tmp_path, capsys, monkeypatch,
                                                         head_calibration):
    registry = build_registry(make_plugin_manager())
    rig = build_rig(load_config(SIM_HEAD, registry), registry)
    rig.close()
    monkeypatch.delattr(type(rig.strobe), "select_nozzles")
    code, _, err = run(capsys, "survey", SIM_HEAD, "--calibration", head_calibration,
                       "--out", tmp_path / "o")
    assert code == EXIT_INPUT and len(err.splitlines()) == 1
    assert "has no select_nozzles" in err and "strobe.type: 'sim'" in err


@pytest.mark.parametrize("argv, says", [
    (["--droplets", "0"], "--droplets: '0' is invalid: must be a whole number >= 1"),
    (["--speed-per-volt-m-s", "-1"], "--speed-per-volt-m-s: '-1' is invalid"),
    (["--resume"], "--resume:"),
])
def test_bad_arguments_are_one_line(tmp_path, capsys, argv, says):
    code, _, err = run(capsys, "survey", SIM_HEAD, "--out", tmp_path / "o", *argv)
    assert code == EXIT_INPUT and len(err.splitlines()) == 1 and says in err


def test_the_page_shows_each_pattern_s_first_frame(surveyed):
    """24 patterns (12 fields of odd and even nozzles), four panels a line: six lines, each a
    panel's two views of a field's six nozzles."""
    import base64
    import re

    import cv2

    page = (surveyed["out"] / "survey.html").read_text()
    images = re.findall(r"base64,([^']+)'", page)
    assert len(images) == 2
    strip = cv2.imdecode(np.frombuffer(base64.b64decode(images[1]), np.uint8),
                         cv2.IMREAD_GRAYSCALE)
    # the lines are parted by 8 white rows (each line's own label band starts white too)
    white = np.r_[False, (strip == 255).all(axis=1), False].astype(int)
    edges = np.flatnonzero(np.diff(white))
    runs = edges[1::2] - edges[::2]
    assert int((runs >= 8).sum()) == 6 and "first frame at the first delay" in page


def test_sigterm_leaves_a_state_the_next_run_resumes(tmp_path, capsys, head_calibration):
    """The real command and the real signal: stopped between fields, it exits 143 saying what
    it kept, and the same command goes on from there."""
    import signal
    import subprocess
    import sys

    config, out = small_head(tmp_path, 12), tmp_path / "out"
    # 12 cycles a pattern: a field takes ~0.3 s, time enough to see one finished and stop it
    args = ["survey", config, "--calibration", head_calibration, "--out", out, "--droplets",
            12, "--speed-per-volt-m-s", 0.05]
    proc = subprocess.Popen([sys.executable, "-m", "dropwatch", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    state, deadline = out / "survey-state.json", time.monotonic() + 90
    while time.monotonic() < deadline and proc.poll() is None:
        if state.exists() and json.loads(state.read_text())["fields"]:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, err
    kept = len(json.loads(state.read_text())["fields"])
    assert 1 <= kept < 4
    assert err.splitlines()[-1] == (f"dropwatch: terminated (SIGTERM); {state} holds {kept} of "
                                    "4 finished fields; the same command resumes from them")
    code, _, err = run(capsys, *args)
    assert code == 0 and f"{kept} of 4 fields done" in err
    assert len(read_csv(out / "survey.csv")) == 24

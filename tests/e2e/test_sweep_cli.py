"""`dropwatch sweep` (issue 16) on the simulated rig: the delay steps' positions, speeds, volume
and satellites, and the drive steps' speed against the simulator's truth (its speed rises by
``speed_per_volt_m_s`` per volt), the filmstrip and the page; bad arguments are one line.

The satellite trails 80 µm behind the droplet, inside the droplet's 96 px silhouette window
(the droplet is sized with it painted out), so every step has both a volume and a satellite to
check. Bounds: speed within 0.5 % of the truth per step (the
two-delay speed of 2 droplets; 0.25 µm jitter over 200–300 µm), the volume of the 60 µm
droplet within 2 % (measured −0.8 to −1.2 %: the fitted calibration's scale), the 15 µm
satellite's within 5 % (measured −1.9 to +1.7 %). The sweep took 5.9 s (8.3 s with start-up)
with the calibration given."""

from __future__ import annotations

import base64
import math
import re
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from dropwatch.cli.common import EXIT_INPUT
from dropwatch.cli.main import main
from dropwatch.config import load_yaml

from cli_helpers import read_csv, run

REPO = Path(__file__).resolve().parents[2]
SAT_UM, GAP_UM, DROP_UM = 15.0, 80.0, 60.0
SPEED_PER_V, REF_V, REF_SPEED = 0.05, 42.0, 1.0
TILT_DEG = (0.2, -0.1)


def truth_speed(volts: float) -> float:
    lateral = [REF_SPEED * math.tan(math.radians(t)) for t in TILT_DEG]
    return math.hypot(REF_SPEED + SPEED_PER_V * (volts - REF_V), *lateral)


@pytest.fixture(scope="module")
def swept(tmp_path_factory, sim_calibration):
    folder = tmp_path_factory.mktemp("sweep")
    data, _ = load_yaml(None)
    data["strobe"].update(satellite_probability=1.0, satellite_count=1,
                          satellite_diameter_um=SAT_UM, satellite_gap_um=GAP_UM)
    config = folder / "rig.yaml"
    config.write_text(yaml.safe_dump(data))
    out = folder / "out"
    t0 = time.monotonic()
    code = main(["sweep", str(config), "--calibration", sim_calibration, "--out", str(out),
                 "--delay-from-us", "0", "--delay-to-us", "600", "--delay-step-us", "200",
                 "--drive-from-V", "40", "--drive-to-V", "44", "--drive-step-V", "2",
                 "--frames-per-step", "2"])
    assert code == 0
    rows = read_csv(out / "sweep.csv")
    return {"out": out, "rows": rows, "seconds": time.monotonic() - t0}


def test_sweep_writes_one_row_per_step_with_units_in_its_columns(swept):
    rows = swept["rows"]
    assert [(r["sweep"], r["step"]) for r in rows] == [
        ("delay", "0"), ("delay", "1"), ("delay", "2"), ("delay", "3"),
        ("drive", "0"), ("drive", "1"), ("drive", "2")]
    header = list(rows[0])
    for c in ("delay_us", "drive_voltage_V", "speed_m_s", "volume_pl", "ligament_length_um",
              "break_off_us", "satellite_volume_pl", "x_um", "z_um"):
        assert c in header


def test_delay_steps_follow_the_flight_with_its_speed_volume_and_satellite(swept):
    delay = [r for r in swept["rows"] if r["sweep"] == "delay"]
    assert [float(r["delay_us"]) for r in delay] == [0.0, 200.0, 400.0, 600.0]
    # at 0 µs the droplet is still on the nozzle: not located, its formation from the flight
    assert delay[0]["located"] == "0" and delay[0]["predicted"] == "2"
    assert delay[0]["attached_fraction"] == "1"
    z = [float(r["z_um"]) for r in delay[1:]]
    assert np.diff(z) == pytest.approx([-200.0, -200.0], abs=2.0)
    for r in delay[1:]:
        assert r["located"] == "2" and r["attached_fraction"] == "0"
        assert float(r["speed_m_s"]) == pytest.approx(truth_speed(REF_V), rel=0.005)
        assert float(r["volume_pl"]) == pytest.approx(math.pi / 6 * DROP_UM**3 / 1000,
                                                      rel=0.02)
        assert r["satellites"] == "1"  # at 200 µs and on: 80 µm behind, out of the nozzle
        assert float(r["satellite_volume_pl"]) == pytest.approx(
            math.pi / 6 * SAT_UM**3 / 1000, rel=0.05)
    # break-off: midway between the last attached (0 µs) and first detached (200 µs) delay
    assert {r["break_off_us"] for r in delay} == {"100"}


def test_drive_steps_give_the_jetting_window_the_sim_jets(swept):
    drive = [r for r in swept["rows"] if r["sweep"] == "drive"]
    volts = [float(r["drive_voltage_V"]) for r in drive]
    speeds = [float(r["speed_m_s"]) for r in drive]
    assert volts == [40.0, 42.0, 44.0]
    assert speeds == pytest.approx([truth_speed(v) for v in volts], rel=0.005)
    slope = np.polyfit(volts, speeds, 1)[0]
    assert slope == pytest.approx(SPEED_PER_V, rel=0.05)
    for r in drive:
        assert r["satellites"] == "1" and r["satellites_merging"] == "0"
        assert float(r["volume_pl"]) == pytest.approx(math.pi / 6 * DROP_UM**3 / 1000,
                                                      rel=0.02)


def test_sweep_writes_a_filmstrip_and_a_page_with_its_plots(swept):
    out = swept["out"]
    strip = cv2.imread(str(out / "filmstrip.png"), cv2.IMREAD_UNCHANGED)
    assert strip is not None and strip.ndim == 2
    # four delays, each the two views' 72 px strips; the flight's 1000 µm is ~400 px tall
    assert strip.shape[1] == 4 * (2 * 72 + 2) + 3 * 8 and strip.shape[0] > 400
    page = (out / "sweep.html").read_text()
    images = re.findall(r"data:image/png;base64,([A-Za-z0-9+/=]+)", page)
    assert len(images) == 3  # the filmstrip, against the delay, against the drive
    for data in images:
        img = cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[0] > 100
    assert "break-off at 100" in page


@pytest.mark.parametrize("argv, expected", [
    (["--delay-step-us", "0"], "--delay-step-us: '0' is invalid: must be a finite number > 0"),
    (["--frames-per-step", "0"], "--frames-per-step: '0' is invalid: must be a whole number"),
    (["--delay-from-us", "500", "--delay-to-us", "100"],
     "--delay-to-us (100) is below --delay-from-us (500)"),
    (["--drive-from-V", "0", "--drive-to-V", "100", "--drive-step-V", "0.1"],
     "--drive-step-V 0.1 makes 1001 steps"),
    (["--delay-from-us", "100", "--delay-to-us", "30000", "--delay-step-us", "29900"],
     "the strobe refuses a delay of 30000 µs"),
    (["--no-drive", "--drive-step-V", "1"], "--no-drive: given with"),
])
def test_bad_sweep_arguments_exit_2_with_one_line(capsys, tmp_path, sim_calibration, argv,
                                                  expected):
    code, _, err = run(capsys, "sweep", "--calibration", sim_calibration, "--out",
                       tmp_path / "o", "--frames-per-step", "1", *argv)
    assert code == EXIT_INPUT
    lines = err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], err
    assert not (tmp_path / "o" / "sweep.csv").exists()


@pytest.fixture(scope="module")
def formation_swept(tmp_path_factory):
    """The sweep of configs/sim-formation.yaml (a tail until 120 µs, a 4 pl satellite falling
    behind, +3 pl and +0.05 m/s per volt), calibrating on one frame a point."""
    source = REPO / "configs" / "sim-formation.yaml"
    if not source.exists():
        pytest.skip("configs/sim-formation.yaml is not in this checkout yet")
    data = yaml.safe_load(source.read_text())
    data["calibration"]["frames_per_point"] = 1
    folder = tmp_path_factory.mktemp("formation-sweep")
    config = folder / "rig.yaml"
    config.write_text(yaml.safe_dump(data))
    out = folder / "out"
    assert main(["sweep", str(config), "--out", str(out), "--delay-from-us", "40",
                 "--delay-to-us", "200", "--delay-step-us", "40", "--drive-from-V", "40",
                 "--drive-to-V", "44", "--drive-step-V", "2", "--frames-per-step", "2"]) == 0
    return data["strobe"], read_csv(out / "sweep.csv")


def test_the_formation_sweep_finds_the_break_off_ligament_and_satellite(formation_swept):
    strobe, rows = formation_swept
    delay = [r for r in rows if r["sweep"] == "delay"]
    assert [float(r["delay_us"]) for r in delay] == [40.0, 80.0, 120.0, 160.0, 200.0]
    # attached at 40 and 80 µs, broken off from 120 µs: the break-off lies between
    assert [r["attached_fraction"] for r in delay] == ["1", "1", "0", "0", "0"]
    assert {r["break_off_us"] for r in delay} == {"100"}
    assert strobe["break_off_us"] == 120  # in the interval 100 ± 20 µs
    # the ligament spans the tip to the droplet's upper pole: it grows with the delay
    lig = [float(r["ligament_length_um"]) for r in delay[:2]]
    assert lig[1] - lig[0] == pytest.approx(40.0, abs=1.0)  # 1 m/s for 40 µs
    for r in delay[2:]:
        assert float(r["ligament_length_um"]) == 0.0
        assert r["satellites"] == "1"
        assert float(r["satellite_volume_pl"]) == pytest.approx(strobe["satellite_volume_pl"],
                                                                rel=0.05)
    drive = [r for r in rows if r["sweep"] == "drive"]
    speeds = [float(r["speed_m_s"]) for r in drive]
    assert np.polyfit([40.0, 42.0, 44.0], speeds, 1)[0] == pytest.approx(SPEED_PER_V, rel=0.05)
    assert all(r["satellites_merging"] == "0" for r in drive)  # it falls behind
    # the volume follows the drive: +volume_per_volt_pl a volt about 100 pl at 42 V
    volumes = [float(r["volume_pl"]) for r in drive]
    assert volumes[1] == pytest.approx(strobe["droplet_volume_pl"], rel=0.03)
    assert np.polyfit([40.0, 42.0, 44.0], volumes, 1)[0] == pytest.approx(
        strobe["volume_per_volt_pl"], rel=0.1)

"""Satellites in ``dropwatch measure`` (issue 16): each frame's satellite count and their total
volume, on simulated datasets whose satellites are known; empty, with the message saying why,
where the droplet could not be analysed.

Bound: the total of two 15 µm satellites (3.53 pl) within 6 % of the truth per frame and 2 % on
average; measured through a calibration fitted by ``dropwatch calibrate`` (its local scale
0.3–0.55 % under the simulator's: ~1.2 % in volume): mean −0.4 %, largest 2.9 % over 8
frames. The droplet, sized with its satellites painted out, measured 0.24–0.43 % under 60 µm."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import yaml

from dropwatch.cli.main import main
from dropwatch.config import load_yaml

from cli_helpers import read_csv
from test_offline_cli import derive

SAT_UM = 15.0
SAT_PL = math.pi / 6 * SAT_UM**3 / 1000


def simulate(tmp_path, name, **strobe):
    data, _ = load_yaml(None)
    data["strobe"] = {**data["strobe"], **strobe}
    config = tmp_path / f"{name}.yaml"
    config.write_text(yaml.safe_dump(data))
    ds = tmp_path / name
    assert main(["simulate", str(config), "--out", str(ds), "--frames", "4",
                 "--delays", "400,600", "--seed", "3"]) == 0
    return ds


def measure(dataset, cal, out):
    assert main(["measure", "--dataset", str(dataset), "--calibration", str(cal), "--out",
                 str(out), "--jobs", "1"]) == 0
    return read_csv(out)


def test_measure_counts_each_frames_satellites_and_their_volume(tmp_path, sim_calibration):
    ds = simulate(tmp_path, "sats", satellite_probability=1.0, satellite_count=2,
                  satellite_diameter_um=SAT_UM)
    rows = [r for r in measure(ds, sim_calibration, tmp_path / "m.csv")]
    truth = {r["image"]: r for r in read_csv(ds / "truth.csv")}
    monitor = [r for r in rows if truth[r["image"]]["kind"] == "monitor"]
    assert len(monitor) == 8
    errors = []
    for r in monitor:
        assert r["status"] == "ok"
        assert int(r["satellites"]) == int(truth[r["image"]]["satellites"]) == 2
        errors.append(float(r["satellite_volume_pl"]) / (2 * SAT_PL) - 1)
        # the satellites 80 and 160 µm behind are in the droplet's silhouette window: it is
        # sized with them painted out (the calibration's scale: ~0.4 % under)
        assert float(r["diameter_um"]) == pytest.approx(60.0, rel=0.01), r["message"]
    errors = np.array(errors)
    assert np.abs(errors).max() < 0.06 and abs(errors.mean()) < 0.02, errors


def test_measure_writes_no_satellites_as_zero_and_unmeasured_as_empty(tmp_path,
                                                                       sim_calibration):
    ds = simulate(tmp_path, "plain", satellite_probability=0.0)
    faults = derive(ds, tmp_path / "faults", keep=lambda r: r["kind"] == "monitor")
    name = read_csv(faults / "manifest.csv")[0]["image"]
    image = cv2.imread(str(faults / name), cv2.IMREAD_UNCHANGED)
    (faults / name).unlink()  # hard-linked: never write through to the shared dataset
    image[:] = np.median(image)  # no droplet at all
    cv2.imwrite(str(faults / name), image)
    rows = {r["image"]: r for r in measure(faults, sim_calibration, tmp_path / "m.csv")}
    blank = rows.pop(name)
    assert blank["status"] == "missing" and blank["message"]
    assert blank["satellites"] == blank["satellite_volume_pl"] == ""
    for r in rows.values():
        assert r["status"] == "ok" and r["satellites"] == "0"
        assert float(r["satellite_volume_pl"]) == 0.0

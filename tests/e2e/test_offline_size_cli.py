"""Droplet size in the offline commands (issue 16): ``measure`` writes each droplet's diameter,
volume and its SE and each view's blur, ``detect`` each view's width, height and blur, on
simulated datasets whose droplet diameter is known.

Tolerance: the diameter within 1.0 % of the simulator's (any row) and 0.8 % on average. What it
is made of, measured: the silhouettes' widths are within 0.2 % of the simulator's disks, and the
calibration's local scale is 0.3–0.55 % under the simulator's D·f/depth, which ignores lens
distortion (the calibration models it: up to ~0.6 % near the field's edge). On the 3×3×3 grid
the mean error was −0.40 % (max 0.68 %), on the 40 µm droplet −0.53 % (max 0.68 %)."""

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

SIZE = ("diameter_um", "volume_pl", "volume_se_pl")
MEAN_TOL, MAX_TOL = 0.008, 0.010


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, sim_calibration):
    """The 2×2×2 grid's corners (±150 µm: the field's edges, where the scale errs most) and 2
    monitoring frames at 400 µs, and a calibration of the rig that recorded them."""
    grid = tmp_path_factory.mktemp("size") / "grid"
    assert main(["simulate", "--out", str(grid), "--grid", "2", "--span-um", "300",
                 "--frames", "2", "--delays", "400", "--seed", "7"]) == 0
    return {"grid": grid, "cal": sim_calibration}


def measure(dataset, cal, out) -> list[dict[str, str]]:
    assert main(["measure", "--dataset", str(dataset), "--calibration", str(cal), "--out",
                 str(out), "--jobs", "1"]) == 0
    return read_csv(out)


def check_sizes(rows, diameter_um: float) -> np.ndarray:
    """The relative diameter errors of ``rows``, after what holds for every measured row."""
    errors = []
    for r in rows:
        d, v, se = (float(r[c]) for c in SIZE)
        # the volume is the equivalent sphere's, and its SE a fraction of a per cent of it
        assert v == pytest.approx(math.pi / 6 * d**3 / 1000, rel=1e-9)
        assert 0 < se < 0.02 * v
        real, mirror = float(r["blur_real_px"]), float(r["blur_mirror_px"])
        assert 0 < real < 1.5 < 2.0 < mirror  # the mirror view is the defocused one
        errors.append(d / diameter_um - 1)
    errors = np.array(errors)
    assert np.abs(errors).mean() < MEAN_TOL and np.abs(errors).max() < MAX_TOL, errors
    return errors


def test_measure_writes_the_60um_droplets_size_across_the_grid(recorded, tmp_path):
    rows = measure(recorded["grid"], recorded["cal"], tmp_path / "m.csv")
    assert len(rows) == 8 + 2
    header = list(rows[0])
    # the size columns come after every column measure wrote before them, in their order
    assert header[-7:-2] == [*SIZE, "blur_real_px", "blur_mirror_px"]
    assert header[-2:] == ["satellites", "satellite_volume_pl"]
    assert header[:18] == ["image", "x_um", "y_um", "z_um", "status", "residual_px",
                           "u_real_px", "v_real_px", "u_mirror_px", "v_mirror_px",
                           "status_real", "status_mirror", "delay_us", "message",
                           "stage_x_um", "stage_y_um", "stage_z_um", "error_um"]
    assert all(r["status"] == "ok" and r["message"] == "" for r in rows)
    check_sizes(rows, 60.0)


def test_measure_reads_a_40um_droplet_as_40um(recorded, tmp_path):
    data, _ = load_yaml(None)
    data["strobe"] = {**data["strobe"], "droplet_diameter_um": 40}
    config = tmp_path / "d40.yaml"
    config.write_text(yaml.safe_dump(data))
    ds = tmp_path / "d40"
    assert main(["simulate", str(config), "--out", str(ds), "--frames", "3",
                 "--delays", "400"]) == 0
    rows = measure(ds, recorded["cal"], tmp_path / "m.csv")
    assert len(rows) == 3 and all(r["status"] == "ok" for r in rows)
    check_sizes(rows, 40.0)


def test_droplets_not_measured_have_empty_sizes_and_say_why(recorded, tmp_path):
    src = recorded["grid"]
    ds = derive(src, tmp_path / "faults", keep=lambda r: r["kind"] == "monitor")
    names = [r["image"] for r in read_csv(ds / "manifest.csv")]
    truth = {r["image"]: r for r in read_csv(src / "truth.csv")}
    # names[0]: no droplet at all; names[1]: clipped pixels in the real view's silhouette window
    # (the detector still locates the droplet; the silhouette refuses a saturated window; a
    # second blob there no longer stops it: it is painted out, see test_formation_size)
    for name, edit in ((names[0], "blank"), (names[1], "clipped")):
        image = cv2.imread(str(ds / name), cv2.IMREAD_UNCHANGED)
        (ds / name).unlink()  # hard-linked: never write through to the shared dataset
        if edit == "blank":
            image[:] = np.median(image)
        else:
            u, v = float(truth[name]["u_real_px"]), float(truth[name]["v_real_px"])
            image[int(v) + 25:int(v) + 37, int(u) + 25:int(u) + 37] = 255  # 1.6 % of 96²
        cv2.imwrite(str(ds / name), image)
    rows = {r["image"]: r for r in measure(ds, recorded["cal"], tmp_path / "m.csv")}
    blank, blob = rows.pop(names[0]), rows.pop(names[1])
    for r in (blank, blob):
        assert all(r[c] == "" for c in SIZE)
    assert blank["status"] == "missing" and blank["message"]
    assert blank["blur_real_px"] == blank["blur_mirror_px"] == ""
    # the position is still measured: the status is the position's, the size's reason appended
    assert blob["status"] == "ok" and blob["x_um"] != ""
    assert "size: real silhouette saturated" in blob["message"], blob["message"]
    assert blob["blur_real_px"] == "" and float(blob["blur_mirror_px"]) > 2.0
    assert all(r["diameter_um"] != "" for r in rows.values())


def test_detect_writes_each_views_width_height_and_blur(recorded, tmp_path):
    ds = derive(recorded["grid"], tmp_path / "few", keep=lambda r: r["kind"] == "monitor")
    out = tmp_path / "d.csv"
    assert main(["detect", "--dataset", str(ds), "--out", str(out), "--jobs", "1"]) == 0
    rows = read_csv(out)
    assert list(rows[0])[-3:] == ["width_px", "height_px", "blur_px"]
    truth = {r["image"]: r for r in read_csv(recorded["grid"] / "truth.csv")}
    assert len(rows) == 2 * 2
    for r in rows:
        true_px = float(truth[r["image"]][f"diameter_{r['view']}_px"])
        for c in ("width_px", "height_px"):
            assert float(r[c]) == pytest.approx(true_px, rel=0.005), (r["view"], c)
        blur = float(r["blur_px"])
        assert (0 < blur < 1.5) if r["view"] == "real" else (blur > 2.0)

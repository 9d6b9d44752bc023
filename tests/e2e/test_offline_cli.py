"""The offline commands end to end through the real CLI: simulate → calibrate → measure/detect,
bad frames, single-view recordings and every degenerate input that must exit 2."""

from __future__ import annotations

import csv
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from dropwatch.cli.main import main
from dropwatch.geometry.calibration import load_calibration

from cli_helpers import read_csv, run

EXIT_INPUT = 2


def derive(src, dst, *, keep=lambda row: True, edit=lambda row: row, views=None, spec=None):
    """A dataset made from ``src``: a subset of its rows (edited), its frames hard-linked."""
    dst.mkdir()
    rows = [edit(dict(r)) for r in read_csv(src / "manifest.csv") if keep(r)]
    with open(dst / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    for r in rows:
        if (src / r["image"]).exists() and not (dst / r["image"]).exists():
            os.link(src / r["image"], dst / r["image"])
    doc = yaml.safe_load((src / "dataset.yaml").read_text())
    if views is not None:
        doc["views"] = views
    (dst / "dataset.yaml").write_text(spec if spec is not None else yaml.safe_dump(doc))
    return dst


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A calibration-cube dataset (recorded by a real subprocess), a 3×3×3 grid dataset at other
    positions plus monitoring frames, and the calibration made from the cube."""
    root = tmp_path_factory.mktemp("offline")
    cube, grid = root / "cube", root / "grid"
    proc = subprocess.run([sys.executable, "-m", "dropwatch", "simulate", "--out", cube,
                           "--calibration-cube"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "wrote 81 frames" in proc.stdout
    assert main(["simulate", "--out", str(grid), "--grid", "3", "--span-um", "300",
                 "--frames", "2", "--seed", "7"]) == 0
    cal = root / "cube.cal.yaml"
    assert main(["calibrate", "--dataset", str(cube), "--out", str(cal)]) == 0
    return {"root": root, "cube": cube, "grid": grid, "cal": cal}


def test_simulate_writes_manifest_truth_and_frames(recorded):
    grid = recorded["grid"]
    manifest, truth = read_csv(grid / "manifest.csv"), read_csv(grid / "truth.csv")
    assert len(manifest) == 27 + 2 * 2  # grid points, then 2 frames at each of 2 delays
    assert [r["image"] for r in truth] == [r["image"] for r in manifest]
    assert all((grid / r["image"]).is_file() for r in manifest)
    assert {r["delay_us"] for r in manifest if r["kind"] == "monitor"} == {"400.0", "700.0"}
    xs = sorted({float(r["x_um"]) for r in manifest if r["kind"] == "grid"})
    assert xs == [-150.0, 0.0, 150.0]
    for key in ("droplet_x_um", "u_real_px", "v_mirror_px", "present"):
        assert truth[0][key] != ""
    spec = yaml.safe_load((grid / "dataset.yaml").read_text())
    assert spec["polarity"] == "dark" and set(spec["views"]) == {"real", "mirror"}


def test_calibrate_from_dataset_prints_summary_and_saves(recorded, capsys, tmp_path):
    out = tmp_path / "c.yaml"
    code, stdout, _ = run(capsys, "calibrate", "--dataset", recorded["cube"], "--out", out)
    assert code == 0
    cal = load_calibration(out)
    assert cal.summary() in stdout
    assert cal.rig_name == "dataset:cube" and len(cal.world_um) == 27
    assert cal.rms_px["real"] < 0.5 and cal.rms_px["mirror"] < 0.5 and cal.delay_us == 400.0


def test_calibration_uses_one_delay_only(recorded, capsys, tmp_path):
    # The grid dataset has frames at 400 and 700 µs at its centre: averaging the 700 µs ones in
    # would put that point ~150 µm off and its 3-D residual far above a micrometre.
    out = tmp_path / "c.yaml"
    assert run(capsys, "calibrate", "--dataset", recorded["grid"], "--out", out)[0] == 0
    cal = load_calibration(out)
    assert len(cal.world_um) == 27 and cal.delay_us == 400.0
    assert float(np.max(cal.error_3d_um)) < 1.0
    code, _, err = run(capsys, "calibrate", "--dataset", recorded["grid"], "--out", out,
                       "--delay-us", "700")
    assert code == EXIT_INPUT and "1 calibration points" in err


def test_measure_grid_matches_stage_positions(recorded, capsys, tmp_path):
    out = tmp_path / "m.csv"
    code, stdout, _ = run(capsys, "measure", "--dataset", recorded["grid"], "--calibration",
                          recorded["cal"], "--out", out)
    assert code == 0 and "measured 31 frames" in stdout
    rows = read_csv(out)
    for col in ("image", "x_um", "y_um", "z_um", "status", "residual_px", "u_real_px",
                "v_mirror_px", "status_real", "status_mirror", "stage_x_um", "error_um"):
        assert col in rows[0]
    assert all(r["status"] == "ok" for r in rows)
    grid = [r for r in rows if r["image"].endswith("grid.png")]
    measured = np.array([[float(r[c]) for c in ("x_um", "y_um", "z_um")] for r in grid])
    stage = np.array([[float(r[c]) for c in ("stage_x_um", "stage_y_um", "stage_z_um")]
                      for r in grid])
    errors = np.linalg.norm(measured - stage, axis=1)
    assert errors.max() < 3.0 and errors.mean() < 1.0
    assert np.allclose(errors, [float(r["error_um"]) for r in grid])
    # At 700 µs the droplet is ~300 µm further down than the stage position says: no error_um.
    late = [r for r in rows if r["delay_us"] == "700.0"]
    assert late and all(r["error_um"] == "" for r in late)
    assert all(-310 < float(r["z_um"]) < -290 for r in late)


def test_bad_and_missing_frames_get_a_status_and_the_run_goes_on(recorded, capsys, tmp_path):
    ds = derive(recorded["grid"], tmp_path / "bad")
    good = (ds / "00000-grid.png").read_bytes()
    (ds / "cut.png").write_bytes(good[: len(good) // 3])
    rows = read_csv(ds / "manifest.csv")
    bad = [{**rows[0], "image": "cut.png"}, {**rows[1], "image": "gone.png"}]
    with open(ds / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows[:5] + bad + rows[5:])
    out = tmp_path / "m.csv"
    code, _, _ = run(capsys, "measure", "--dataset", ds, "--calibration", recorded["cal"],
                     "--out", out)
    assert code == 0
    result = {r["image"]: r for r in read_csv(out)}
    assert len(result) == len(rows) + 2
    for name, why in (("cut.png", "truncated"), ("gone.png", "not found")):
        r = result.pop(name)
        assert (r["x_um"], r["y_um"], r["z_um"]) == ("", "", "")
        assert r["status"] == "no_frame" and name in r["message"] and why in r["message"]
    assert all(r["status"] == "ok" and r["x_um"] for r in result.values())


def test_a_dataset_whose_every_frame_fails_exits_2_with_one_line(recorded, capsys, tmp_path):
    ds = derive(recorded["grid"], tmp_path / "broken", keep=lambda r: r["kind"] == "monitor")
    names = [r["image"] for r in read_csv(ds / "manifest.csv")]
    for name in names:  # each frame cut short, as a flaky link writes them
        data = (ds / name).read_bytes()
        (ds / name).unlink()  # hard-linked: never write through to the shared dataset
        (ds / name).write_bytes(data[: len(data) // 3])
    for command in (["detect"], ["measure", "--calibration", recorded["cal"]]):
        out = tmp_path / f"{command[0]}.csv"
        code, stdout, err = run(capsys, *command, "--dataset", ds, "--out", out)
        assert code == EXIT_INPUT, command
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("dropwatch: error: ")
        assert f"none of its {len(names)} frames could be read" in lines[0]
        assert "truncated PNG" in lines[0] and str(out) in lines[0]
        assert {r["status"] for r in read_csv(out)} == {"no_frame"}  # and each row says why


def test_detect_reports_every_field_per_frame_and_view(recorded, capsys, tmp_path):
    out = tmp_path / "d.csv"
    code, _, _ = run(capsys, "detect", "--dataset", recorded["grid"], "--out", out,
                     "--detector", "paper")
    assert code == 0
    rows = read_csv(out)
    assert len(rows) == 31 * 2 and [r["view"] for r in rows[:2]] == ["real", "mirror"]
    for col in ("status", "u_px", "v_px", "diameter_px", "circularity", "contrast",
                "satellites", "message"):
        assert col in rows[0]
    assert all(r["status"] == "ok" and 10 < float(r["diameter_px"]) < 40 for r in rows)


def test_single_view_dataset_works_with_detect_only(recorded, capsys, tmp_path):
    ds = derive(recorded["cube"], tmp_path / "single", views={"main": [0, 0, 320, 480]},
                keep=lambda r: int(r["point"]) < 4)
    out = tmp_path / "d.csv"
    code, _, _ = run(capsys, "detect", "--dataset", ds, "--out", out)
    assert code == 0
    rows = read_csv(out)
    assert len(rows) == 12 and {r["view"] for r in rows} == {"main"}
    assert all(r["status"] == "ok" for r in rows)
    code, _, err = run(capsys, "measure", "--dataset", ds, "--calibration", recorded["cal"],
                       "--out", tmp_path / "m.csv")
    assert code == EXIT_INPUT and "needs the views 'real' and 'mirror'" in err


def _cube_z(r):
    return float(r["z_um"])


DEGENERATE = {
    "five positions": (dict(keep=lambda r: int(r["point"]) < 5), "at least 6"),
    "coplanar": (dict(keep=lambda r: _cube_z(r) == -200.0), "coplanar"),
    "nan position": (dict(edit=lambda r: {**r, "x_um": "nan"} if r["point"] == "4" else r),
                     "x_um 'nan' is not a finite number"),
    "mirror never seen": (dict(views={"real": [0, 0, 320, 480], "mirror": [600, 440, 40, 40]}),
                          "no calibration point was detected in both views"),
    "no positions": (dict(edit=lambda r: {**r, "x_um": "", "y_um": "", "z_um": ""}),
                     "no row has a stage position"),
}


@pytest.mark.parametrize("case", sorted(DEGENERATE))
def test_degenerate_calibration_exits_2_with_one_line(recorded, capsys, tmp_path, case):
    how, expected = DEGENERATE[case]
    ds = derive(recorded["cube"], tmp_path / "ds", **how)
    out = tmp_path / "c.yaml"
    code, _, err = run(capsys, "calibrate", "--dataset", ds, "--out", out)
    assert code == EXIT_INPUT
    assert err.count("\n") == 1 and err.startswith("dropwatch: error: ") and expected in err
    assert not out.exists()


def test_degenerate_calibration_in_a_subprocess_prints_only_the_error(recorded, tmp_path):
    ds = derive(recorded["cube"], tmp_path / "ds", keep=lambda r: _cube_z(r) == 0.0)
    proc = subprocess.run([sys.executable, "-m", "dropwatch", "calibrate", "--dataset", ds,
                           "--out", tmp_path / "c.yaml"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == EXIT_INPUT
    assert proc.stderr.splitlines() == [proc.stderr.strip()] and "coplanar" in proc.stderr


def test_bad_polarity_names_key_and_choices(recorded, capsys, tmp_path):
    spec = "polarity: sideways\nviews: {real: [0, 0, 320, 480], mirror: [320, 0, 320, 480]}\n"
    ds = derive(recorded["cube"], tmp_path / "ds", spec=spec)
    for argv in (["calibrate", "--dataset", ds, "--out", tmp_path / "c.yaml"],
                 ["detect", "--dataset", ds, "--out", tmp_path / "d.csv"]):
        code, _, err = run(capsys, *argv)
        assert code == EXIT_INPUT and err.count("\n") == 1
        assert "dataset.yaml: polarity: 'sideways'" in err and "dark, bright" in err


def test_measure_rejects_a_calibration_made_for_other_views(recorded, capsys, tmp_path):
    moved = {"real": [0, 0, 320, 480], "mirror": [320, 0, 320, 470]}
    other = derive(recorded["cube"], tmp_path / "other", views=moved)
    cal = tmp_path / "other.yaml"
    assert run(capsys, "calibrate", "--dataset", other, "--out", cal)[0] == 0
    out = tmp_path / "m.csv"
    code, _, err = run(capsys, "measure", "--dataset", recorded["grid"], "--calibration", cal,
                       "--out", out)
    assert code == EXIT_INPUT and "made for other views" in err and err.count("\n") == 1
    assert not out.exists()


def test_live_calibration_of_the_recording_rig_measures_its_dataset(recorded, capsys, tmp_path):
    cal = tmp_path / "live.yaml"
    code, stdout, _ = run(capsys, "calibrate", "--out", cal)
    assert code == 0
    assert load_calibration(cal).summary() in stdout
    out = tmp_path / "m.csv"
    assert run(capsys, "measure", "--dataset", recorded["grid"], "--calibration", cal,
               "--out", out)[0] == 0
    errors = [float(r["error_um"]) for r in read_csv(out) if r["error_um"]]
    assert len(errors) == 29 and max(errors) < 3.0


def test_simulate_refuses_to_overwrite_without_force(recorded, capsys):
    code, _, err = run(capsys, "simulate", "--out", recorded["cube"])
    assert code == EXIT_INPUT and "--force" in err
    assert len(read_csv(recorded["cube"] / "manifest.csv")) == 81

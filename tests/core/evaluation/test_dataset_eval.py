"""`dropwatch evaluate --dataset`: the report measured from a recorded dataset's frames.

The dataset is recorded here through the real `dropwatch simulate` path (calibration cube, a
3×3×3 grid at other positions, 10 monitoring frames at each of two delays) and evaluated through
the CLI, as a user would.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import re
import shutil
from html import escape as html_escape

import numpy as np
import pytest
import yaml

from dropwatch.cli.main import main
from dropwatch.config import load_config
from dropwatch.evaluation import EvalContext
from dropwatch.evaluation import dataset as dataset_eval
from dropwatch.evaluation.sections import run_section, section_keys
from dropwatch.geometry.calibration import load_calibration, save_calibration
from dropwatch.offline.measure_dataset import detector_choice
from dropwatch.storage.datasets import load_dataset

from cli_helpers import read_csv, run

EXIT_INPUT = 2
MEASURED = ("resolution", "accuracy", "detectors", "timing", "calibration")
NOT_FROM_A_DATASET = {"velocity": "drive voltage", "gauge_rr": "calibrations",
                      "mirror": "mirror angles", "illumination": "ambient light"}


def report(out) -> dict:
    return json.loads((out / "report.json").read_text())


def derive(src, dst, *, keep=lambda row: True, drop_columns=(), truth=False):
    """A dataset made from ``src``: a subset of its rows, some columns dropped, its frames
    hard-linked (read only), truth.csv copied only when asked."""
    dst.mkdir()
    rows = [{k: v for k, v in r.items() if k not in drop_columns}
            for r in read_csv(src / "manifest.csv") if keep(r)]
    with open(dst / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    for r in rows:
        os.link(src / r["image"], dst / r["image"])
    shutil.copy(src / "dataset.yaml", dst / "dataset.yaml")
    if truth:
        shutil.copy(src / "truth.csv", dst / "truth.csv")
    return dst


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The dataset, and the full report evaluated from it with the default (paper) detector."""
    root = tmp_path_factory.mktemp("dataset-eval")
    ds, out = root / "ds", root / "report"
    assert main(["simulate", "--out", str(ds), "--calibration-cube", "--grid", "3",
                 "--span-um", "300", "--frames", "10", "--seed", "7"]) == 0
    assert main(["evaluate", "--dataset", str(ds), "--out", str(out)]) == 0
    return {"root": root, "ds": ds, "out": out, "doc": report(out)}


def test_every_section_a_dataset_can_give_is_measured_from_its_frames(recorded):
    doc = recorded["doc"]
    assert list(doc["sections"]) == section_keys()
    assert doc["dataset_rows"] == {"rows": 128, "calibration": 81, "grid": 27, "repeated": 20,
                                   "unused": 0, "kinds": {"cube": 81, "grid": 27, "monitor": 20}}
    assert doc["unreadable_frames"] == []
    s = {k: v["figures"] for k, v in doc["sections"].items()}
    for key in MEASURED:
        assert "unavailable" not in doc["sections"][key] and s[key], key

    cal = s["calibration"]
    assert cal["points"] == 27 and "kind 'cube'" in cal["source"]
    assert 0 < cal["rms_real_px"] < 0.2 and 0 < cal["rms_mirror_px"] < 0.2

    acc = s["accuracy"]
    assert acc["grid_points"] == 27 and acc["located"] == 27 and acc["positions"] == 27
    assert acc["points_per_axis"] == 3 and acc["pitch_um"] == pytest.approx(150.0)
    assert 0.01 < acc["vs_stage"]["mean_3d_um"] < 1.0
    assert all(acc["vs_stage"][f"{a}_std_um"] < 0.5 for a in "xyz")
    # truth.csv is there: the carriage lags its reported position by half the 2 µm backlash.
    assert np.allclose(acc["truth_offset_um"], 1.0, atol=0.3)
    assert acc["vs_truth_offset_removed"]["mean_3d_um"] < acc["vs_stage"]["mean_3d_um"]

    res = s["resolution"]
    assert 2.0 < res["xy_mean_um_per_px"] < 3.0 and res["cube_edge_um"] == pytest.approx(400.0)

    det = s["detectors"]
    assert det["frames"] == 10 and set(det["detectors"]) >= {"paper", "hough"}
    paper, hough = det["detectors"]["paper"], det["detectors"]["hough"]
    assert paper["located"] == 10 and all(0 < v < 0.1 for v in paper["sigma_um"])
    # Bias against truth.csv's exact centres: hough snaps to the pixel grid, paper does not.
    bias = {n: max(np.hypot(*e["bias_px"][v]) for v in ("real", "mirror"))
            for n, e in (("paper", paper), ("hough", hough))}
    assert bias["hough"] > 5 * bias["paper"]
    assert "crlb_sigma_um" not in det and "sigma_over_crlb" not in paper and hough["located"]
    assert any("Cramér–Rao" in n for n in doc["sections"]["detectors"]["notes"])

    t = s["timing"]
    assert t["frames"] == 20 and t["capture_source"] == "reading the frame file"
    for step in ("capture", "detection", "location", "total"):
        assert 0 < t[f"{step}_median_ms"] <= t[f"{step}_p99_ms"]
    assert t["total_median_ms"] > t["detection_median_ms"] > t["location_median_ms"]
    rows = doc["sections"]["timing"]["tables"][0]["rows"]
    assert rows[0][0] == "capture (reading the frame file)"


def test_sections_a_dataset_cannot_give_are_listed_with_the_reason(recorded):
    doc = recorded["doc"]
    # Every section that is not measured is listed (sections added later included), none
    # silently dropped.
    assert set(doc["unavailable"]) == set(section_keys()) - set(MEASURED)
    assert set(NOT_FROM_A_DATASET) <= set(doc["unavailable"])
    html = (recorded["out"] / "report.html").read_text()
    for key, reason in doc["unavailable"].items():
        section = doc["sections"][key]
        assert reason and section["unavailable"] == reason
        assert NOT_FROM_A_DATASET.get(key, "") in reason
        assert section["figures"] == {} and section["plots"] == []
        assert f"id='{key}'" in html and html.count(html_escape(reason)) == 2  # list + section
    assert html.count("Not measured:") == 1 + len(doc["unavailable"])


def test_report_html_is_self_contained(recorded):
    out, doc = recorded["out"], recorded["doc"]
    html = (out / "report.html").read_text()
    sources = re.findall(r"src='([^']*)'", html)
    n_plots = sum(len(s["plots"]) for s in doc["sections"].values())
    assert n_plots == 6 and len(sources) == n_plots
    assert all(s.startswith("data:image/png;base64,") for s in sources)
    assert not re.search(r"<link|<script|https?://|url\(", html)
    for s in doc["sections"].values():
        assert all((out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for png in s["plots"])


def test_accuracy_is_what_measure_gives_for_the_same_frames(recorded, capsys, tmp_path):
    cal = recorded["out"] / "calibration.yaml"  # the calibration evaluate made from the cube
    assert load_calibration(cal).rig_name == "dataset:ds"
    result = tmp_path / "m.csv"
    code, _, _ = run(capsys, "measure", "--dataset", recorded["ds"], "--calibration", cal,
                     "--out", result)
    assert code == 0
    errors = np.array([float(r["error_um"]) for r in read_csv(result)
                       if r["image"].endswith("-grid.png")])
    stage = recorded["doc"]["sections"]["accuracy"]["figures"]["vs_stage"]
    assert len(errors) == 27
    assert stage["mean_3d_um"] == pytest.approx(errors.mean(), rel=1e-9)
    assert stage["max_3d_um"] == pytest.approx(errors.max(), rel=1e-9)


def test_a_given_calibration_is_used_instead_of_the_cube(recorded, capsys, tmp_path):
    # Move the calibration by 5 µm along X: a calibration from the cube rows would not show it.
    cal = load_calibration(recorded["out"] / "calibration.yaml")
    shift = np.eye(4)
    shift[0, 3] = 5.0  # P @ shift images at X what P images at X + 5: X comes out 5 µm less
    # The stored points move with it (as a stage offset would), so the file still checks: its
    # points reproject to its residuals.
    moved = dataclasses.replace(cal, P=cal.P @ shift, Q=cal.Q @ shift,
                                world_um=cal.world_um - [5.0, 0.0, 0.0])
    path = tmp_path / "moved.yaml"
    save_calibration(moved, path)
    out = tmp_path / "r"
    code, _, _ = run(capsys, "evaluate", "--dataset", recorded["ds"], "--calibration", path,
                     "--out", out, "--sections", "accuracy,calibration")
    assert code == 0
    doc = report(out)
    assert list(doc["sections"]) == ["accuracy", "calibration"] and doc["calibration"] == str(path)
    assert doc["dataset_rows"]["calibration"] == 0 and not (out / "calibration.yaml").exists()
    assert doc["sections"]["calibration"]["figures"]["source"] == "the calibration file given"
    stage = doc["sections"]["accuracy"]["figures"]["vs_stage"]
    before = recorded["doc"]["sections"]["accuracy"]["figures"]["vs_stage"]
    assert stage["x_mean_um"] == pytest.approx(before["x_mean_um"] - 5.0, abs=1e-3)
    assert stage["y_mean_um"] == pytest.approx(before["y_mean_um"], abs=1e-3)


def test_a_corrupt_or_missing_frame_costs_that_frame_not_the_report(recorded, capsys, tmp_path):
    ds = tmp_path / "bad"
    shutil.copytree(recorded["ds"], ds)  # copies, so the shared dataset's files stay intact
    for name in ("00004-cube.png", "00090-grid.png"):
        data = (ds / name).read_bytes()
        (ds / name).write_bytes(data[: len(data) // 3])
    (ds / "00110-monitor.png").unlink()
    out = tmp_path / "r"
    code, _, err = run(capsys, "evaluate", "--dataset", ds, "--out", out,
                       "--sections", "calibration,accuracy,timing")
    assert code == 0 and (out / "report.html").is_file()
    assert "3 frame(s) could not be read" in err
    doc = report(out)
    s = {k: v["figures"] for k, v in doc["sections"].items()}
    assert s["calibration"]["points"] == 27  # that point averaged over its two other frames
    assert [m for m in s["calibration"]["unreadable_frames"] if "00004-cube.png" in m]
    assert s["accuracy"]["grid_points"] == 27 and s["accuracy"]["located"] == 26
    [bad] = s["accuracy"]["unreadable_frames"]
    assert "00090-grid.png" in bad and "truncated" in bad
    assert s["accuracy"]["vs_stage"]["mean_3d_um"] < 1.0
    assert s["timing"]["frames"] == 19
    assert "00110-monitor.png" in s["timing"]["unreadable_frames"][0]
    assert len(doc["unreadable_frames"]) == 3


def test_without_a_kind_column_every_positioned_row_calibrates_and_accuracy_says_why(
        recorded, capsys, tmp_path):
    ds = derive(recorded["ds"], tmp_path / "plain", keep=lambda r: r["kind"] == "cube",
                drop_columns=("kind", "point", "frame"))
    out = tmp_path / "r"
    code, _, _ = run(capsys, "evaluate", "--dataset", ds, "--out", out,
                     "--sections", "calibration,accuracy,detectors")
    assert code == 0
    doc = report(out)
    assert list(doc["sections"]) == ["calibration", "accuracy", "detectors"]
    assert doc["sections"]["calibration"]["figures"]["points"] == 27
    why = doc["sections"]["accuracy"]["unavailable"]
    assert "no kind column" in why and "--calibration" in why and doc["unavailable"] == {
        "accuracy": why}
    # The repeated frames: the 3 of a cube point, the most at one position and delay.
    det = doc["sections"]["detectors"]
    assert det["figures"]["frames"] == 3 and det["figures"]["detectors"]["paper"]["located"] == 3
    assert "bias_px" not in det["figures"]["detectors"]["paper"]  # no truth.csv, no bias
    assert any("truth.csv" in n for n in det["notes"])


def _other_views_calibration(recorded, tmp_path):
    cal = load_calibration(recorded["out"] / "calibration.yaml")
    path = tmp_path / "other.yaml"
    save_calibration(dataclasses.replace(cal, rig_fingerprint="views:0123456789abcdef"), path)
    return path


def _bad_header(recorded, tmp_path):
    ds = derive(recorded["ds"], tmp_path / "ds", keep=lambda r: r["kind"] == "cube")
    (ds / "manifest.csv").write_text("image,x_um,y_um,z_um\n00000-cube.png,0,0,0\n")
    return ds


def _bad_truth(recorded, tmp_path):
    ds = derive(recorded["ds"], tmp_path / "ds", truth=True)
    lines = (ds / "truth.csv").read_text().splitlines()
    lines[3] = lines[3].replace(lines[3].split(",")[7], "abc", 1)  # nozzle_x_um of row 4
    (ds / "truth.csv").write_text("\n".join(lines) + "\n")
    return ds


ERRORS = {
    "no such folder": (lambda rec, tmp: (tmp / "nope", None), "nope: not a dataset folder"),
    "manifest without delay_us": (lambda rec, tmp: (_bad_header(rec, tmp), None),
                                  "manifest.csv row 1: missing column(s) delay_us"),
    "no cube rows": (lambda rec, tmp: (derive(rec["ds"], tmp / "ds",
                                              keep=lambda r: r["kind"] != "cube"), None),
                     "manifest.csv: no row of kind 'cube'"),
    "calibration for other views": (
        lambda rec, tmp: (rec["ds"], _other_views_calibration(rec, tmp)),
        "other.yaml: made for other views"),
    "calibration file missing": (lambda rec, tmp: (rec["ds"], tmp / "missing.yaml"),
                                 "missing.yaml: cannot read"),
    "malformed truth.csv": (lambda rec, tmp: (_bad_truth(rec, tmp), None),
                            "truth.csv row 4: nozzle_x_um 'abc' is not a number"),
}


@pytest.mark.parametrize("case", sorted(ERRORS))
def test_bad_input_exits_2_with_one_line_naming_the_file(recorded, capsys, tmp_path, case):
    make, expected = ERRORS[case]
    ds, cal = make(recorded, tmp_path)
    out = tmp_path / "r"
    argv = ["evaluate", "--dataset", ds, "--out", out] + (["--calibration", cal] if cal else [])
    code, _, err = run(capsys, *argv)
    assert code == EXIT_INPUT
    assert err.count("\n") == 1 and err.startswith("dropwatch: error: ") and expected in err, err
    assert not (out / "report.json").exists()


def test_calibration_and_detector_options_need_a_dataset(capsys, tmp_path):
    code, _, err = run(capsys, "evaluate", "--out", tmp_path, "--calibration", "c.yaml")
    assert code == EXIT_INPUT and "--dataset" in err and err.count("\n") == 1


def test_long_steps_report_progress(recorded, sim_registry):
    config = load_config(None, sim_registry)
    dataset = load_dataset(recorded["ds"])
    plan = dataset_eval.plan_rows(dataset, have_calibration=False)
    source = dataset_eval.DatasetSource(dataset, detector_choice(config, sim_registry, None),
                                        plan, dataset_eval.read_truth(dataset.folder))
    seen: list[tuple[str, int, int]] = []
    ctx = EvalContext(config, sim_registry, progress=lambda *a: seen.append(a), dataset=source)
    section = run_section("accuracy", ctx)
    assert section.figures["located"] == 27
    last = {label: (done, total) for label, done, total in seen}
    assert last == {"calibration": (27, 27), "accuracy grid": (27, 27)}


def test_the_saved_calibration_is_the_cube_rows_of_this_dataset(recorded):
    # The calibration evaluate saves is the one `calibrate --dataset` would make from the cube:
    # fitted on this dataset's views, at the cube's delay.
    cal = load_calibration(recorded["out"] / "calibration.yaml")
    spec = yaml.safe_load((recorded["ds"] / "dataset.yaml").read_text())
    assert cal.config["views"] == spec["views"] and cal.delay_us == 400.0
    assert len(cal.world_um) == 27

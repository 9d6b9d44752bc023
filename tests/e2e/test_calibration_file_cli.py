"""Every command that reads a calibration file (`run --calibration`, `measure`, `evaluate
--dataset --calibration`) refuses a corrupt one before any work: exit 2 and one line naming the
file and what is wrong (issue 15). Made from a real calibration of the simulated rig."""

import copy
import math

import pytest
import yaml

from dropwatch.cli.main import main

from cli_helpers import run, sim_run_config

EXIT_INPUT = 2

CORRUPT = {
    "nan in P": (lambda d: d["P"][0].__setitem__(0, math.nan),
                 "P[0][0] is nan: must be a finite number"),
    "inf in Q": (lambda d: d["Q"][2].__setitem__(1, math.inf),
                 "Q[2][1] is inf: must be a finite number"),
    "nan lens term": (lambda d: d["lens"]["mirror"]["k"].__setitem__(0, math.nan),
                      "lens.mirror.k[0] is nan: must be a finite number"),
    "rank-2 P": (lambda d: d["P"].__setitem__(1, list(d["P"][0])), "P has rank 2, not 3 "),
    "P all zeros": (lambda d: d.__setitem__("P", [[0.0] * 4] * 3), "P has rank 0, not 3 "),
    "Q = P": (lambda d: d.__setitem__("Q", copy.deepcopy(d["P"])),
              "P and Q do not form a stereo pair "),
    "lens scale 0": (lambda d: d["lens"]["real"].__setitem__("scale_px", 0),
                     "lens.real.scale_px is 0: must be > 0"),
    "sigma without mirror": (lambda d: d.__setitem__("view_sigma_px", {"real": 0.1}),
                             "view_sigma_px.mirror is missing"),
    "one-term k": (lambda d: d["lens"]["real"].__setitem__("k", [0.03]),
                   "lens.real.k must be the radial terms k1, k2 (2 numbers), got a list of 1"),
    "lens list": (lambda d: d.__setitem__("lens", [1, 2]),
                  "lens must be a mapping of view (real, mirror) to its lens, got a list"),
    "P edited": (lambda d: d["P"][2].__setitem__(3, d["P"][2][3] * 1.00001),
                 "the stored points reproject with RMS "),
}


@pytest.fixture(scope="module")
def saved(sim_calibration):
    doc = yaml.safe_load(open(sim_calibration).read())
    assert doc["model"] == "mirror" and set(doc["lens"]) == {"real", "mirror"}
    return doc


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ds") / "ds"
    assert main(["simulate", "--out", str(folder), "--frames", "1"]) == 0
    return folder


def corrupt(tmp_path, doc, case):
    d = copy.deepcopy(doc)
    CORRUPT[case][0](d)
    path = tmp_path / "cal.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def one_line(err, path, case):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"dropwatch: error: {path}: {CORRUPT[case][1]}")


@pytest.mark.parametrize("case", sorted(CORRUPT))
def test_run_refuses_a_corrupt_calibration_file(saved, tmp_path, capsys, case):
    path = corrupt(tmp_path, saved, case)
    config = sim_run_config(tmp_path)  # its record and outbox in tmp_path
    code, _, err = run(capsys, "run", config, "--cycles", "1", "--calibration", path)
    assert code == EXIT_INPUT
    one_line(err, path, case)


@pytest.mark.parametrize("case", ["nan in P", "Q = P", "one-term k", "P edited"])
def test_measure_refuses_a_corrupt_calibration_file(saved, dataset, tmp_path, capsys, case):
    path = corrupt(tmp_path, saved, case)
    out = tmp_path / "m.csv"
    code, _, err = run(capsys, "measure", "--dataset", dataset, "--calibration", path,
                       "--out", out)
    assert code == EXIT_INPUT and not out.exists()
    one_line(err, path, case)


@pytest.mark.parametrize("case", ["inf in Q", "lens list"])
def test_evaluate_refuses_a_corrupt_calibration_file(saved, dataset, tmp_path, capsys, case):
    path = corrupt(tmp_path, saved, case)
    code, _, err = run(capsys, "evaluate", "--dataset", dataset, "--calibration", path,
                       "--out", tmp_path / "report", "--sections", "accuracy")
    assert code == EXIT_INPUT and not (tmp_path / "report" / "report.json").exists()
    one_line(err, path, case)

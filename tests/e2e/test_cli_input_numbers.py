"""Every number a command takes is checked as it is parsed, and a config that cannot be read or
holds a value that cannot be right stops `dropwatch run` before it calibrates: exit 2 and one
line, never a traceback (issue 15, items 2 to 4)."""

import pytest

from dropwatch.cli.common import EXIT_INPUT

from cli_helpers import run, sim_run_config


@pytest.mark.parametrize("argv, expected", [
    (["run", "--cycles", "-1"], "--cycles: '-1' is invalid: must be a whole number >= 0"),
    (["run", "--cycles", "2.5"], "--cycles: '2.5' is invalid: must be a whole number >= 0"),
    (["simulate", "--out", "ds", "--grid", "-3"],
     "--grid: '-3' is invalid: must be a whole number >= 0"),
    (["simulate", "--out", "ds", "--grid", "1"],
     "--grid: 1 is invalid: must be >= 0 and not 1 (a grid needs two positions an axis)"),
    (["simulate", "--out", "ds", "--grid", "3", "--span-um", "nan"],
     "--span-um: 'nan' is invalid: must be a finite number > 0"),
    (["simulate", "--out", "ds", "--grid", "3", "--span-um", "-300"],
     "--span-um: '-300' is invalid: must be a finite number > 0"),
    (["simulate", "--out", "ds", "--grid", "3", "--grid-frames", "0"],
     "--grid-frames: '0' is invalid: must be a whole number >= 1"),
    (["simulate", "--out", "ds", "--frames", "-2"],
     "--frames: '-2' is invalid: must be a whole number >= 0"),
    (["simulate", "--out", "ds", "--seed", "-1"],
     "--seed: '-1' is invalid: must be a whole number >= 0"),
    (["simulate", "--out", "ds", "--seed", "true"],
     "--seed: 'true' is invalid: must be a whole number >= 0"),
    (["calibrate", "--dataset", "ds", "--out", "cal.yaml", "--delay-us", "inf"],
     "--delay-us: 'inf' is invalid: must be a finite number >= 0"),
    (["calibrate", "--dataset", "ds", "--out", "cal.yaml", "--delay-us", "-5"],
     "--delay-us: '-5' is invalid: must be a finite number >= 0"),
    (["measure", "--dataset", "ds", "--calibration", "c.yaml", "--out", "o.csv", "--jobs", "-1"],
     "--jobs: '-1' is invalid: must be a whole number of worker processes >= 1"),
])
def test_bad_number_arguments_exit_2_with_one_line(capsys, tmp_path, argv, expected):
    code, out, err = run(capsys, *argv)
    assert code == EXIT_INPUT
    assert err.splitlines() == [f"dropwatch: error: {expected}"]
    assert not list(tmp_path.iterdir())  # refused before anything was written


def test_cycles_zero_is_still_allowed(capsys, tmp_path):
    code, _, err = run(capsys, "run", sim_run_config(tmp_path), "--cycles", "0",
                       "--record", tmp_path / "run.sqlite")
    assert code == 0, err


def run_edited_sim_config(capsys, tmp_path, repo_root, edit):
    """``dropwatch run`` for one cycle on configs/sim.yaml changed by ``edit`` (which must
    change it): (the config's path, exit status, stderr)."""
    path = tmp_path / "rig.yaml"
    text = (repo_root / "configs" / "sim.yaml").read_text()
    path.write_text(edit(text))
    assert path.read_text() != text
    code, _, err = run(capsys, "run", path, "--cycles", "1", "--record", tmp_path / "r.sqlite")
    return path, code, err


@pytest.mark.parametrize("edit, expected", [
    (lambda text: text.replace("centre_um: [0, 0, 0]", "centre_um: [.nan, 0, 0]"),
     "calibration.centre_um[0]: nan is invalid: must be a finite number"),
    (lambda text: text.replace("cube_um: 400", "cube_um: .inf"),
     "calibration.cube_um: inf is invalid: must be a finite number > 0"),
    (lambda text: text.replace("pulse_width_us: 2", "pulse_width_us: .inf"),
     "monitor.pulse_width_us: inf is invalid: must be a finite number > 0"),
    (lambda text: text.replace("seed: 1 ", "seed: -1 "),
     "rig.seed: -1 is invalid: Input should be greater than or equal to 0"),
])
def test_run_refuses_impossible_values_before_calibrating(capsys, tmp_path, repo_root, edit,
                                                          expected):
    path, code, err = run_edited_sim_config(capsys, tmp_path, repo_root, edit)
    assert code == EXIT_INPUT
    assert err.splitlines() == [f"dropwatch: error: {path}: {expected}"]


def test_run_refuses_a_latin1_config_and_an_alias_bomb_in_one_line(capsys, tmp_path, repo_root):
    text = (repo_root / "configs" / "sim.yaml").read_text()
    path = tmp_path / "rig.yaml"
    path.write_bytes(b"# caf\xe9\n" + text.encode())
    code, _, err = run(capsys, "run", path, "--cycles", "1")
    assert code == EXIT_INPUT and err.splitlines() == [
        f"dropwatch: error: {path}: is not UTF-8 text: byte 5 (0xe9) cannot be decoded; save it "
        "as UTF-8"]
    lol = "\n".join([" a0: &a0 [x, x, x, x, x, x, x, x, x]"] + [
        f" a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)])
    path.write_text(text + "lol:\n" + lol + "\n")
    code, _, err = run(capsys, "run", path, "--cycles", "1")
    assert code == EXIT_INPUT and len(err.splitlines()) == 1
    assert "more than 100,000 values with aliases expanded (an alias bomb?)" in err


@pytest.mark.parametrize("edit, expected", [
    (lambda text: text.replace("pulse_width_us: 2", "pulse_width_us: 100000"),
     "monitor.delays_us[0] 400 with monitor.pulse_width_us 100000: the strobe (sim) refuses it: "
     "sim strobe: pulse_width_us=100000.0 exceeds the controller's maximum 100.0"),
    (lambda text: text.replace("delays_us: [400, 700]", "delays_us: [400, 1e9]"),
     "monitor.delays_us[1] 1e+09 with monitor.pulse_width_us 2: the strobe (sim) refuses it: "
     "sim strobe: delay_us=1000000000.0 exceeds the controller's maximum 20000.0"),
])
def test_a_timing_the_strobe_cannot_make_is_refused_at_start(capsys, tmp_path, repo_root, edit,
                                                             expected):
    """Once a traceback while calibrating (the flash width) or a camera fault every cycle and
    exit 0 (a delay of 1000 s): each timing the config asks for is tried on the strobe at
    start."""
    path, code, err = run_edited_sim_config(capsys, tmp_path, repo_root, edit)
    assert code == EXIT_INPUT
    assert err.splitlines() == [f"dropwatch: error: {path}: {expected}"]


def test_a_point_outside_the_stage_travel_is_one_line(capsys, tmp_path, repo_root):
    """Found by the fuzz test at 20× its CI cases (centre_um 1e308): the stage's refusal of a
    target outside its travel was a traceback, while calibrating or parking for the run."""
    _, code, err = run_edited_sim_config(
        capsys, tmp_path, repo_root,
        lambda text: text.replace("centre_um: [0, 0, 0]", "centre_um: [30000, 0, 0]"))
    assert code == EXIT_INPUT
    assert err.splitlines() == [
        "dropwatch: error: the stage refuses to go to (29800, -200, -200) µm (approached from "
        "20 µm below): sim stage: target (29780, -220, -220) µm is outside the travel ±25000 µm; "
        "that point comes from monitor.stage_um, calibration.centre_um, cube_um or points_um"]

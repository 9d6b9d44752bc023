"""Every YAML file dropwatch reads (config, calibration, dataset.yaml) goes through one loader:
UTF-8 or a one-line error naming the byte, and bounded in size, aliases and depth, so no file
can exhaust memory or CPU (issue 15, items 3 and 4)."""

import time
from pathlib import Path

import pytest

from dropwatch import safe_yaml
from dropwatch.config import ConfigError, load_yaml
from dropwatch.geometry import stereo
from dropwatch.geometry.calibration import (CalibrationError, cube_points_um, fit_calibration,
                                            load_calibration, save_calibration)
from dropwatch.storage.datasets import DatasetError, read_spec

from helpers import look_at_camera

SIM = (Path(__file__).resolve().parents[2] / "configs" / "sim.yaml").read_text()
LIMITS = ("limits: 1 MiB, 100,000 values with aliases expanded, 1,000 aliases, "
          "64 levels of nesting")


def one_line(error: type[Exception], load, path) -> str:
    with pytest.raises(error) as info:
        load(path)
    text = str(info.value)
    assert "\n" not in text
    return text


def saved_calibration(path: Path) -> Path:
    P = look_at_camera((0, -50_000, 0), (0, 0, 0))
    Q = look_at_camera((-50_000, 800, 30), (0, 0, 0), pp=(480, 240))
    world = cube_points_um((0, 0, 0), 400)
    cal = fit_calibration(world, stereo.project(P, world), stereo.project(Q, world),
                          rig_name="bench", rig_fingerprint="abc", delay_us=400.0, config={})
    save_calibration(cal, path)
    return path


# --- encodings (item 3) ---------------------------------------------------------------------


def test_utf16_config_is_one_line_naming_the_file(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_bytes(SIM.encode("utf-16"))  # with its byte-order mark, as Notepad writes it
    assert one_line(ConfigError, load_yaml, path) == (
        f"{path}: is UTF-16 text (it starts with a UTF-16 byte-order mark); save it as UTF-8")
    path.write_bytes(SIM.encode("utf-16-le"))  # without one
    assert one_line(ConfigError, load_yaml, path) == (
        f"{path}: is not UTF-8 text: byte 1 is a NUL (UTF-16?); save it as UTF-8")


def test_latin1_e_acute_in_a_comment_names_its_byte(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_bytes(b"# caf\xe9 rig\n" + SIM.encode())
    assert one_line(ConfigError, load_yaml, path) == (
        f"{path}: is not UTF-8 text: byte 5 (0xe9) cannot be decoded; save it as UTF-8")


def test_utf8_byte_order_mark_is_fine(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_bytes(b"\xef\xbb\xbf" + SIM.encode())
    assert load_yaml(path)[0]["rig"]["name"] == "sim-backlit-45"
    path.write_bytes(b"\xef\xbb\xbf# caf\xe9\n" + SIM.encode())  # offsets count the mark
    assert "byte 8 (0xe9)" in one_line(ConfigError, load_yaml, path)


def test_non_utf8_calibration_and_dataset_yaml_are_one_line(tmp_path):
    cal = saved_calibration(tmp_path / "cal.yaml")
    cal.write_bytes(b"# r\xe9glage\n" + cal.read_bytes())
    assert one_line(CalibrationError, load_calibration, cal) == (
        f"{cal}: is not UTF-8 text: byte 3 (0xe9) cannot be decoded; save it as UTF-8")
    (tmp_path / "dataset.yaml").write_bytes(
        "polarity: dark\nviews: {real: [0, 0, 32, 48]}\n".encode("utf-16"))
    assert one_line(DatasetError, read_spec, tmp_path) == (
        f"{tmp_path / 'dataset.yaml'}: is UTF-16 text (it starts with a UTF-16 byte-order "
        "mark); save it as UTF-8")


def test_control_character_names_its_byte(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_bytes(b"rig: {name: a\x01b}\n")
    assert one_line(ConfigError, load_yaml, path) == (
        f"{path}: byte 13: character U+0001 is not allowed in YAML")


# --- resource bounds (item 4) ---------------------------------------------------------------


def bomb(levels: int = 9) -> str:
    """Ten lines that stand for 9**levels nodes."""
    lines = ["  a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"  a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, levels)]
    return "\n".join(lines)


def test_alias_bomb_under_alarms_is_refused_fast(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text(SIM.replace("alarms:\n  - type: log\n",
                                "alarms:\n  - type: log\n    lol:\n  " +
                                bomb().replace("\n", "\n  ") + "\n"))
    start = time.perf_counter()
    text = one_line(ConfigError, load_yaml, path)
    assert time.perf_counter() - start < 2.0
    assert text.startswith(f"{path}: line ") and text.endswith(
        f": more than 100,000 values with aliases expanded (an alias bomb?); {LIMITS}")


def test_alias_bomb_in_a_calibration_or_dataset_yaml_is_refused(tmp_path):
    cal = saved_calibration(tmp_path / "cal.yaml")
    cal.write_text(cal.read_text() + "extra:\n" + bomb() + "\n")
    assert "more than 100,000 values with aliases expanded" in one_line(
        CalibrationError, load_calibration, cal)
    (tmp_path / "dataset.yaml").write_text("polarity: dark\nextra:\n" + bomb() + "\n")
    assert "more than 100,000 values with aliases expanded" in one_line(
        DatasetError, read_spec, tmp_path)


def test_too_many_aliases_are_refused(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text(SIM + "x: &x 1\nmany: [" + ", ".join(["*x"] * 1001) + "]\n")
    assert one_line(ConfigError, load_yaml, path).endswith(f": more than 1,000 aliases; {LIMITS}")
    path.write_text(SIM + "x: &x 1\nmany: [" + ", ".join(["*x"] * 1000) + "]\n")
    assert load_yaml(path)[0]["many"] == [1] * 1000  # aliases a real config uses are fine


def test_recursive_alias_is_refused(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text(SIM + "loop: &r [1, *r]\n")
    assert one_line(ConfigError, load_yaml, path).endswith(
        ": alias *r refers to a node that contains it (a recursive structure)")


def test_deep_nesting_is_refused_fast_not_a_recursion_error(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text(SIM + "deep: " + "[" * 500_000 + "]" * 500_000 + "\n")
    start = time.perf_counter()
    assert one_line(ConfigError, load_yaml, path) == (
        f"{path}: line 55: nested deeper than 64 levels; {LIMITS}")  # the line of deep:
    assert time.perf_counter() - start < 0.5  # not the scanner's lookahead over every `[`
    path.write_text(SIM + "deep:\n" + "- " * 5000 + "1\n")  # block nesting too
    assert one_line(ConfigError, load_yaml, path).endswith(
        f": nested deeper than 64 levels; {LIMITS}")


def test_a_48_mb_config_is_refused_by_its_size_unread(tmp_path, monkeypatch):
    path = tmp_path / "rig.yaml"
    with path.open("w") as fh:  # one 6-million-item list, as in the issue
        fh.write(SIM + "huge: [")
        fh.writelines("1234567," for _ in range(6_000_000))
        fh.write("0]\n")
    assert path.stat().st_size > 48_000_000
    start = time.perf_counter()
    assert one_line(ConfigError, load_yaml, path) == (
        f"{path}: is larger than 1,048,576 bytes, more than any config, calibration or dataset "
        f"file needs; {LIMITS}")
    assert time.perf_counter() - start < 1.0


def test_real_files_are_far_inside_the_limits(repo_root, tmp_path):
    # What the limits were chosen from: the largest config and a saved 27-point calibration.
    files = [*sorted((repo_root / "configs").glob("*.yaml")),
             saved_calibration(tmp_path / "cal.yaml")]
    for path in files:
        assert path.stat().st_size * 100 < safe_yaml.MAX_BYTES, path
    load_calibration(files[-1])


def test_huge_integer_or_impossible_date_is_one_line(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text(SIM + "rig2: " + "9" * 5000 + "\n")
    assert one_line(ConfigError, load_yaml, path).startswith(
        f"{path}: is not valid YAML: a value cannot be read: Exceeds the limit")
    path.write_text(SIM + "when: 2020-13-45\n")
    assert one_line(ConfigError, load_yaml, path) == (
        f"{path}: is not valid YAML: a value cannot be read: month must be in 1..12")


def test_the_limits_are_counted_not_guessed():
    # 9**5 = 59,049 nodes pass (and are the nodes they stand for); 9**6 = 531,441 do not.
    assert str(safe_yaml.parse("b:\n" + bomb(5))["b"]["a4"]).count("x") == 9 ** 5
    with pytest.raises(safe_yaml.YamlFileError, match="more than 100,000 values"):
        safe_yaml.parse("b:\n" + bomb(6))
    # The mapping is level 1, so 62 lists put the scalar at level 64, the deepest allowed.
    node, depth = safe_yaml.parse("a: " + "[" * 62 + "1" + "]" * 62)["a"], 0
    while isinstance(node, list):
        node, depth = node[0], depth + 1
    assert (node, depth) == (1, 62)
    with pytest.raises(safe_yaml.YamlFileError, match="nested deeper than 64 levels"):
        safe_yaml.parse("a: " + "[" * 63 + "1" + "]" * 63)

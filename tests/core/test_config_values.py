"""Values that cannot be right are refused when the config is read, in one line naming the file,
the key path, the value and the valid range: non-finite numbers in core sections and in plugin
settings, reversed bounds, negative speeds and delays, true/false for a number, a negative seed,
too few calibration points (issue 15, item 2)."""

import copy
from pathlib import Path

import pytest
import yaml

from dropwatch.config import ConfigError, parse_config
from dropwatch.plugin_host import build_registry, make_plugin_manager

SIM = yaml.safe_load((Path(__file__).resolve().parents[2] / "configs" / "sim.yaml").read_text())
NAN, INF = float("nan"), float("inf")
PLANE = [[0, 0, 0], [100, 0, 0], [0, 100, 0], [100, 100, 0], [50, 50, 0], [20, 70, 0]]


@pytest.fixture(scope="module")
def registry():
    return build_registry(make_plugin_manager())


def error_of(registry, key: str, value) -> str:
    data = copy.deepcopy(SIM)
    *parents, last = key.split(".")
    node = data
    for name in parents:
        node = node.setdefault(name, {})
    node[last] = value
    with pytest.raises(ConfigError) as info:
        parse_config(data, registry, "rig.yaml")
    text = str(info.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize("key, value, expected", [
    ("monitor.tolerance.box_um.x", [NAN, 150],
     "monitor.tolerance.box_um.x[0]: nan is invalid: must be a finite number"),
    ("monitor.delays_us", [NAN, 700], "monitor.delays_us[0]: nan is invalid: must be a finite "
                                      "number >= 0"),
    ("monitor.delays_us", [400, INF], "monitor.delays_us[1]: inf is invalid: must be a finite "
                                      "number >= 0"),
    ("monitor.pulse_width_us", INF, "monitor.pulse_width_us: inf is invalid: must be a finite "
                                    "number > 0"),
    ("calibration.centre_um", [NAN, 0, 0], "calibration.centre_um[0]: nan is invalid: must be a "
                                           "finite number"),
    ("calibration.cube_um", INF, "calibration.cube_um: inf is invalid: must be a finite "
                                 "number > 0"),
    ("calibration.delay_us", NAN, "calibration.delay_us: nan is invalid: must be a finite "
                                  "number >= 0"),
    ("monitor.stage_um", [0, -INF, 0], "monitor.stage_um[1]: -inf is invalid: must be a finite "
                                       "number"),
    ("record.close_timeout_s", INF, "record.close_timeout_s: inf is invalid: must be a finite "
                                    "number >= 0"),
    ("process.standoff_um", INF, "process.standoff_um: inf is invalid: must be a finite "
                                 "number > 0"),
])
def test_non_finite_core_numbers_are_refused(registry, key, value, expected):
    assert error_of(registry, key, value) == f"rig.yaml: {expected}"


@pytest.mark.parametrize("key, value, expected", [
    ("strobe.position_jitter_um", INF, "strobe.position_jitter_um: inf is invalid: must be a "
                                       "finite number >= 0.0"),
    ("camera.um_per_px", NAN, "camera.um_per_px: nan is invalid: must be a finite number > 0.0"),
    ("detector.sigma_px", INF, "detector.sigma_px: inf is invalid: must be a finite number "
                               ">= 0, <= 20"),
    ("stage.start_um", [0, NAN, 0], "stage.start_um[1]: nan is invalid: must be a finite "
                                    "number"),
])
def test_non_finite_plugin_settings_are_refused(registry, key, value, expected):
    assert error_of(registry, key, value) == f"rig.yaml: {expected}"


@pytest.mark.parametrize("key, value, expected", [
    ("monitor.tolerance.box_um.x", [150, -150], "monitor.tolerance.box_um.x: [150, -150] is "
     "invalid: Value error, must be [min, max] with min < max"),
    ("monitor.tolerance.speed_m_s", [1.2, 0.8], "monitor.tolerance.speed_m_s: [1.2, 0.8] is "
     "invalid: Value error, must be [min, max] with min < max"),
    ("monitor.tolerance.speed_m_s", [-1.2, -0.8], "monitor.tolerance.speed_m_s[0]: -1.2 is "
     "invalid: Input should be greater than or equal to 0"),
    ("monitor.delays_us", [-400, 700], "monitor.delays_us[0]: -400 is invalid: Input should be "
     "greater than or equal to 0"),
])
def test_reversed_bounds_and_negative_speeds_or_delays_are_refused(registry, key, value,
                                                                   expected):
    assert error_of(registry, key, value) == f"rig.yaml: {expected}"


@pytest.mark.parametrize("points, expected", [
    ([], "[] is invalid: Value error, needs >= 6 points, not all in one plane; got 0 points"),
    (PLANE[:5], "[[0, 0, 0], [100, 0, 0], [0, 100, 0], [100, 100, 0], [50, 50, 0]] is invalid: "
                "Value error, needs >= 6 points, not all in one plane; got 5 points"),
    (PLANE, "[[0, 0, 0], [100, 0, 0], [0, 100, 0], [100, 100, 0], [50, 50, 0], [20, 70, 0]] "
            "is invalid: Value error, needs >= 6 points, not all in one plane; got 6 points in "
            "one plane"),
])
def test_too_few_or_coplanar_calibration_points_are_refused(registry, points, expected):
    assert error_of(registry, "calibration.points_um", points) == (
        f"rig.yaml: calibration.points_um: {expected}")


def test_six_points_off_one_plane_are_enough(registry):
    data = copy.deepcopy(SIM)
    data["calibration"]["points_um"] = [*PLANE[:5], [0, 0, 100]]
    assert len(parse_config(data, registry, "rig.yaml").core.calibration.points_um) == 6


def test_negative_seed_names_the_file_and_key(registry):
    assert error_of(registry, "rig.seed", -1) == (
        "rig.yaml: rig.seed: -1 is invalid: Input should be greater than or equal to 0")


@pytest.mark.parametrize("key, value", [
    ("rig.seed", True), ("calibration.frames_per_point", True), ("monitor.delays_us", [True, 700]),
    ("scene.views.real", [0, False, 320, 480]), ("strobe.satellite_count", True),
])
def test_true_or_false_is_not_taken_for_a_number(registry, key, value):
    text = error_of(registry, key, value)
    assert text.startswith(f"rig.yaml: {key.removesuffix('.real')}: ")
    assert text.endswith(" is invalid: Value error, true/false is not a number; give a number")


def test_bools_and_unknown_choices_still_read_as_before(registry):
    data = copy.deepcopy(SIM)
    data["calibration"]["weight_views"] = False
    data["monitor"]["tolerance"]["speed_m_s"] = [0, 1.2]  # a band from standstill is fine
    config = parse_config(data, registry, "rig.yaml")
    assert config.core.calibration.weight_views is False
    assert error_of(registry, "calibration.model", "foo") == (
        "rig.yaml: calibration.model: 'foo' is invalid: Input should be 'dlt', 'refined' or "
        "'mirror'")

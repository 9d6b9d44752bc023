"""The config's survey section: a bad value is one line naming its key and the valid range."""

import pytest
import yaml

from dropwatch.plugin_host import build_registry, make_plugin_manager

from cli_helpers import config_error


@pytest.fixture(scope="module")
def registry():
    return build_registry(make_plugin_manager())


def sim_head(repo_root):
    return yaml.safe_load((repo_root / "configs" / "sim-head.yaml").read_text())


@pytest.mark.parametrize("key, value, says", [
    ("max_angle_deg", -1, "survey.max_angle_deg: -1 is invalid"),
    ("min_jetting_fraction", 1.5, "survey.min_jetting_fraction: 1.5 is invalid"),
    ("min_speed_fraction", 1.0, "survey.min_speed_fraction: 1.0 is invalid"),
    ("droplets_per_nozzle", 0, "survey.droplets_per_nozzle: 0 is invalid"),
    ("speed_band", 0.1, "survey.speed_band"),
])
def test_a_bad_survey_value_is_one_line_naming_it(registry, repo_root, key, value, says):
    data = sim_head(repo_root)
    data["survey"] = {key: value}
    assert says in config_error(registry, data)


"""Every shipped config (rig variants and deploy examples) is valid for the installed plugins."""

import pathlib

import pytest

from dropwatch.config import load_config
from dropwatch.plugin_host import build_registry, make_plugin_manager

ROOT = pathlib.Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "configs").glob("*.yaml")) + sorted((ROOT / "deploy").rglob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_config_is_valid(path):
    config = load_config(path, build_registry(make_plugin_manager()))
    assert config.core.rig.name
    assert len({a.name for a in config.alarms}) == len(config.alarms)


def test_the_deploy_examples_cover_marlin_klipper_and_the_papers_rig():
    names = {p.name for p in CONFIGS}
    assert {"marlin-printer.yaml", "klipper-printer.yaml", "paper-rig.yaml"} <= names

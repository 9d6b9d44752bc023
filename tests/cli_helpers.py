"""Helpers for tests that drive the command line or check config errors."""

import csv
from pathlib import Path

import pytest
import yaml

from dropwatch.cli.main import main
from dropwatch.config import ConfigError, load_yaml, parse_config


def run(capsys, *argv) -> tuple[int, str, str]:
    """``dropwatch ARGV…`` in-process: its exit code, stdout and stderr."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def read_csv(path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def config_error(registry, data, source: str = "rig.yaml") -> str:
    """The ConfigError ``data`` raises, which must be one line."""
    with pytest.raises(ConfigError) as info:
        parse_config(data, registry, source)
    text = str(info.value)
    assert "\n" not in text
    return text


def sim_run_config(folder: Path, **record) -> Path:
    """``folder/rig.yaml``: the embedded simulated rig, calibrating on one frame a point (fast;
    a calibration of the embedded rig fits it too), its record and outbox in ``folder``;
    ``record``: more settings of its record section."""
    data, _ = load_yaml(None)
    data["calibration"]["frames_per_point"] = 1
    data["record"] = {"path": str(folder / "run.sqlite"), **record}
    data["delivery"] = {"outbox_path": str(folder / "outbox.sqlite")}
    path = folder / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    return path

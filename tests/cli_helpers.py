"""Helpers for tests that drive the command line or check config errors."""

import csv

import pytest

from dropwatch.cli.main import main
from dropwatch.config import ConfigError, parse_config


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

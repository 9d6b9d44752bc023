"""The real files the fuzz tests mutate, made once per session: the embedded default config,
a calibration saved from the simulated rig, and a tiny dataset recorded from it."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import pytest

from cli_helpers import sim_run_config
from dropwatch.cli.main import main


@dataclass(frozen=True)
class Seeds:
    folder: Path
    config_text: str  # dropwatch/configs/sim.yaml, comments and all
    config: Path  # that file on disk
    calibration: Path  # saved from the simulated rig (one frame a point)
    dataset: Path  # two monitoring frames at 400 µs, recorded with `dropwatch simulate`

    def dataset_copy(self, where: Path) -> Path:
        """A private copy of the dataset, to mutate."""
        return Path(shutil.copytree(self.dataset, where))


@pytest.fixture(scope="session")
def seeds(tmp_path_factory) -> Seeds:
    folder = tmp_path_factory.mktemp("fuzz-seeds")
    text = (resources.files("dropwatch.configs") / "sim.yaml").read_text(encoding="utf-8")
    config = folder / "sim.yaml"
    config.write_text(text, encoding="utf-8")
    fast = sim_run_config(folder)  # the same rig, calibrating on one frame a point
    calibration, dataset = folder / "cal.yaml", folder / "dataset"
    assert main(["calibrate", str(fast), "--out", str(calibration)]) == 0
    assert main(["simulate", str(fast), "--out", str(dataset), "--frames", "2", "--delays",
                 "400"]) == 0
    return Seeds(folder, text, config, calibration, dataset)

"""What several end-to-end files share: one calibration of the embedded simulated rig."""

import pytest

from dropwatch.cli.main import main

from cli_helpers import sim_run_config


@pytest.fixture(scope="session")
def sim_calibration(tmp_path_factory) -> str:
    """A calibration of the embedded simulated rig (one frame a point: a few seconds), for the
    runs that test what comes after calibrating (``run --calibration``)."""
    folder = tmp_path_factory.mktemp("sim-calibration")
    cal = folder / "cal.yaml"
    assert main(["calibrate", str(sim_run_config(folder)), "--out", str(cal)]) == 0
    return str(cal)

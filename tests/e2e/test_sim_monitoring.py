"""The simulated rig through the real host: the paper's accuracy test, and injected faults."""

import sqlite3

import numpy as np
import pytest
import yaml

from dropwatch.cli.main import main
from dropwatch.config import load_config, load_yaml
from dropwatch.geometry.calibration import grid_points_um
from dropwatch.monitor.calibration_procedure import calibrate_rig, measure_at_points
from dropwatch.monitor.rig import build_rig
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.types import DropletStatus

PAPER_MEAN_3D_ERROR_UM = 2.7


def test_mean_3d_error_on_a_10x10x10_grid_beats_the_paper():
    registry = build_registry(make_plugin_manager())
    config = load_config(None, registry)
    rig = build_rig(config, registry)
    c = config.core
    try:
        cal = calibrate_rig(rig, config)
        points = grid_points_um(c.calibration.centre_um, c.calibration.cube_um, 10)
        results = measure_at_points(
            rig, cal, points, delay_us=c.calibration.delay_us,
            pulse_width_us=c.monitor.pulse_width_us, approach_um=c.calibration.approach_um,
            settle_timeout_s=1.0, grab_timeout_s=1.0)
    finally:
        rig.close()
    assert all(r.droplet.status is DropletStatus.OK for r in results)
    err = np.array([r.droplet.position_um - r.stage_um for r in results])
    mean_3d = np.linalg.norm(err, axis=1).mean()
    assert mean_3d <= PAPER_MEAN_3D_ERROR_UM
    # Far better in fact: detection noise of ~0.05 px and the stage's 0.1 µm positioning error.
    assert mean_3d < 0.5 and np.abs(err.mean(axis=0)).max() < 0.1


def faulty_config(tmp_path, **strobe) -> str:
    data, _ = load_yaml(None)  # the embedded default rig
    data["strobe"].update(strobe)
    data["monitor"]["tolerance"] = {"box_um": {"x": [-1, 1]}, "speed_m_s": [0.8, 1.2]}
    path = tmp_path / "faulty.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    path = tmp_path_factory.mktemp("cal") / "cal.yaml"
    assert main(["calibrate", "--out", str(path)]) == 0
    return str(path)


def test_missing_droplets_and_drift_raise_alarms_and_are_recorded(tmp_path, calibration):
    # Half the droplets missing; the nozzle drifts +2 µm in x per droplet, so it leaves the
    # ±1 µm box within a cycle or two.
    config = faulty_config(tmp_path, missing_probability=0.5, drift_um_per_1000=[2000, 0, 0])
    record = tmp_path / "r.sqlite"
    assert main(["run", config, "--cycles", "20", "--calibration", calibration,
                 "--record", str(record)]) == 0
    db = sqlite3.connect(record)
    kinds = dict(db.execute("SELECT kind, count(*) FROM events GROUP BY kind").fetchall())
    statuses = dict(db.execute("SELECT status, count(*) FROM droplets GROUP BY status").fetchall())
    assert statuses["missing"] == kinds["missing_droplet"] and 8 <= statuses["missing"] <= 32
    assert sum(statuses.values()) == 40  # every droplet recorded, found or not
    assert kinds["out_of_tolerance"] >= 3
    x = [r[0] for r in db.execute(
        "SELECT x_um FROM droplets WHERE status='ok' AND delay_us=400 ORDER BY cycle")]
    assert x[-1] - x[0] > 10  # the drift is measured, not just flagged


def test_satellites_are_counted_and_never_taken_for_the_droplet(tmp_path, calibration):
    config = faulty_config(tmp_path, satellite_probability=1.0)
    record = tmp_path / "s.sqlite"
    assert main(["run", config, "--cycles", "5", "--calibration", calibration,
                 "--record", str(record)]) == 0
    rows = sqlite3.connect(record).execute(
        "SELECT status, satellites, x_um, y_um FROM droplets WHERE delay_us=400").fetchall()
    assert all(r[0] == "ok" and r[1] >= 1 for r in rows)
    assert np.abs(np.array([r[2:] for r in rows])).max() < 1.0  # the parked position, not a satellite


def test_the_record_says_where_each_droplet_was_searched(tmp_path, calibration):
    config = faulty_config(tmp_path)
    record = tmp_path / "t.sqlite"
    assert main(["run", config, "--cycles", "4", "--calibration", calibration,
                 "--record", str(record)]) == 0
    rows = sqlite3.connect(record).execute(
        "SELECT cycle, search FROM droplets ORDER BY rowid").fetchall()
    # Each delay's first droplet is searched for in the whole views, then in its window.
    assert [s for _, s in rows] == ["full", "full"] + ["window"] * 6


def test_plugins_command_documents_settings_with_defaults(capsys):
    assert main(["plugins", "--settings"]) == 0
    out = capsys.readouterr().out
    assert "camera.type: sim" in out and "detector.type: paper" in out
    assert "mirror_angle_deg = 45.0" in out and "threshold_fraction = 0.5" in out

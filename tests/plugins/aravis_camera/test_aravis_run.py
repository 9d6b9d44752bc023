"""`dropwatch run configs/aravis-fake.yaml` end to end through the CLI, against the fake GigE
Vision camera: every cycle is monitored and recorded (the fake shows no droplet, so every
detection is `none`, and no frame is missing)."""

from __future__ import annotations

import sqlite3
import subprocess
import sys

import yaml

from dropwatch.cli.main import main
from dropwatch.config import load_config
from dropwatch.plugin_host import build_registry, make_plugin_manager


def placeholder_calibration(repo_root, out):
    """A calibration the aravis-fake rig accepts: the simulated rig's (same views; one frame per
    point, the quick way), relabelled with the rig's name and fingerprint. The fake's frames
    have no droplet to calibrate on."""
    config = repo_root / "configs" / "aravis-fake.yaml"
    sim_config = yaml.safe_load((repo_root / "configs" / "sim.yaml").read_text())
    sim_config["calibration"].update(frames_per_point=1, model="dlt")
    (out.parent / "sim.yaml").write_text(yaml.safe_dump(sim_config))
    sim = out.parent / "sim-cal.yaml"
    assert main(["calibrate", str(out.parent / "sim.yaml"), "--out", str(sim)]) == 0
    doc = yaml.safe_load(sim.read_text())
    rig = load_config(config, build_registry(make_plugin_manager()))
    doc["rig"] = {"name": rig.core.rig.name, "fingerprint": rig.rig_fingerprint()}
    out.write_text(yaml.safe_dump(doc))
    return config


def test_dropwatch_run_on_the_fake_camera_records_every_cycle(fake, repo_root, tmp_path):
    cal = tmp_path / "aravis-fake.calibration.yaml"
    config = placeholder_calibration(repo_root, cal)
    proc = subprocess.run([sys.executable, "-m", "dropwatch", "run", str(config), "--cycles",
                           "20", "--calibration", str(cal)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    db = sqlite3.connect(tmp_path / "dropwatch-aravis-fake.sqlite")
    assert db.execute("SELECT COUNT(*) FROM cycles").fetchone()[0] == 20
    rows = db.execute("SELECT status, frame_index FROM droplets").fetchall()
    assert len(rows) == 40
    # the ramp has no droplet: none in both views (missing) or a blob at its wrap (undetected)
    assert {r[0] for r in rows} <= {"missing", "undetected"} and "missing" in {r[0] for r in rows}
    assert sorted(r[1] for r in rows) == list(range(40))  # every grab brought a frame
    kinds = {k for (k,) in db.execute("SELECT kind FROM events")}
    assert "camera_fault" not in kinds

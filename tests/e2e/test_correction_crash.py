"""Crash windows of a correction, measured: dropwatch is killed (SIGKILL, no clean-up) at each
step of delivering one to a Marlin printer — before sending, after sending but before the
printer answered, after it answered, and before the outbox entry is removed — and restarted on
the same outbox. Every time, the printer's home offset ends where the confirmed corrections add
up, and no M206 jumps by more than one step (issue 14)."""

import os
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from dropwatch.config import load_yaml
from emulators.marlin import Marlin
from emulators.pty_peer import PtyPeer

DEMO = Path(__file__).resolve().parents[2] / "configs" / "sim-closed-loop.yaml"
MAX_STEP_UM = 2.0
KILLED_AT = 2  # the second correction's delivery is where dropwatch dies


class KillingMarlin(Marlin):
    """Marlin that, once armed, kills the host when the ``nth`` M206 since arming has been run
    and before its ``ok`` goes out: the printer applied it, dropwatch never heard."""

    def __init__(self):
        super().__init__(busy_interval_s=None)
        self.victim: tuple[int, int] | None = None  # (pid, M206 count to kill at)

    def arm(self, pid: int, nth: int) -> None:
        done = sum(c.startswith("M206") for c in self.executed)
        self.victim = (pid, done + nth)

    def _execute(self, text):
        replies = super()._execute(text)
        m206 = sum(c.startswith("M206") for c in self.executed)
        if self.victim and text.startswith("M206") and m206 == self.victim[1]:
            os.kill(self.victim[0], signal.SIGKILL)
            self.victim = None
        return replies


def config(tmp_path, port) -> Path:
    data, _ = load_yaml(DEMO)
    data["strobe"].update(drift_um_per_1000=[60.0, -30.0, 0.0], drive_step_at_droplet=None)
    data["process"].update(subgroup_cycles=5, baseline_subgroups=4, landing_tolerance_um=50)
    data["correction"].update(max_step_um=MAX_STEP_UM, correct_speed=False)
    # the only correction target: the simulated droplets do not follow, so the loop keeps
    # proposing steps, each of them a delivery to kill
    data["alarms"] = [{"type": "gcode", "name": "printer", "port": str(port),
                       "connect_delay_s": 0, "timeout_s": 2.0, "corrections": True,
                       "flavor": "marlin", "min_interval_s": 0, "max_step_um": MAX_STEP_UM}]
    data["delivery"] = {"outbox_path": str(tmp_path / "outbox.sqlite"),
                        "backoff_initial_s": 0.05, "backoff_max_s": 0.2,
                        "drain_timeout_s": 10}
    data["record"] = {"path": str(tmp_path / "run.sqlite")}
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def dropwatch(cfg: Path, cycles: int, calibration: Path, failpoint: str | None = None):
    env = {**os.environ, "DROPWATCH_FAILPOINTS": failpoint or ""}
    args = [sys.executable, "-m", "dropwatch", "run", str(cfg), "--cycles", str(cycles)]
    args += ["--calibration", str(calibration)] if calibration.exists() else \
        ["--save-calibration", str(calibration)]
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def ledger(tmp_path):
    db = sqlite3.connect(tmp_path / "outbox.sqlite")
    row = db.execute("SELECT base_x_um, total_x_um, total_y_um, last_seq, doubt FROM "
                     "corrections WHERE target = 'printer'").fetchone()
    db.close()
    return row


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """One calibration for every kill (a calibration depends on the camera and views only)."""
    tmp = tmp_path_factory.mktemp("calibrate")
    marlin = Marlin(busy_interval_s=None)
    peer = PtyPeer(marlin, link=tmp / "ttyPRINTER")
    marlin.attach(peer.send)
    path = tmp / "cal.yaml"
    try:
        proc = dropwatch(config(tmp, peer.port), 0, path)
        _, err = proc.communicate(timeout=120)
    finally:
        peer.close()
    assert proc.returncode == 0 and path.exists(), err
    return path


STAGES = ("correction.before_send", "answer_lost", "correction.after_apply",
          "correction.before_remove")


def test_a_kill_at_any_step_of_a_correction_leaves_the_printer_where_they_add_up(
        tmp_path, calibration):
    """One printer, one outbox, four runs killed in turn at each step of their second
    correction, then a clean run: each restart resolves the correction the kill left in doubt
    (the Marlin presets are absolute: sent again unchanged) before anything else."""
    marlin = KillingMarlin()
    peer = PtyPeer(marlin, link=tmp_path / "ttyPRINTER")
    marlin.attach(peer.send)
    cfg = config(tmp_path, peer.port)
    ran = []  # M206 the printer ran by the end of each stage
    try:
        for where in STAGES:
            failpoint = None if where == "answer_lost" else f"{where}@{KILLED_AT}"
            proc = dropwatch(cfg, 400, calibration, failpoint)
            if where == "answer_lost":
                marlin.arm(proc.pid, KILLED_AT)
            proc.communicate(timeout=120)
            assert proc.returncode == -signal.SIGKILL, f"not killed at {where}"
            assert ledger(tmp_path)[4] is not None, f"{where}: no correction left in doubt"
            ran.append(sum(c.startswith("M206") for c in marlin.executed))
        last = dropwatch(cfg, 60, calibration)  # the baseline again, then corrections
        _, err = last.communicate(timeout=120)
        assert last.returncode == 0, err
    finally:
        peer.close()
    m206_mm = [float(c.split()[1][1:]) for c in marlin.executed if c.startswith("M206")]
    base_x, total_x, total_y, last_seq, doubt = ledger(tmp_path)
    assert doubt is None and last_seq >= 2 * len(STAGES) + 1  # resolved, corrected after
    # the printer holds what the ledger says it confirmed, to Marlin's 0.1 µm of M206
    assert marlin.home_offset["X"] * 1000 == pytest.approx(base_x + total_x, abs=0.11)
    assert marlin.home_offset["Y"] * 1000 == pytest.approx(total_y, abs=0.11)
    # no jump: each M206 is at most one step from the one before (a resend is no step)
    jumps = [abs(b - a) * 1000 for a, b in zip([0.0] + m206_mm, m206_mm)]
    assert max(jumps) <= MAX_STEP_UM + 0.11, m206_mm
    # every correction the ledger counts reached the printer once as a new offset; the ones
    # a kill left in doubt after sending were sent once more, unchanged, and nothing else
    assert len(set(m206_mm)) == last_seq
    assert ran[0] == KILLED_AT - 1  # killed before sending its second: the printer never saw it
    assert len(m206_mm) - last_seq == len(STAGES) - 1  # three resends of a sent command

"""A run killed mid-flight keeps every cycle it committed, whole and in order (it can lose only
the last uncommitted batch, ≤ the recorder's max_delay_s); Ctrl-C ends it with a summary."""

import re
import signal
import sqlite3
import subprocess
import sys
import time

import pytest


def start_run(cwd, *extra):
    return subprocess.Popen([sys.executable, "-m", "dropwatch", "run", *extra], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_cycles(db_path, n, proc, timeout_s=120.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        if db_path.exists():
            try:
                with sqlite3.connect(db_path, timeout=1) as db:
                    if db.execute("SELECT count(*) FROM cycles").fetchone()[0] >= n:
                        return
            except sqlite3.OperationalError:
                pass  # the schema is being created
        time.sleep(0.1)
    pytest.fail(f"fewer than {n} cycles recorded in {timeout_s} s")


def test_sigkill_loses_no_recorded_cycle(tmp_path):
    proc = start_run(tmp_path)
    try:
        wait_for_cycles(tmp_path / "dropwatch-run.sqlite", 10, proc)
        proc.kill()  # SIGKILL: no cleanup, no final commit
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    db = sqlite3.connect(tmp_path / "dropwatch-run.sqlite")
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    cycles = [r[0] for r in db.execute("SELECT cycle FROM cycles ORDER BY cycle")]
    assert len(cycles) >= 10 and cycles == list(range(len(cycles)))
    # Each committed cycle is whole: both of its droplets are there.
    per_cycle = db.execute("SELECT cycle, count(*) FROM droplets GROUP BY cycle").fetchall()
    assert [n for _, n in per_cycle] == [2] * len(cycles)


def test_ctrl_c_ends_the_run_with_a_summary(tmp_path):
    proc = start_run(tmp_path)
    wait_for_cycles(tmp_path / "dropwatch-run.sqlite", 3, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "dropwatch run summary" in err
    db = sqlite3.connect(tmp_path / "dropwatch-run.sqlite")
    n = db.execute("SELECT count(*) FROM cycles").fetchone()[0]
    assert re.search(rf"cycles\s*│\s*{n}\s", err)
    # The cycle in progress at Ctrl-C was finished and recorded whole.
    assert db.execute("SELECT count(*) FROM droplets").fetchone()[0] == 2 * n

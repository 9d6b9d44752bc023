"""A run killed mid-flight keeps every cycle it committed, whole and in order, and loses only
the last ones, about the recorder's max_delay_s (0.2 s) and the cycle in progress: measured
here, in the record's own clock. While it runs, a second dropwatch cannot take its record but
a reader can read it; once it is killed, its lock is gone with it. Ctrl-C ends a run with a
summary."""

import re
import signal
import sqlite3
import subprocess
import sys
import time


from dropwatch.process import run_report
from dropwatch.storage.owner_lock import claim
from dropwatch.storage.recorder import Recorder

from cli_helpers import run, sim_run_config, wait_for_cycles

MAX_DELAY_S = Recorder.__init__.__kwdefaults__["max_delay_s"]  # the README's "0.2 s"
# Beyond max_delay_s and the cycle in progress: the commit itself (milliseconds), the writer
# thread waking and getting the GIL from the loop's thread (5 ms switch interval), and this
# test's own sleep and kill being late on a loaded machine (2 cores shared). Measured extra
# on such a machine: under 0.1 s; the bound allows for more.
SLACK_S = 0.25


def start_run(cwd, *extra):
    return subprocess.Popen([sys.executable, "-m", "dropwatch", "run", *map(str, extra)],
                            cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_a_commit(db_path, proc, timeout_s=30.0):
    """Return within 10 ms of the run's next commit."""
    def count():
        with sqlite3.connect(db_path, timeout=1) as db:
            return db.execute("SELECT count(*) FROM cycles").fetchone()[0]

    before = count()
    deadline = time.monotonic() + timeout_s
    while count() == before:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.01)


def second_dropwatch_and_a_reader(config, record, cal, pid, capsys):
    """While the run is live: another `dropwatch run` on its record is refused in one line;
    the process report's reader reads the record all the same."""
    code, _, err = run(capsys, "run", config, "--calibration", cal, "--cycles", 1)
    assert code == 2
    assert re.fullmatch(rf"dropwatch: error: record {re.escape(str(record))} is in use by "
                        rf"another dropwatch \(pid {pid}, since 20[-\d]+ [:\d]+\)\n", err), err
    assert len(run_report.load_run(record).columns["landing_x_um"]) >= 1


def test_sigkill_loses_only_the_last_cycles_and_the_lock_dies_with_the_process(
        tmp_path, sim_calibration, capsys):
    figures = []
    # Killed at three points of the writer's round (a commit 0.2 s after the first cycle
    # queued since the last one): 0.05 s after a commit (the test sees it within its 10 ms
    # poll), 0.15 s, and 0.25 s, about when the next is due: the most there is to lose.
    for i, phase_s in enumerate((0.05, 0.15, 0.25)):
        folder = tmp_path / f"kill{i}"
        folder.mkdir()
        config = sim_run_config(folder)
        record = folder / "run.sqlite"
        spawned = time.monotonic()
        proc = start_run(folder, config, "--calibration", sim_calibration)
        try:
            wait_for_cycles(record, 8, proc)
            if i == 0:
                second_dropwatch_and_a_reader(config, record, sim_calibration, proc.pid, capsys)
            wait_for_a_commit(record, proc)
            time.sleep(phase_s)
            # The record's t_s is the loop's time.monotonic(): CLOCK_MONOTONIC, one clock for
            # every process of the machine, so this is the kill time in the record's clock.
            killed_s = time.monotonic()
            proc.kill()  # SIGKILL: no cleanup, no final commit
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
        db = sqlite3.connect(record)
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        cycles = [r[0] for r in db.execute("SELECT cycle FROM cycles ORDER BY cycle")]
        assert len(cycles) >= 8 and cycles == list(range(len(cycles)))
        # Each committed cycle is whole: both of its droplets are there.
        per_cycle = db.execute("SELECT cycle, count(*) FROM droplets GROUP BY cycle").fetchall()
        assert [n for _, n in per_cycle] == [2] * len(cycles)
        times = db.execute("SELECT t_s, total_s FROM cycles ORDER BY cycle").fetchall()
        db.close()
        assert spawned < times[0][0] < killed_s  # the same clock indeed
        t_s, total_s = times[-1]
        lost_s = killed_s - (t_s + total_s)  # since the end of the last committed cycle
        steady = sorted(total for _, total in times[1:])  # the first cycle warms up
        rate = (len(times) - 2) / (t_s - times[1][0])
        figures.append((phase_s, lost_s, steady[-1], steady[len(steady) // 2], rate))
        with claim(record, "record"):  # the killed run's lock went with it: free for the next
            pass
    print("kill -9: " + "; ".join(f"killed {p:.2f} s after a commit: {lost:.3f} s lost "
                                  f"(cycles: longest {longest:.3f} s, median {median:.3f} s, "
                                  f"{rate:.1f}/s)" for p, lost, longest, median, rate in figures))
    for phase_s, lost_s, longest_s, _, _ in figures:
        # What it loses: the cycles queued since the last commit (at most max_delay_s of them)
        # and the cycle in progress (at most the longest cycle but the first), plus the slack.
        assert 0 < lost_s <= MAX_DELAY_S + longest_s + SLACK_S, figures


def test_ctrl_c_ends_the_run_with_a_summary(tmp_path, sim_calibration):
    config = sim_run_config(tmp_path)
    record = tmp_path / "run.sqlite"
    proc = start_run(tmp_path, config, "--calibration", sim_calibration)
    wait_for_cycles(record, 3, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err  # its own status: the run was interrupted
    assert "dropwatch run summary (interrupted)" in err
    db = sqlite3.connect(record)
    n = db.execute("SELECT count(*) FROM cycles").fetchone()[0]
    assert re.search(rf"cycles\s*│\s*{n}\s", err)
    # The cycle in progress at Ctrl-C was finished and recorded whole.
    assert db.execute("SELECT count(*) FROM droplets").fetchone()[0] == 2 * n

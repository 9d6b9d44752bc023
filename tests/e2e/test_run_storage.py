"""`dropwatch run` when its storage fails: a record or outbox that cannot be used is one line
before calibrating; a record locked or on a full disk costs cycles of the record, counted and
reported, never the monitoring; Ctrl-C ends a close that retries a failing record."""

import re
import resource
import signal
import sqlite3
import threading
import time

from cli_helpers import alarm_cycles, alarming_run_config, lock_when, run, sim_run_config
from cli_helpers import start_run as start


def lock_once_opened(record, proc) -> sqlite3.Connection:
    """Once the run has opened its record (its runs row is there), its write lock, before the
    first cycle is committed."""
    return lock_when(record, "SELECT count(*) FROM runs", proc)


def committed(record) -> int:
    with sqlite3.connect(record) as db:
        return db.execute("SELECT count(*) FROM cycles").fetchone()[0]


def assert_loss_reported(err, record, cycles, returncode):
    """The summary ran all ``cycles``; the record lacks some, and the last line says how many,
    as many as the record lacks; the exit status fails the run only if it lacks them all."""
    kept = committed(record)
    lost = cycles - kept
    assert lost > 0, err
    assert re.search(rf"cycles\s*│\s*{cycles}\s", err), err  # monitoring went on
    assert f"located {2 * cycles}/{2 * cycles}" in err
    last = err.strip().splitlines()[-1]
    level = "error" if kept == 0 else "warning"
    # the events lost are those of the lost cycles: the storage_fault the loop raised among
    # them (the record cannot hold the news of its own failure; the alarm targets got it)
    match = re.match(rf"dropwatch: {level}: record {re.escape(str(record))}: {lost} of "
                     rf"{cycles} cycles \((\d+) rows, (\d+) events\) could not be written \(",
                     last)
    assert match and int(match.group(1)) == 3 * lost + int(match.group(2)), last
    assert returncode == (1 if kept == 0 else 0), err
    with sqlite3.connect(record) as db:  # what it kept is whole and in order
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert [c for c, in db.execute("SELECT cycle FROM cycles ORDER BY rowid")] == \
            list(range(kept))
    return last


def test_a_record_with_another_schema_is_one_line_before_calibrating(tmp_path):
    config = sim_run_config(tmp_path)
    record = tmp_path / "run.sqlite"
    with sqlite3.connect(record) as db:
        db.execute("CREATE TABLE droplets (run_id INTEGER, cycle INTEGER, image BLOB)")
    proc = start(config, "--cycles", 20)  # no --calibration: it would calibrate first
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert err.splitlines() == [f"dropwatch: error: record {record}: table droplets has another "
                                "schema (columns run_id, cycle, image); use another record path"]
    # Before the rig was built: nothing calibrated, no outbox opened.
    assert sorted(p.name for p in tmp_path.iterdir()) == \
        ["outbox.sqlite.lock", "rig.yaml", "run.sqlite", "run.sqlite.lock"]


def test_an_outbox_that_is_not_a_database_is_one_line_before_calibrating(tmp_path, capsys):
    config = sim_run_config(tmp_path)
    outbox = tmp_path / "outbox.sqlite"
    outbox.write_bytes(b"not a database, just bytes " * 200)
    code, _, err = run(capsys, "run", config, "--cycles", 1)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert err.startswith(f"dropwatch: error: outbox {outbox}: cannot be opened: "), err
    assert not (tmp_path / "run.calibration.yaml").exists()  # before calibrating


def test_a_record_or_outbox_path_that_is_a_folder_is_one_line(tmp_path, capsys):
    config = sim_run_config(tmp_path)
    (tmp_path / "outbox.sqlite").mkdir()
    code, _, err = run(capsys, "run", config, "--cycles", 1)
    assert (code, err) == (2, f"dropwatch: error: outbox {tmp_path / 'outbox.sqlite'}: is a "
                              "folder, not a file; use a file path\n")
    code, _, err = run(capsys, "run", config, "--cycles", 1, "--record", tmp_path)
    assert (code, err) == (2, f"dropwatch: error: record {tmp_path}: is a folder, not a file; "
                              "use a file path\n")
    assert not (tmp_path / "run.calibration.yaml").exists()


def test_a_record_locked_by_another_program_costs_the_record_not_the_monitoring(
        tmp_path, sim_calibration):
    """Issue 14 case 5: every cycle raises an alarm; with the record locked, each alarm is
    still delivered (the loop never waits for the record) and a storage_fault says so."""
    cycles = 80  # the record shows as failing after its 1 s lock wait: cycles go on past it
    config = alarming_run_config(tmp_path, close_timeout_s=1.0)
    record = tmp_path / "run.sqlite"
    proc = start(config, "--calibration", sim_calibration, "--cycles", cycles)
    db = lock_once_opened(record, proc)
    try:
        out, err = proc.communicate(timeout=120)
    finally:
        db.execute("ROLLBACK")
        db.close()
    assert alarm_cycles(err) == set(range(cycles)), err  # every alarm, none waited for
    assert "storage_fault: record" in err and "cannot be written" in err, err
    last = assert_loss_reported(err, record, cycles, proc.returncode)
    assert last.endswith("(OperationalError: database is locked)")
    assert "cannot write the record (OperationalError: database is locked)" in err


def test_a_full_disk_under_the_record_costs_the_record_not_the_monitoring(
        tmp_path, sim_calibration):
    # A real full disk for dropwatch alone: no file of its may grow past 40 KiB (writes past
    # it fail with EFBIG; Python ignores SIGXFSZ). Measured: opening takes 20.6 KiB of the
    # record's write-ahead log and 32 KiB of its shared memory, the outbox as much; each
    # commit adds 8 KiB for one cycle, ~0.4 KiB a cycle in a large batch: at most ~45 of the
    # 60 cycles can ever fit, however the machine's speed batches them.
    limit = 40 * 1024
    config = sim_run_config(tmp_path, close_timeout_s=1.0)
    record = tmp_path / "run.sqlite"
    proc = start(config, "--calibration", sim_calibration, "--cycles", 60,
                 preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)))
    out, err = proc.communicate(timeout=180)
    last = assert_loss_reported(err, record, 60, proc.returncode)
    assert last.endswith("(OperationalError: disk I/O error)") or "is full" in last, last
    assert (tmp_path / "run.sqlite-wal").stat().st_size <= limit


def test_ctrl_c_ends_a_close_that_retries_a_failing_record(tmp_path, sim_calibration):
    config = sim_run_config(tmp_path, close_timeout_s=600.0)  # only Ctrl-C ends the retrying
    record = tmp_path / "run.sqlite"
    proc = start(config, "--calibration", sim_calibration, "--cycles", 3)
    lines, closing = [], []

    def read_stderr():
        for line in proc.stderr:
            lines.append(line)
            if "Ctrl-C gives up" in line:
                closing.append(line)

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    db = lock_once_opened(record, proc)
    try:
        deadline = time.monotonic() + 120
        while not closing and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.01)
        assert closing, "".join(lines)
        waiting = 3 * (3 - committed(record))
        assert f"retrying for up to 600 s to save {waiting} rows" in closing[0]
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        took = time.monotonic() - t0
        reader.join(10)
    finally:
        if proc.poll() is None:
            proc.kill()
        db.execute("ROLLBACK")
        db.close()
    err = "".join(lines)
    assert took < 5.0, err
    assert f"closed with {waiting} rows ({waiting // 3} cycles) not written" in err
    assert_loss_reported(err, record, 3, proc.returncode)

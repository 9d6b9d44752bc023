"""Opening the record: a file that cannot be used is one line at once, a locked one is retried
for a bounded time, and one dropwatch at a time owns it (readers are not kept out)."""

import os
import signal
import sqlite3
import threading
import time

import pytest

from dropwatch.storage import owner_lock
from dropwatch.storage import recorder as recorder_module
from dropwatch.storage.faults import StorageError
from dropwatch.storage.owner_lock import OwnerLock, claim
from dropwatch.storage.recorder import Recorder

from test_recorder import counts, cycle_record


def one_line(info) -> str:
    text = str(info.value)
    assert "\n" not in text
    return text


def test_a_folder_as_the_record_is_one_line(tmp_path):
    with pytest.raises(StorageError) as info:
        Recorder(tmp_path)
    assert one_line(info) == f"record {tmp_path}: is a folder, not a file; use a file path"


def test_a_folder_that_cannot_be_created_is_one_line(tmp_path):
    (tmp_path / "file").write_text("")
    path = tmp_path / "file" / "sub" / "run.sqlite"
    with pytest.raises(StorageError) as info:
        Recorder(path)
    assert one_line(info).startswith(f"record {path}: cannot create its folder "
                                     f"{tmp_path / 'file' / 'sub'} (")


def test_a_folder_that_cannot_be_written_and_a_read_only_file_are_one_line(tmp_path,
                                                                            monkeypatch):
    path = tmp_path / "run.sqlite"
    Recorder(path).close()
    # As root (CI containers) permissions cannot say no, so os.access says it for them.
    monkeypatch.setattr(owner_lock.os, "access", lambda p, mode: str(p) != str(tmp_path))
    with pytest.raises(StorageError) as info:
        Recorder(path)
    assert one_line(info) == f"record {path}: its folder {tmp_path} cannot be written"
    monkeypatch.setattr(owner_lock.os, "access", lambda p, mode: str(p) != str(path))
    with pytest.raises(StorageError) as info:
        Recorder(path)
    assert one_line(info) == f"record {path}: the file is read-only; use another record path"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes read-only files")
def test_a_really_read_only_file_is_one_line(tmp_path):
    path = tmp_path / "run.sqlite"
    Recorder(path).close()
    path.chmod(0o444)
    with pytest.raises(StorageError, match="the file is read-only"):
        Recorder(path)


def test_a_file_that_is_not_sqlite_is_one_line_and_left_as_it_was(tmp_path):
    path = tmp_path / "notes.sqlite"
    path.write_text("these are my notes, not a database\n" * 50)
    before = path.read_bytes()
    with pytest.raises(StorageError) as info:
        Recorder(path)
    assert one_line(info) == (f"record {path}: not an SQLite database (DatabaseError: file is "
                              "not a database); use another record path")
    assert path.read_bytes() == before


@pytest.mark.parametrize("droplets", [
    "CREATE TABLE droplets (run_id INTEGER, cycle INTEGER, image BLOB)",  # another column set
    # a column missing in the middle: it cannot be added where the inserts expect it
    recorder_module.SCHEMA.split(";")[1].replace("residual_px REAL,", ""),
])
def test_a_table_with_another_schema_is_one_line_and_left_as_it_was(tmp_path, droplets):
    path = tmp_path / "other.sqlite"
    with sqlite3.connect(path) as db:
        db.execute(droplets)
    before = path.read_bytes()
    with pytest.raises(StorageError) as info:
        Recorder(path)
    text = one_line(info)
    assert text.startswith(f"record {path}: table droplets has another schema (columns run_id, "
                           "cycle, ")
    assert text.endswith("); use another record path")
    assert path.read_bytes() == before  # not even switched to WAL
    with sqlite3.connect(path) as db:
        assert [r[0] for r in db.execute("SELECT name FROM sqlite_master")] == ["droplets"]


def test_an_old_record_gains_the_columns_added_since(tmp_path):
    path = tmp_path / "old.sqlite"
    # The cycles table of a record from before the process columns (their order is ours).
    added = recorder_module.PROCESS_COLUMNS
    columns = recorder_module.COLUMNS["cycles"]
    old = columns[:columns.index(added[0])]
    with sqlite3.connect(path) as db:
        db.execute(f"CREATE TABLE cycles ({', '.join(old)})")
    rec = Recorder(path)
    rec.record(cycle_record(0))
    rec.close()
    assert counts(path) == (1, 2, 0)
    with sqlite3.connect(path) as db:
        have = [r[1] for r in db.execute("PRAGMA table_info(cycles)")]
    assert have == recorder_module.COLUMNS["cycles"]


def test_a_record_locked_at_open_is_retried_then_reported(tmp_path):
    path = tmp_path / "run.sqlite"
    Recorder(path).close()
    other = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    other.execute("BEGIN EXCLUSIVE")
    try:
        t0 = time.monotonic()
        with pytest.raises(StorageError) as info:
            Recorder(path, open_timeout_s=0.5)
        assert time.monotonic() - t0 < 5.0
        assert one_line(info) == (f"record {path}: cannot be written (OperationalError: "
                                  "database is locked), still after 0.5 s of retries")
        # Released while the next one retries: it opens.
        release = threading.Timer(0.3, other.execute, ("ROLLBACK",))
        release.start()
        rec = Recorder(path, open_timeout_s=30)
        release.join()
    finally:
        other.close()
    rec.record(cycle_record(0))
    rec.close()
    assert counts(path) == (1, 2, 0)


def hold_in_another_process(path):
    """Fork a process that takes the owner lock of ``path`` and holds it; returns its pid."""
    ready_r, ready_w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: lock, say so, then wait to be killed
        try:
            OwnerLock(path, "record").acquire()
            os.write(ready_w, b"1")
            time.sleep(60)
        finally:
            os._exit(0)
    os.close(ready_w)
    assert os.read(ready_r, 1) == b"1"
    os.close(ready_r)
    return pid


def test_a_record_another_process_owns_is_refused_until_that_process_dies(tmp_path):
    path = tmp_path / "run.sqlite"
    Recorder(path).close()
    pid = hold_in_another_process(path)
    try:
        with pytest.raises(StorageError) as info:
            Recorder(path)
        text = one_line(info)
        assert text.startswith(f"record {path} is in use by another dropwatch (pid {pid}, "
                               "since 20")
        # Readers do not take the lock: they read beside the owner.
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        assert db.execute("SELECT count(*) FROM runs").fetchone() == (1,)
        db.close()
    finally:
        os.kill(pid, signal.SIGKILL)  # no cleanup: the lock goes with the process
        os.waitpid(pid, 0)
    rec = Recorder(path)
    rec.record(cycle_record(0))
    rec.close()
    assert counts(path) == (1, 2, 0)


def test_the_owner_lock_is_shared_within_a_process_and_released_by_its_last_holder(tmp_path):
    path = tmp_path / "outbox.sqlite"
    first = claim(path, "outbox")
    with OwnerLock(path, "outbox") as second:
        assert first.held and second.held
    first.release()
    first.release()  # idempotent
    pid = hold_in_another_process(path)  # it could take it: nobody holds it any more
    try:
        with pytest.raises(StorageError, match=f"outbox {path} is in use by another dropwatch "
                                               f"\\(pid {pid}, since "):
            claim(path, "outbox")
    finally:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    assert (tmp_path / "outbox.sqlite.lock").exists()  # left, never removed


def test_an_old_runs_table_gains_how_each_run_ended(tmp_path):
    """A record from before runs had ended_s/end_reason: its runs keep NULL there (not known),
    the new run gets its end."""
    path = tmp_path / "old.sqlite"
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE runs (run_id INTEGER PRIMARY KEY, started_s REAL, config TEXT, "
                   "rig_name TEXT, calibration TEXT)")
        db.execute("INSERT INTO runs VALUES (1, 0.5, 'old.yaml', 'rig', 'cal.yaml')")
    rec = Recorder(path)
    rec.record(cycle_record(0))
    rec.close(end_reason="SIGTERM")
    with sqlite3.connect(path) as db:
        have = [r[1] for r in db.execute("PRAGMA table_info(runs)")]
        rows = db.execute("SELECT run_id, config, end_reason FROM runs ORDER BY run_id").fetchall()
        ended_s = db.execute("SELECT ended_s FROM runs WHERE run_id = 2").fetchone()[0]
    assert have == recorder_module.COLUMNS["runs"]
    assert have[-2:] == ["ended_s", "end_reason"]
    assert rows == [(1, "old.yaml", None), (2, "", "SIGTERM")]
    assert ended_s > time.time() - 60


def test_a_recorder_closed_without_an_end_leaves_it_unknown(tmp_path):
    path = tmp_path / "r.sqlite"
    rec = Recorder(path)
    rec.close()
    with sqlite3.connect(path) as db:
        assert db.execute("SELECT ended_s, end_reason FROM runs").fetchone() == (None, None)
    other = Recorder(tmp_path / "s.sqlite")
    with pytest.raises(ValueError, match="end_reason 'stopped'"):
        other.close(end_reason="stopped")
    other.close()

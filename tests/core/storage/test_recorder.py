"""The recorder: batched on a writer thread, in cycle order, nothing lost on a stop or a passing
failure; nobody waits on a failing disk, and what it cannot keep is dropped whole and counted."""

import logging
import math
import sqlite3
import threading
import time

import pytest

from dropwatch.storage import recorder as recorder_module
from dropwatch.storage.recorder import PROCESS_COLUMNS, Recorder, RecorderError
from dropwatch.types import (CycleRecord, DetectStatus, Droplet, DropletStatus, Event, EventKind,
                             Velocity, ViewResult)

NEVER = 3600.0  # a max_delay_s that never comes: only flush() and close() commit


def cycle_record(c, events=(), located=True):
    droplets = []
    for i, delay in enumerate((400.0, 700.0)):
        if located:
            views = (ViewResult("real", DetectStatus.OK, 100.0 + c, 200.0 + i, 12.0, satellites=1),
                     ViewResult("mirror", DetectStatus.OK, 300.0 + c, 50.0 + i, 11.0))
            droplets.append(Droplet(c, 2 * c + i, 10.0 + c, delay, DropletStatus.OK, 1.0 * c,
                                    -2.0, -300.0 * i, 0.05, views))
        else:
            views = (ViewResult("real", DetectStatus.NONE), ViewResult("mirror", DetectStatus.OK,
                                                                        1.0, 2.0, 3.0))
            droplets.append(Droplet(c, 2 * c + i, 10.0 + c, delay, DropletStatus.UNDETECTED,
                                    views=views))
    velocity = Velocity(0.0, 0.0, -1.0) if located else None
    return CycleRecord(c, 10.0 + c, tuple(droplets), velocity, tuple(events),
                       {"capture_s": 1e-4, "detect_s": 2e-4, "locate_s": 1e-5, "total_s": 4e-4})


def event(c, message="x out of the box"):
    return Event(EventKind.OUT_OF_TOLERANCE, c, 10.0 + c, message, {"axis": "x", "value": c})


def read(path, sql):
    with sqlite3.connect(path) as db:
        return db.execute(sql).fetchall()


def counts(path):
    return tuple(read(path, f"SELECT count(*) FROM {t}")[0][0]
                 for t in ("cycles", "droplets", "events"))


def wait_until(condition, what, timeout_s=30.0):
    """Poll for a state another thread reaches (a generous deadline, not a timing assertion)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"never happened: {what}")
        time.sleep(0.005)


class FlakyDb:
    """The recorder's connection, with a batch's first droplet insert failing as a full disk
    would, after it has inserted its rows: the rollback must take them back out. ``attempts``
    counts the batches that reached their droplet insert."""

    def __init__(self, db, failures):
        self.db, self.failures, self.attempts = db, failures, 0
        self._first = False

    def _fail(self) -> bool:
        self.attempts += 1
        return self.attempts <= self.failures

    def execute(self, sql, *args):
        if sql == "BEGIN":
            self._first = True
        first = self._first and sql.startswith("INSERT INTO droplets")
        if first:
            self._first = False
            if self._fails_before():
                raise sqlite3.OperationalError("database is locked")
        cur = self.db.execute(sql, *args)
        if first and self._fail():
            raise sqlite3.OperationalError("database or disk is full")
        return cur

    def _fails_before(self) -> bool:
        return False

    def __getattr__(self, name):
        return getattr(self.db, name)


class BrokenDb(FlakyDb):
    """Fails every batch's droplet insert, before it writes, while ``broken`` is set."""

    def __init__(self, db):
        super().__init__(db, failures=0)
        self.broken = True

    def _fails_before(self) -> bool:
        if self.broken:
            self.attempts += 1
        return self.broken

    def _fail(self) -> bool:
        return False


class GatedDb:
    """The recorder's connection, with every batch held at the door until ``gate`` opens."""

    def __init__(self, db):
        self.db, self.gate, self.waiting = db, threading.Event(), threading.Event()

    def execute(self, sql, *args):
        if sql == "BEGIN":
            self.waiting.set()
            self.gate.wait()
        return self.db.execute(sql, *args)

    def __getattr__(self, name):
        return getattr(self.db, name)


def test_every_cycle_is_in_the_record_after_close_whole_and_in_order(tmp_path):
    path = tmp_path / "run.sqlite"
    recorder = Recorder(path, config_source="cfg", rig_name="rig", calibration="cal.yaml")
    n = 1000
    for c in range(n):
        recorder.record(cycle_record(c, events=[event(c)] if c % 97 == 0 else (),
                                     located=c % 5 != 0))
    recorder.close()
    assert counts(path) == (n, 2 * n, len(range(0, n, 97)))
    assert read(path, "SELECT cycle FROM cycles ORDER BY rowid") == [(c,) for c in range(n)]
    droplets = read(path, "SELECT cycle, frame_index FROM droplets ORDER BY rowid")
    assert droplets == [(c, 2 * c + i) for c in range(n) for i in (0, 1)]
    assert read(path, "SELECT cycle FROM events ORDER BY rowid") == \
        [(c,) for c in range(0, n, 97)]
    assert read(path, "SELECT DISTINCT run_id FROM droplets") == [(recorder.run_id,)]
    assert read(path, "SELECT config, rig_name, calibration FROM runs") == \
        [("cfg", "rig", "cal.yaml")]


def test_rows_hold_what_the_cycle_measured_and_null_for_what_it_did_not(tmp_path):
    path = tmp_path / "run.sqlite"
    recorder = Recorder(path)
    recorder.record(cycle_record(3, events=[event(3)]))
    recorder.record(cycle_record(4, located=False))
    recorder.close()
    rows = read(path, "SELECT * FROM droplets ORDER BY rowid")
    assert rows[1] == (recorder.run_id, 3, 7, 13.0, 700.0, "ok", 3.0, -2.0, -300.0, 0.05,
                       "ok", 103.0, 201.0, 12.0, "ok", 303.0, 51.0, 11.0, 1, "full",
                       None, None, None, None,  # not sized: no size, and no reason either
                       None)  # a rig of one nozzle: no nozzle id
    # Not located: the NaN position and the NaN centroid of the empty view are NULL.
    assert rows[2] == (recorder.run_id, 4, 8, 14.0, 400.0, "undetected", None, None, None, None,
                       "none", None, None, None, "ok", 1.0, 2.0, 3.0, 0, "full",
                       None, None, None, None, None)
    cycles = read(path, "SELECT * FROM cycles ORDER BY rowid")
    no_process = (None,) * len(PROCESS_COLUMNS)  # no process section: nothing landed
    assert cycles == [(recorder.run_id, 3, 13.0, 0.0, 0.0, -1.0, 1.0, 1e-4, 2e-4, 1e-5, 4e-4, 1,
                       *no_process, None, None),  # no volume, no size time
                      (recorder.run_id, 4, 14.0, None, None, None, None, 1e-4, 2e-4, 1e-5,
                       4e-4, 0, *no_process, None, None)]
    assert read(path, "SELECT cycle, t_s, kind, message, details FROM events") == \
        [(3, 13.0, "out_of_tolerance", "x out of the box", '{"axis": "x", "value": 3}')]
    assert math.isclose(Velocity(0.3, -0.4, 1.2).speed_m_s, 1.3)


def test_flush_makes_everything_recorded_so_far_visible(tmp_path):
    path = tmp_path / "run.sqlite"
    recorder = Recorder(path, max_delay_s=NEVER)
    for c in range(50):
        recorder.record(cycle_record(c))
    assert counts(path) == (0, 0, 0)  # batched, not committed one by one
    assert recorder.pending_rows == 150
    assert recorder.flush() is True
    assert counts(path) == (50, 100, 0) and recorder.pending_rows == 0
    recorder.record(cycle_record(50))
    recorder.write_events([event(50, "link lost")])  # commits the cycle before it as well
    assert counts(path) == (51, 102, 1)
    recorder.write(cycle_record(51))
    assert counts(path) == (52, 104, 1)
    assert recorder.flush() is True  # nothing queued: returns at once
    recorder.close()


def test_idle_records_are_committed_without_a_flush(tmp_path):
    path = tmp_path / "run.sqlite"
    recorder = Recorder(path, max_delay_s=0.01)
    recorder.record(cycle_record(0))
    wait_until(lambda: counts(path) == (1, 2, 0), "the writer committing after max_delay_s")
    recorder.close()


def test_a_failing_write_loses_nothing_and_the_rows_arrive_after_recovery(tmp_path, caplog):
    path = tmp_path / "run.sqlite"
    recorder = Recorder(path, max_delay_s=NEVER, backoff_initial_s=0.001, backoff_max_s=0.01)
    flaky = recorder._db = FlakyDb(recorder._db, failures=2)
    for c in range(10):
        recorder.record(cycle_record(c))
    with caplog.at_level(logging.WARNING, logger="dropwatch.storage.recorder"):
        assert recorder.flush(while_failing=True) is True  # through two failed attempts
        for c in range(10, 20):  # and on as usual afterwards
            recorder.record(cycle_record(c))
        recorder.close()
    assert flaky.attempts == 4 and recorder.failures == 2 and recorder.last_error is None
    assert counts(path) == (20, 40, 0)  # each row once: the failed tries were rolled back
    assert read(path, "SELECT cycle FROM cycles ORDER BY rowid") == [(c,) for c in range(20)]
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "database or disk is full" in errors[0].getMessage()
    assert "30 rows kept" in errors[0].getMessage()
    assert any("writing again after 2 failed attempts" in r.getMessage() for r in caplog.records)


def test_while_the_disk_fails_the_loop_goes_on_queueing_and_it_is_logged_once(tmp_path, caplog):
    path = tmp_path / "run.sqlite"
    recorder = Recorder(path, max_delay_s=0.001, backoff_initial_s=0.001, backoff_max_s=0.002)
    broken = recorder._db = BrokenDb(recorder._db)
    with caplog.at_level(logging.WARNING, logger="dropwatch.storage.recorder"):
        for c in range(10):
            recorder.record(cycle_record(c))
        wait_until(lambda: broken.attempts >= 5, "five failed attempts")
        assert recorder.flush(timeout_s=0.01) is False  # cannot be committed while it fails
        assert recorder.last_error == "OperationalError: database is locked"
        for c in range(10, 30):  # record() does not wait for the failing writer
            recorder.record(cycle_record(c, events=[event(c)] if c == 20 else ()))
        assert counts(path) == (0, 0, 0) and recorder.pending_rows == 30 * 3 + 1
        health = recorder.health()
        assert health.failing and health.error == "OperationalError: database is locked"
        assert (health.pending_rows, health.lost_rows) == (91, 0)
        assert "cannot be written (OperationalError: database is locked); 91 rows waiting" \
            == health.describe()
        broken.broken = False
        assert recorder.flush(while_failing=True) is True
    assert counts(path) == (30, 60, 1)
    assert read(path, "SELECT cycle FROM cycles ORDER BY rowid") == [(c,) for c in range(30)]
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and recorder.failures == broken.attempts >= 5
    assert not recorder.health().failing and recorder.health().describe() == ""
    recorder.close()


def test_flush_does_not_wait_on_a_failing_disk(tmp_path):
    recorder = Recorder(tmp_path / "run.sqlite", max_delay_s=NEVER, backoff_initial_s=0.01)
    broken = recorder._db = BrokenDb(recorder._db)
    recorder.record(cycle_record(0))
    t0 = time.monotonic()
    assert recorder.flush() is False  # returns with the first failed attempt
    assert recorder.write(cycle_record(1)) is False  # failing already: returns at once
    assert recorder.write_events([event(1)]) is False
    assert time.monotonic() - t0 < 5.0  # (a generous bound: it is milliseconds)
    assert recorder.failing and recorder.pending_rows == 7
    assert recorder.flush(timeout_s=0.05, while_failing=True) is False  # waits, to no avail
    broken.broken = False
    assert recorder.flush(timeout_s=30, while_failing=True) is True
    assert counts(tmp_path / "run.sqlite") == (2, 4, 1) and not recorder.failing
    recorder.close()


def test_past_max_pending_rows_the_newest_cycles_are_dropped_whole_and_counted(tmp_path, caplog):
    path = tmp_path / "run.sqlite"
    recorder = Recorder(path, max_delay_s=0.001, max_pending_rows=30, backoff_initial_s=0.001,
                        backoff_max_s=0.005)
    broken = recorder._db = BrokenDb(recorder._db)
    with caplog.at_level(logging.WARNING, logger="dropwatch.storage.recorder"):
        # Cycles 0..9 fit (3 rows each, 30 in all); 10..39 are dropped, and record() never
        # waits for the failing writer.
        t0 = time.monotonic()
        kept = [recorder.record(cycle_record(c, events=[event(c)] if c == 20 else ()))
                for c in range(40)]
        assert time.monotonic() - t0 < 5.0
        assert kept == [True] * 10 + [False] * 30
        health = recorder.health()
        assert (health.pending_rows, health.lost_cycles, health.lost_rows, health.lost_events) \
            == (30, 30, 91, 1)
        assert health.describe().endswith("30 cycles (91 rows, 1 events) not written")
        broken.broken = False
        assert recorder.flush(while_failing=True) is True
        for c in range(40, 45):  # the queue has room again
            assert recorder.record(cycle_record(c)) is True
        recorder.close()
    # One gap, contiguous on both sides: the cycles queued before the queue filled, then those
    # recorded after it emptied.
    assert read(path, "SELECT cycle FROM cycles ORDER BY rowid") == \
        [(c,) for c in [*range(10), *range(40, 45)]]
    assert counts(path) == (15, 30, 0)
    messages = [r.getMessage() for r in caplog.records]
    assert sum("new cycles are dropped" in m for m in messages) == 1  # once per episode
    assert any("30 cycles (91 rows) dropped so far" in m for m in messages)
    assert recorder.lost_cycles == 30  # close() had nothing left to lose


def test_the_memory_kept_while_the_disk_fails_is_bounded_and_measured(tmp_path):
    import tracemalloc

    recorder = Recorder(tmp_path / "run.sqlite", max_delay_s=NEVER, max_pending_rows=3000)
    recorder._db = BrokenDb(recorder._db)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for c in range(1500):  # 4500 rows: the last 500 cycles are dropped
            recorder.record(cycle_record(c))
        per_row = (tracemalloc.get_traced_memory()[0] - before) / recorder.pending_rows
    finally:
        tracemalloc.stop()
    assert recorder.pending_rows == 3000 and recorder.lost_cycles == 500
    # The README's figure: 450 to 540 bytes a row measured, so 200 000 rows of two-droplet
    # cycles take 90 to 110 MB (140 MB at this bound).
    assert per_row < 700, per_row
    print(f"{per_row:.0f} bytes per queued row")
    assert recorder.close(timeout_s=0.05) is False


def test_close_on_a_failing_disk_gives_up_after_its_timeout_and_says_what_it_lost(tmp_path,
                                                                                  caplog):
    recorder = Recorder(tmp_path / "run.sqlite", max_delay_s=NEVER, backoff_initial_s=0.01)
    recorder._db = BrokenDb(recorder._db)
    for c in range(5):
        recorder.record(cycle_record(c, events=[event(c)] if c == 2 else ()))
    with caplog.at_level(logging.ERROR, logger="dropwatch.storage.recorder"):
        t0 = time.monotonic()
        assert recorder.close(timeout_s=0.3) is False
        took = time.monotonic() - t0
    assert 0.3 <= took < 3.0
    health = recorder.health()
    assert (health.lost_cycles, health.lost_rows, health.lost_events, health.pending_rows) == \
        (5, 16, 1, 0)
    lines = [r.getMessage() for r in caplog.records if "closed with" in r.getMessage()]
    assert len(lines) == 1 and "closed with 16 rows (5 cycles) not written " \
        "(OperationalError: database is locked)" in lines[0]
    assert recorder.close() is False  # idempotent
    assert recorder.flush() is False  # the rows left will never be committed


def test_ctrl_c_during_a_failing_close_ends_it_at_once(tmp_path, caplog):
    import os
    import signal

    recorder = Recorder(tmp_path / "run.sqlite", max_delay_s=NEVER, backoff_initial_s=0.01)
    recorder._db = BrokenDb(recorder._db)
    recorder.record(cycle_record(0))
    timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    t0 = time.monotonic()
    with caplog.at_level(logging.ERROR, logger="dropwatch.storage.recorder"):
        with pytest.raises(KeyboardInterrupt):
            recorder.close()  # no timeout: only Ctrl-C ends it
    assert time.monotonic() - t0 < 3.0
    assert recorder.lost_cycles == 1 and not recorder._thread.is_alive()
    assert any("closed with 3 rows (1 cycles) not written" in r.getMessage()
               for r in caplog.records)


def test_a_locked_record_fails_writes_within_a_second_and_recovers(tmp_path):
    path = tmp_path / "run.sqlite"
    recorder = Recorder(path, max_delay_s=0.01, backoff_initial_s=0.01, backoff_max_s=0.05)
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN EXCLUSIVE")  # another program holds the write lock
    try:
        recorder.record(cycle_record(0))
        wait_until(lambda: recorder.failing, "the writer failing on the lock", timeout_s=10)
        assert "locked" in recorder.health().error
        recorder.record(cycle_record(1))
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert recorder.flush(timeout_s=30, while_failing=True) is True
    assert counts(path) == (2, 4, 0) and not recorder.failing
    recorder.close()


def test_events_go_to_the_targets_without_waiting_for_the_record_to_commit(tmp_path):
    """Issue 14 case 5: the loop never waits on the record for an alarm. With a record that
    commits only when asked, every cycle's event is dispatched at once, before it is on disk;
    the end of the run commits it all."""
    from scripted_loop import make_monitor

    # Every first-delay droplet (x = 1 µm) is outside the box: each cycle raises an event.
    monitor, recorder, alarm = make_monitor(tmp_path, box={"x": (-0.5, 0.5)})
    recorder.close()
    path = tmp_path / "batched.sqlite"
    monitor.recorder = Recorder(path, max_delay_s=NEVER)  # commits only when asked to
    on_disk = []
    submit = monitor.dispatcher.submit

    def checking_submit(events):
        recorded = set(read(path, "SELECT kind, cycle, message FROM events"))
        on_disk.extend((e.kind.value, e.cycle, e.message) in recorded for e in events)
        return submit(events)

    monitor.dispatcher.submit = checking_submit
    monitor.run(4)
    monitor.dispatcher.close()
    monitor.flush()
    assert len(on_disk) >= 4 and not any(on_disk)  # dispatched before the record had them
    assert counts(path)[:2] == (4, 8)  # and nothing lost: committed by the end of the run
    kinds = read(path, "SELECT cycle FROM events WHERE kind = 'out_of_tolerance' ORDER BY rowid")
    assert kinds == [(c,) for c in range(4)]
    monitor.recorder.close()


def test_monitor_flush_commits_the_cycles_without_events(tmp_path):
    from scripted_loop import make_monitor

    monitor, recorder, alarm = make_monitor(tmp_path)
    recorder.close()
    path = tmp_path / "batched.sqlite"
    monitor.recorder = Recorder(path, max_delay_s=NEVER)
    monitor._record_and_dispatch(monitor.cycle(0))
    monitor._record_and_dispatch(monitor.cycle(1))
    assert counts(path) == (0, 0, 0)  # no events: nothing waited for the commit
    monitor.flush()
    assert counts(path) == (2, 4, 0)
    monitor.dispatcher.close()
    monitor.recorder.close()


def test_close_is_idempotent_and_a_closed_recorder_refuses_records(tmp_path):
    recorder = Recorder(tmp_path / "run.sqlite")
    recorder.record(cycle_record(0))
    recorder.close()
    recorder.close()
    assert recorder.flush() is True
    with pytest.raises(RecorderError, match="closed"):
        recorder.record(cycle_record(1))
    assert counts(tmp_path / "run.sqlite") == (1, 2, 0)


def test_a_writer_thread_that_dies_is_reported_not_waited_for_forever(tmp_path, caplog):
    class Bug(BaseException):
        pass

    recorder = Recorder(tmp_path / "run.sqlite", max_delay_s=NEVER)

    def crash(batch):
        raise Bug("a bug, not a disk")

    recorder._write = crash
    recorder.record(cycle_record(0))
    with caplog.at_level(logging.ERROR, logger="dropwatch.storage.recorder"):
        with pytest.raises(RecorderError, match="writer thread died with 3 rows not committed"):
            recorder.flush()
        # The loop is not stopped by it: the cycle is counted as lost, health() says why.
        assert recorder.record(cycle_record(1)) is False
        health = recorder.health()
        assert health.failing and "writer thread died" in health.error
        assert health.lost_cycles == 1
        recorder.close()
    assert recorder.lost_cycles == 2
    assert any("closed with 3 rows (1 cycles) not written" in r.getMessage()
               for r in caplog.records)


def test_records_of_several_recorders_on_one_file_are_kept_apart(tmp_path):
    # One process: its recorders share the file's owner lock (another process is kept out).
    path = tmp_path / "run.sqlite"
    first, second = Recorder(path), Recorder(path)
    for c in range(20):
        first.record(cycle_record(c))
        second.record(cycle_record(c))
    first.close()
    second.close()
    per_run = read(path, "SELECT run_id, count(*) FROM cycles GROUP BY run_id ORDER BY run_id")
    assert per_run == [(first.run_id, 20), (second.run_id, 20)]


def test_where_each_droplet_was_searched_is_recorded_and_old_records_gain_the_column(tmp_path):
    import dataclasses
    import sqlite3

    path = tmp_path / "old.sqlite"
    old = sqlite3.connect(path)  # a record from before tracking mode: no search column
    old.executescript(recorder_module.SCHEMA.replace(
        ", search TEXT, diameter_um REAL, volume_pl REAL, volume_se_pl REAL,\n    size_why TEXT, "
        "nozzle TEXT",
        ""))
    old.commit()
    old.close()
    rec = Recorder(path)
    record = cycle_record(0)
    d0, d1 = record.droplets
    rec.record(dataclasses.replace(record, droplets=(d0, dataclasses.replace(d1, search="window"))))
    rec.close()
    rows = sqlite3.connect(path).execute("SELECT search FROM droplets ORDER BY rowid").fetchall()
    assert rows == [("full",), ("window",)]


def test_a_large_batch_is_written_whole_in_order_many_rows_to_a_statement(tmp_path):
    # 777 cycles in one batch: 1554 droplet rows, in statements of 256, 16 and 2 rows
    path = tmp_path / "run.sqlite"
    recorder = Recorder(path, max_delay_s=NEVER)
    for c in range(777):
        recorder.record(cycle_record(c, events=[event(c)] if c % 100 == 7 else ()))
    recorder.close()
    assert counts(path) == (777, 1554, 8)
    assert read(path, "SELECT cycle, frame_index FROM droplets ORDER BY rowid") == \
        [(c, 2 * c + i) for c in range(777) for i in range(2)]
    assert read(path, "SELECT cycle FROM events ORDER BY rowid") == [(c,) for c in range(7, 777, 100)]


def test_a_record_from_before_size_gains_the_size_columns_and_takes_sized_droplets(tmp_path):
    import dataclasses

    path = tmp_path / "old.sqlite"
    columns = recorder_module.COLUMNS
    with sqlite3.connect(path) as old:  # the droplets and cycles tables as they were before size
        for table in ("droplets", "cycles"):
            kept = columns[table][:columns[table].index(
                next(iter(recorder_module.SIZE_COLUMNS[table])))]
            old.execute(f"CREATE TABLE {table} ({', '.join(kept)})")
    rec = Recorder(path)
    record = cycle_record(0)
    d0, d1 = record.droplets
    sized = (dataclasses.replace(d0, diameter_um=60.0, volume_pl=113.0, volume_se_pl=0.5),
             dataclasses.replace(d1, size_why="size: mirror silhouette edge (at the border)"))
    rec.record(dataclasses.replace(record, droplets=sized,
                                   timing_s={**record.timing_s, "size_s": 3e-5}))
    rec.close()
    assert read(path, "SELECT diameter_um, volume_pl, volume_se_pl, size_why FROM droplets "
                      "ORDER BY rowid") == [
        (60.0, 113.0, 0.5, None),
        (None, None, None, "size: mirror silhouette edge (at the border)")]
    assert read(path, "SELECT volume_pl, size_s FROM cycles") == [(113.0, 3e-5)]
    with sqlite3.connect(path) as db:
        for table in ("droplets", "cycles"):
            assert [r[1] for r in db.execute(f"PRAGMA table_info({table})")] == columns[table]

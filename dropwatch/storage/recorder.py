"""Every measurement of a run, appended to SQLite in batches by a writer thread of its own.

``record`` only turns a cycle into row tuples and queues them; the writer thread takes everything
queued, inserts it in one transaction and commits, then waits for more: at most ``max_delay_s``
after the oldest queued cycle, at once when someone is waiting (``flush``, ``close``, a full
queue). Under load, batches form by themselves from whatever queued while the last one was being
written. Rows are committed in the order they were queued, and each cycle (its droplets, its
cycle row, its events) lands in one transaction, so the record never holds half a cycle.

Durability. WAL journal, ``synchronous=NORMAL``: a committed batch survives a crash of dropwatch
(not necessarily a power cut: commits are not synced one by one). ``flush`` and ``close`` return
only once everything queued before them is committed, so a clean stop (the end of the run,
Ctrl-C) loses nothing. A ``kill -9`` loses only what was not committed yet: the batch being
gathered or written, at most about ``max_delay_s`` of cycles (0.2 s by default; while a disk
failure lasts, all that is queued), never part of a cycle, never a cycle before a committed one. Whoever needs a cycle on disk before acting on it
(the loop, before it hands a cycle's events to the alarm targets) calls ``flush``, or ``write``,
which is ``record`` then ``flush``.

Failures. If a write fails (disk full, database locked, an I/O error), the transaction is rolled
back and the rows stay queued, in order, nothing dropped; the error is logged once per failure
(not once per retry), and the writer retries with exponential backoff until it succeeds, then
logs the recovery. Meanwhile ``record`` goes on queueing without blocking, up to
``max_pending_rows`` rows waiting; beyond that bound it blocks the caller until the writer has
caught up (back-pressure). The choice: a monitor that stalls while its record cannot be written
is visible and loses nothing, one that drops measurements silently is neither; and the bound
keeps memory bounded (200 000 rows: about 27 s of 2 500 two-droplet cycles a second, 75 MB).

One file may hold several runs (``run_id``).
"""

from __future__ import annotations

import atexit
import json
import logging
import math
import sqlite3
import threading
import time
from pathlib import Path

from dropwatch.types import CycleRecord, Droplet

log = logging.getLogger(__name__)

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY, started_s REAL, config TEXT, rig_name TEXT, calibration TEXT
);
CREATE TABLE IF NOT EXISTS droplets (
    run_id INTEGER, cycle INTEGER, frame_index INTEGER, t_s REAL, delay_us REAL, status TEXT,
    x_um REAL, y_um REAL, z_um REAL, residual_px REAL,
    status_real TEXT, u_real_px REAL, v_real_px REAL, diameter_real_px REAL,
    status_mirror TEXT, u_mirror_px REAL, v_mirror_px REAL, diameter_mirror_px REAL,
    satellites INTEGER, search TEXT
);
CREATE TABLE IF NOT EXISTS cycles (
    run_id INTEGER, cycle INTEGER, t_s REAL, vx_m_s REAL, vy_m_s REAL, vz_m_s REAL,
    speed_m_s REAL, capture_s REAL, detect_s REAL, locate_s REAL, total_s REAL, events INTEGER,
    nozzle TEXT, landing_x_um REAL, landing_y_um REAL, landing_sigma_x_um REAL,
    landing_sigma_y_um REAL, landing_error_x_um REAL, landing_error_y_um REAL, flight_us REAL,
    angle_x_deg REAL, angle_y_deg REAL, angle_deg REAL, offset_x_um REAL, offset_y_um REAL,
    drive_offset_V REAL, settling INTEGER
);
CREATE TABLE IF NOT EXISTS events (
    run_id INTEGER, cycle INTEGER, t_s REAL, kind TEXT, message TEXT, details TEXT
);
"""

# Columns added since the first record format, with their type: an older file gets them on open.
PROCESS_COLUMNS = ("nozzle", "landing_x_um", "landing_y_um", "landing_sigma_x_um",
                   "landing_sigma_y_um", "landing_error_x_um", "landing_error_y_um", "flight_us",
                   "angle_x_deg", "angle_y_deg", "angle_deg", "offset_x_um", "offset_y_um",
                   "drive_offset_V", "settling")
ADDED_COLUMNS = {"droplets": {"search": "TEXT"},
                 "cycles": {c: {"nozzle": "TEXT", "settling": "INTEGER"}.get(c, "REAL")
                            for c in PROCESS_COLUMNS}}
WIDTH = {"droplets": 20, "cycles": 12 + len(PROCESS_COLUMNS), "events": 6}
# Rows per INSERT statement: 256, and the rest in halving chunks (128, 64, … 1), so a batch of
# any size takes few statements, each of them one of nine SQLite has prepared already. 256 rows
# stay far within SQLite's bound-variable limit (32,766; 999 before 3.32) at any table width.
CHUNKS = tuple(256 >> k for k in range(9))


class _Inserter:
    """Inserts rows into one table, many to a statement.

    Not ``executemany``: that steps SQLite once per row and releases the GIL around each step,
    and a thread that gives the GIL up that often waits up to the switch interval (5 ms) each
    time to get it back while the loop's thread computes. Measured here: 2,200 rows/s against a
    busy thread one row per statement, 67,000 rows/s 256 to a statement."""

    def __init__(self, table: str) -> None:
        row = f"({','.join('?' * WIDTH[table])})"
        self.sql = {n: f"INSERT INTO {table} VALUES {','.join([row] * n)}" for n in CHUNKS}

    def __call__(self, db: sqlite3.Connection, rows: list) -> None:
        k = 0
        for n in CHUNKS:
            while len(rows) - k >= n:
                db.execute(self.sql[n], [v for row in rows[k:k + n] for v in row])
                k += n


INSERT = {table: _Inserter(table) for table in WIDTH}

_NO_VIEW = (None, None, None, None)
_NO_VELOCITY = (None, None, None, None)
_NO_PROCESS = (None,) * len(PROCESS_COLUMNS)


# Row building runs on the loop's thread for every droplet, so it is kept to plain attribute
# reads into tuples. NaN floats are bound as they are: SQLite stores a bound NaN as NULL, which
# is what the record has always held for "not measured".
def _droplet_row(run_id: int, d: Droplet) -> tuple:
    real = mirror = _NO_VIEW
    satellites = 0
    for v in d.views:
        if v.view == "real":
            real = (v.status.value, v.u_px, v.v_px, v.diameter_px)
        elif v.view == "mirror":
            mirror = (v.status.value, v.u_px, v.v_px, v.diameter_px)
        if v.satellites > satellites:
            satellites = v.satellites
    return (run_id, d.cycle, d.frame_index, d.t_s, d.delay_us, d.status.value, d.x_um, d.y_um,
            d.z_um, d.residual_px, *real, *mirror, satellites, d.search)


def _cycle_row(run_id: int, record: CycleRecord) -> tuple:
    v = record.velocity
    if v is None:
        velocity = _NO_VELOCITY
    else:  # Velocity.speed_m_s's own formula, without its numpy call
        velocity = (v.vx_m_s, v.vy_m_s, v.vz_m_s,
                    math.sqrt(v.vx_m_s**2 + v.vy_m_s**2 + v.vz_m_s**2))
    t = record.timing_s
    p = record.process
    process = _NO_PROCESS if p is None else (
        p.nozzle, p.landing_x_um, p.landing_y_um, p.landing_sigma_x_um, p.landing_sigma_y_um,
        p.error_x_um, p.error_y_um, p.flight_us, p.angle_x_deg, p.angle_y_deg, p.angle_deg,
        p.offset_x_um, p.offset_y_um, p.drive_offset_V, int(p.settling))
    return (run_id, record.cycle, record.t_s, *velocity, t.get("capture_s"), t.get("detect_s"),
            t.get("locate_s"), t.get("total_s"), len(record.events), *process)


def _event_rows(run_id: int, events) -> list[tuple]:
    return [(run_id, e.cycle, e.t_s, e.kind.value, e.message,
             json.dumps(dict(e.details), default=str)) for e in events]


class RecorderError(RuntimeError):
    """The recorder is closed, or its writer thread is gone."""


class Recorder:
    """The run's SQLite record: ``record`` on the caller's thread, the writing on a thread of
    its own.

    ``max_delay_s``: how long a queued cycle may wait for its commit when nobody waits on it
    (about what a ``kill -9`` can lose). ``max_pending_rows``: how many rows may wait
    uncommitted (while the disk is failing) before ``record`` blocks its caller.
    ``backoff_initial_s`` … ``backoff_max_s``: the wait between retries of a failed write,
    doubling each time.
    """

    def __init__(self, path: str | Path, *, config_source: str = "", rig_name: str = "",
                 calibration: str = "", max_delay_s: float = 0.2,
                 max_pending_rows: int = 200_000, backoff_initial_s: float = 0.05,
                 backoff_max_s: float = 5.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.max_delay_s = max_delay_s
        self.max_pending_rows = max_pending_rows
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        # Opened here, so a record that cannot be opened fails the caller at once; from here on
        # the connection is the writer thread's alone. Autocommit mode: the writer says BEGIN
        # and COMMIT itself, one transaction per batch.
        self._db = sqlite3.connect(self.path, timeout=10, isolation_level=None,
                                   check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")  # durable across a process crash
        self._db.executescript(SCHEMA)
        for table, columns in ADDED_COLUMNS.items():
            have = {row[1] for row in self._db.execute(f"PRAGMA table_info({table})")}
            for name, kind in columns.items():
                if name not in have:  # a record written by an older dropwatch: extend it
                    self._db.execute(f"ALTER TABLE {table} ADD COLUMN {name} {kind}")
        cur = self._db.execute(
            "INSERT INTO runs (started_s, config, rig_name, calibration) VALUES (?, ?, ?, ?)",
            (time.time(), config_source, rig_name, calibration))
        self.run_id = int(cur.lastrowid)

        self._cond = threading.Condition(threading.Lock())
        # Queued, not taken by the writer yet: (droplet rows, cycle row or None, event rows).
        self._pending: list[tuple[list, tuple | None, list]] = []
        self._pending_rows = 0  # rows queued or being written, not committed yet
        self._oldest_s = 0.0  # when the oldest item of _pending was queued (monotonic)
        self._queued = 0  # items ever queued (an item's number is its place in the order)
        self._committed = 0  # items committed: always the first _committed of the order
        self._wanted = 0  # flush() waits for the items up to this number
        self._blocked = 0  # callers of record() held back by max_pending_rows
        self._warned_full = False
        self._stopping = False
        self._closed = False
        self._dead: BaseException | None = None
        self.failures = 0  # failed write attempts (each retried)
        self.last_error: str | None = None  # the failure going on, None while writes succeed
        self._thread = threading.Thread(target=self._run, name=f"recorder-{self.path.name}",
                                        daemon=True)
        self._thread.start()
        atexit.register(self.close)  # a recorder nobody closed still drains at interpreter exit

    # -- the caller's side ----------------------------------------------------------------------

    def record(self, record: CycleRecord) -> None:
        """Queue one cycle (droplets, velocity, timings, events) for the writer. Returns at once,
        unless ``max_pending_rows`` rows are already waiting: then it waits for the writer."""
        run_id = self.run_id
        droplets = [_droplet_row(run_id, d) for d in record.droplets]
        events = _event_rows(run_id, record.events) if record.events else []
        self._put((droplets, _cycle_row(run_id, record), events),
                  len(droplets) + 1 + len(events))

    def write(self, record: CycleRecord) -> None:
        """Append one cycle and return once it, and everything queued before it, is committed."""
        self.record(record)
        self.flush()

    def write_events(self, events) -> None:
        """Append events that belong to no cycle (raised by delivery after the last one); returns
        once they are committed."""
        rows = _event_rows(self.run_id, events)
        if rows:
            self._put(([], None, rows), len(rows))
        self.flush()

    def _put(self, item, n_rows: int) -> None:
        with self._cond:
            if self._closed or self._dead is not None:
                self._check_usable()
            if self._pending_rows and self._pending_rows + n_rows > self.max_pending_rows:
                self._hold_back(n_rows)
            if not self._pending:  # the first of a batch: start the writer's max_delay_s clock
                self._oldest_s = time.monotonic()
                self._cond.notify_all()
            self._pending.append(item)
            self._pending_rows += n_rows
            self._queued += 1

    def _hold_back(self, n_rows: int) -> None:
        """Back-pressure: wait (with the lock held by the caller) until the rows fit."""
        if not self._warned_full:
            self._warned_full = True
            log.warning("%s: %d rows wait to be written (max_pending_rows %d): the loop waits "
                        "for the writer%s", self.path, self._pending_rows, self.max_pending_rows,
                        f" ({self.last_error})" if self.last_error else "")
        self._blocked += 1
        self._cond.notify_all()  # the writer need not wait for max_delay_s
        try:
            while (self._pending_rows and self._pending_rows + n_rows > self.max_pending_rows
                   and not self._closed and self._dead is None):
                self._cond.wait()
        finally:
            self._blocked -= 1
        self._check_usable()

    def _check_usable(self) -> None:
        if self._closed:
            raise RecorderError(f"{self.path}: the recorder is closed")
        if self._dead is not None:
            raise RecorderError(f"{self.path}: the recorder's writer thread died with "
                                f"{self._pending_rows} rows not committed: {self._dead!r}")

    @property
    def pending_rows(self) -> int:
        """Rows queued or being written, not committed yet."""
        return self._pending_rows

    def flush(self, timeout_s: float | None = None) -> bool:
        """Wait until everything queued so far is committed (None: however long that takes, a
        failing disk included); False if ``timeout_s`` passed first."""
        with self._cond:
            target = self._queued
            if self._committed >= target:
                return True
            if self._dead is not None:
                self._check_usable()
            self._wanted = max(self._wanted, target)
            self._cond.notify_all()
            self._cond.wait_for(lambda: self._committed >= target or self._dead is not None,
                                timeout_s)
            if self._committed < target and self._dead is not None:
                self._check_usable()
            return self._committed >= target

    def close(self, timeout_s: float | None = None) -> None:
        """Commit everything queued, stop the writer and close the file. With ``timeout_s``,
        stop waiting after that long: what is left is logged as lost. Idempotent."""
        with self._cond:
            if self._closed:
                return
        atexit.unregister(self.close)
        done = False
        try:
            done = self._dead is None and self.flush(timeout_s)
        finally:
            with self._cond:
                self._closed = self._stopping = True
                left = self._pending_rows
                self._cond.notify_all()
            if not done:
                log.error("%s: closed with %d rows not committed (%s)", self.path, left,
                          self.last_error or self._dead or "interrupted")
            self._thread.join(timeout=None if done else max(1.0, 2 * self.backoff_max_s))
            if not self._thread.is_alive():
                self._db.close()

    # -- the writer thread ----------------------------------------------------------------------

    def _run(self) -> None:
        batch: list = []  # taken from the queue, not committed yet (kept across failed tries)
        backoff = self.backoff_initial_s
        try:
            while True:
                with self._cond:
                    while not (batch or self._stopping or self._write_now()):
                        self._cond.wait(self._oldest_s + self.max_delay_s - time.monotonic()
                                        if self._pending else None)
                    if not (batch or self._pending):  # stopping, and everything is committed
                        return
                    batch += self._pending  # everything waiting: under load, batches grow
                    self._pending = []
                try:
                    n_rows = self._write(batch)
                except Exception as exc:  # disk full, database locked, I/O error: retry
                    self._failed(exc)
                    if self._closed:  # close() gave up waiting; it has logged what is left
                        return
                    time.sleep(backoff)
                    backoff = min(backoff * 2, self.backoff_max_s)
                    continue
                if self.last_error is not None:
                    log.warning("%s: writing again after %d failed attempts; %d rows committed",
                                self.path, self.failures, n_rows)
                    self.last_error = None
                backoff = self.backoff_initial_s
                with self._cond:
                    self._committed += len(batch)
                    self._pending_rows -= n_rows
                    self._warned_full = False
                    self._cond.notify_all()
                batch = []
        except BaseException as exc:  # not a write failure but a bug: record() and flush() say so
            log.exception("%s: the recorder's writer thread died", self.path)
            with self._cond:
                self._dead = exc
                self._cond.notify_all()

    def _write_now(self) -> bool:
        """Whether the queue is due: its oldest item waited max_delay_s, or someone waits."""
        return bool(self._pending) and (
            self._blocked > 0 or self._wanted > self._committed
            or time.monotonic() >= self._oldest_s + self.max_delay_s)

    def _write(self, batch: list) -> int:
        """Insert ``batch`` in one transaction and commit it; returns the number of rows."""
        droplets: list = []
        cycles: list = []
        events: list = []
        for d, c, e in batch:
            droplets += d
            if c is not None:
                cycles.append(c)
            events += e
        db = self._db
        try:
            db.execute("BEGIN")
            INSERT["droplets"](db, droplets)
            INSERT["cycles"](db, cycles)
            if events:
                INSERT["events"](db, events)
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                try:
                    db.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
            raise
        return len(droplets) + len(cycles) + len(events)

    def _failed(self, exc: Exception) -> None:
        self.failures += 1
        error = f"{type(exc).__name__}: {exc}"
        if self.last_error is None:  # logged once per failure, not once per retry
            log.error("%s: cannot write the record (%s); %d rows kept, retrying with backoff",
                      self.path, error, self._pending_rows)
        self.last_error = error

"""The alarm outbox: every event waiting for a target, in SQLite, kept across restarts.

Events go in as the loop raises them, one row per target; a target's delivery thread reads its
oldest, deletes it once the target accepted it, or moves it to the ``parked`` table with the
reason when the target refused it for good. A row this version cannot read (not JSON, an event
kind it does not know: what a downgrade leaves) comes out as such, to be parked, never as an
exception that would end delivery. The same file holds the correction ledger
(:mod:`.correction_ledger`), so a correction's outcome and its row's removal are one
transaction. The delivery threads themselves are :mod:`dropwatch.monitor.alarm_delivery`.

Waits on a lock are short and bounded: ``busy_timeout_s`` (the loop's thread uses a small one,
so an outbox locked by another program costs it milliseconds, not 30 s).
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from dropwatch.storage.faults import StorageError
from dropwatch.types import Event, EventKind

OPEN_TIMEOUT_S = 10.0  # how long a lock held by another program is waited out at open

SCHEMA = """
CREATE TABLE IF NOT EXISTS outbox (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, target TEXT NOT NULL, event TEXT NOT NULL,
    queued_s REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS outbox_target ON outbox (target, seq);
CREATE TABLE IF NOT EXISTS parked (
    seq INTEGER, target TEXT, event TEXT, queued_s REAL, parked_s REAL, reason TEXT
);
"""


@dataclass(frozen=True)
class Row:
    """One outbox row: the event, or None and why it cannot be read."""

    seq: int
    event: Event | None
    queued_s: float
    error: str | None = None


def _parse(raw: str) -> tuple[Event | None, str | None]:
    try:
        return Event.from_dict(json.loads(raw)), None
    except ValueError as exc:  # JSON, or an EventKind this version does not know
        return None, f"unreadable row: {type(exc).__name__}: {exc}"
    except (KeyError, TypeError, AttributeError) as exc:
        return None, f"unreadable row: missing or wrong field {exc}"


class Outbox:
    """The persistent queue. One connection per thread, as sqlite3 wants."""

    def __init__(self, path: str | Path, busy_timeout_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.busy_timeout_s = busy_timeout_s
        self._local = threading.local()
        self._open(OPEN_TIMEOUT_S)

    def _open(self, timeout_s: float) -> None:
        """Create the tables; a lock held by another program is waited out for ``timeout_s``,
        anything else (not a database, an I/O error, a full disk) is one line at once."""
        if self.path.is_dir():
            raise StorageError(f"outbox {self.path}: is a folder, not a file")
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._db().executescript(SCHEMA)
                return
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) or time.monotonic() >= deadline:
                    self.close()
                    raise StorageError(f"outbox {self.path}: cannot be opened: "
                                       f"{type(exc).__name__}: {exc}") from None
                time.sleep(0.2)
            except sqlite3.DatabaseError as exc:  # not a database: one line, at once
                self.close()
                raise StorageError(f"outbox {self.path}: cannot be opened: {exc}") from None

    def _db(self) -> sqlite3.Connection:
        db = getattr(self._local, "db", None)
        if db is None:
            timeout = getattr(self._local, "timeout_s", self.busy_timeout_s)
            db = sqlite3.connect(self.path, timeout=timeout)
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=NORMAL")  # survives a crash of dropwatch
            self._local.db = db
        return db

    def set_thread_timeout(self, busy_timeout_s: float, checkpoints: bool = True) -> None:
        """The lock wait of this thread's connection (the loop's: short), and whether its
        commits may checkpoint the write-ahead log (a checkpoint syncs the file: tens of ms,
        which the loop's thread must not spend; the delivery threads do it)."""
        self._local.timeout_s = busy_timeout_s
        db = self._db()
        db.execute(f"PRAGMA busy_timeout = {int(busy_timeout_s * 1000)}")
        db.execute(f"PRAGMA wal_autocheckpoint = {1000 if checkpoints else 0}")

    def checkpoint(self) -> None:
        """Fold the write-ahead log back into the file, without waiting for readers."""
        try:
            self._db().execute("PRAGMA wal_checkpoint(PASSIVE)")
        except (sqlite3.Error, OSError):
            pass  # busy or failing: the next idle moment tries again

    @contextlib.contextmanager
    def transaction(self):
        """This thread's connection inside one transaction (committed on success)."""
        with self._db() as db:
            yield db

    def append(self, target: str, event: Event) -> None:
        with self._db() as db:
            db.execute("INSERT INTO outbox (target, event, queued_s) VALUES (?, ?, ?)",
                       (target, json.dumps(event.to_dict(), default=str), time.time()))

    def append_many(self, targets: list[str], event: Event) -> list[int]:
        """One event for several targets in one transaction; their row numbers, in order."""
        text = json.dumps(event.to_dict(), default=str)
        now = time.time()
        with self._db() as db:
            return [db.execute("INSERT INTO outbox (target, event, queued_s) VALUES (?, ?, ?)",
                               (target, text, now)).lastrowid for target in targets]

    def last_seq(self, target: str) -> int:
        """The newest row waiting for ``target`` (0: none)."""
        row = self._db().execute("SELECT max(seq) FROM outbox WHERE target = ?",
                                 (target,)).fetchone()
        return int(row[0] or 0)

    def pending(self, target: str, kind: EventKind | None = None) -> int:
        """Rows waiting for ``target`` (of ``kind`` only, if given)."""
        if kind is None:
            return self._db().execute("SELECT count(*) FROM outbox WHERE target = ?",
                                      (target,)).fetchone()[0]
        like = f'%"kind": "{kind.value}"%'
        return self._db().execute("SELECT count(*) FROM outbox WHERE target = ? AND event "
                                  "LIKE ?", (target, like)).fetchone()[0]

    def oldest(self, target: str, after_seq: int = 0) -> Row | None:
        """The next row for ``target`` after row ``after_seq``, or None."""
        row = self._db().execute("SELECT seq, event, queued_s FROM outbox WHERE target = ? "
                                 "AND seq > ? ORDER BY seq LIMIT 1",
                                 (target, after_seq)).fetchone()
        if row is None:
            return None
        event, error = _parse(row[1])
        return Row(row[0], event, float(row[2]), error)

    def park(self, seq: int, reason: str, db: sqlite3.Connection | None = None) -> None:
        """Move row ``seq`` to ``parked`` (inside ``db``'s transaction when given)."""
        with contextlib.nullcontext(db) if db is not None else self._db() as conn:
            conn.execute("INSERT INTO parked SELECT seq, target, event, queued_s, ?, ? FROM "
                         "outbox WHERE seq = ?", (time.time(), reason, seq))
            conn.execute("DELETE FROM outbox WHERE seq = ?", (seq,))

    def parked(self, target: str) -> list[tuple[Event | None, str]]:
        rows = self._db().execute("SELECT event, reason FROM parked WHERE target = ? ORDER BY "
                                  "seq", (target,)).fetchall()
        return [(_parse(e)[0], reason) for e, reason in rows]

    def remove(self, seq: int, db: sqlite3.Connection | None = None) -> None:
        with contextlib.nullcontext(db) if db is not None else self._db() as conn:
            conn.execute("DELETE FROM outbox WHERE seq = ?", (seq,))

    def close(self) -> None:
        db = getattr(self._local, "db", None)
        if db is not None:
            db.close()
            self._local.db = None

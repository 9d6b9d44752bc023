"""The alarm outbox: every event waiting for a target, in SQLite, kept across restarts.

Events go in as the loop raises them, one row per target; a target's delivery thread reads its
oldest, deletes it once the target accepted it, or moves it to the ``parked`` table with the
reason when the target refused it for good. The delivery threads themselves are
:mod:`dropwatch.monitor.alarm_delivery`.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path

from dropwatch.types import Event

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


class Outbox:
    """The persistent queue. One connection per thread, as sqlite3 wants."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        self._db().executescript(SCHEMA)

    def _db(self) -> sqlite3.Connection:
        db = getattr(self._local, "db", None)
        if db is None:
            db = sqlite3.connect(self.path, timeout=30)
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=NORMAL")  # survives a crash of dropwatch
            self._local.db = db
        return db

    def append(self, target: str, event: Event) -> None:
        with self._db() as db:
            db.execute("INSERT INTO outbox (target, event, queued_s) VALUES (?, ?, ?)",
                       (target, json.dumps(event.to_dict(), default=str), time.time()))

    def pending(self, target: str) -> int:
        return self._db().execute("SELECT count(*) FROM outbox WHERE target = ?",
                                  (target,)).fetchone()[0]

    def oldest(self, target: str) -> tuple[int, Event, float] | None:
        """The next event for ``target``: (seq, event, wall-clock time it was queued)."""
        row = self._db().execute("SELECT seq, event, queued_s FROM outbox WHERE target = ? "
                                 "ORDER BY seq LIMIT 1", (target,)).fetchone()
        return (row[0], Event.from_dict(json.loads(row[1])), row[2]) if row else None

    def park(self, seq: int, reason: str) -> None:
        with self._db() as db:
            db.execute("INSERT INTO parked SELECT seq, target, event, queued_s, ?, ? FROM outbox "
                       "WHERE seq = ?", (time.time(), reason, seq))
            db.execute("DELETE FROM outbox WHERE seq = ?", (seq,))

    def parked(self, target: str) -> list[tuple[Event, str]]:
        rows = self._db().execute("SELECT event, reason FROM parked WHERE target = ? ORDER BY "
                                  "seq", (target,)).fetchall()
        return [(Event.from_dict(json.loads(e)), reason) for e, reason in rows]

    def remove(self, seq: int) -> None:
        with self._db() as db:
            db.execute("DELETE FROM outbox WHERE seq = ?", (seq,))

    def close(self) -> None:
        db = getattr(self._local, "db", None)
        if db is not None:
            db.close()
            self._local.db = None

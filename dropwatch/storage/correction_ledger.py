"""The correction ledger: per correction target, what the printer holds because of dropwatch.

One row per target in the outbox file: the base (the printer's offset when the ledger began,
stage axes, µm), the total of every confirmed step (µm; the drive change, V), the number of the
last confirmed correction, and the correction in doubt, if any: written before it is sent,
cleared when the target confirmed or refused it. Confirming a correction and removing its
outbox row are one transaction, so a crash at any point leaves either both or neither; on
restart a correction in doubt is resolved before anything else is sent
(:mod:`dropwatch.monitor.correction_delivery`).
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass, replace

from dropwatch.storage.outbox import Outbox
from dropwatch.types import CorrectionCommand

SCHEMA = """
CREATE TABLE IF NOT EXISTS corrections (
    target TEXT PRIMARY KEY, nozzle TEXT, base_x_um REAL, base_y_um REAL, base_z_um REAL,
    total_x_um REAL, total_y_um REAL, total_z_um REAL, drive_V REAL, last_seq INTEGER,
    doubt TEXT, doubt_row INTEGER, updated_s REAL
);
"""


@dataclass(frozen=True)
class LedgerState:
    """A target's corrections as confirmed: ``total_um`` about ``base_um`` (stage axes),
    ``drive_V`` since the ledger began, ``last_seq``, and the command in doubt (with its outbox
    row) if one was sent but neither confirmed nor refused."""

    base_um: tuple[float, float, float]
    total_um: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drive_V: float = 0.0
    last_seq: int = 0
    nozzle: str = ""
    doubt: CorrectionCommand | None = None
    doubt_row: int | None = None

    @property
    def offset_um(self) -> tuple[float, float, float]:
        """The absolute offset the printer should hold: base plus total."""
        return tuple(b + t for b, t in zip(self.base_um, self.total_um))


class CorrectionLedger:
    def __init__(self, outbox: Outbox) -> None:
        self.outbox = outbox
        with outbox.transaction() as db:
            db.executescript(SCHEMA)

    def load(self, target: str) -> LedgerState | None:
        with self.outbox.transaction() as db:
            r = db.execute("SELECT base_x_um, base_y_um, base_z_um, total_x_um, total_y_um, "
                           "total_z_um, drive_V, last_seq, nozzle, doubt, doubt_row FROM "
                           "corrections WHERE target = ?", (target,)).fetchone()
        if r is None:
            return None
        doubt = CorrectionCommand.from_dict(json.loads(r[9])) if r[9] else None
        return LedgerState(tuple(r[0:3]), tuple(r[3:6]), r[6], r[7], r[8] or "", doubt, r[10])

    def save(self, target: str, state: LedgerState,
             db: sqlite3.Connection | None = None) -> None:
        """Write ``state`` (inside ``db``'s transaction when given)."""
        doubt = json.dumps(state.doubt.to_dict()) if state.doubt is not None else None
        values = (target, state.nozzle, *state.base_um, *state.total_um, state.drive_V,
                  state.last_seq, doubt, state.doubt_row, time.time())
        sql = ("INSERT OR REPLACE INTO corrections VALUES "
               "(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)")
        if db is not None:
            db.execute(sql, values)
            return
        with self.outbox.transaction() as conn:
            conn.execute(sql, values)

    def begin(self, target: str, state: LedgerState, command: CorrectionCommand,
              row: int) -> LedgerState:
        """Mark ``command`` (outbox row ``row``) as in doubt, before it is sent."""
        new = replace(state, doubt=command, doubt_row=row)
        self.save(target, new)
        return new

    def confirm(self, target: str, state: LedgerState, command: CorrectionCommand,
                row: int | None, before_commit=None) -> LedgerState:
        """The target applied ``command``: totals, number, and the row removed, at once."""
        new = replace(state, total_um=tuple(o - b for o, b in zip(command.offset_um,
                                                                   state.base_um)),
                      drive_V=command.drive_offset_V, last_seq=command.seq, doubt=None,
                      doubt_row=None)
        with self.outbox.transaction() as db:
            self.save(target, new, db)
            if row is not None:
                self.outbox.remove(row, db)
            if before_commit is not None:
                before_commit()
        return new

    def settle(self, target: str, state: LedgerState, row: int | None, reason: str,
               total_um=None, drive_V=None) -> LedgerState:
        """The command in doubt is over without being applied as planned (refused, or
        superseded by a reading of the printer): clear it, park its row with ``reason``, and
        take the totals given (None: unchanged)."""
        new = replace(state, doubt=None, doubt_row=None,
                      total_um=state.total_um if total_um is None else tuple(total_um),
                      drive_V=state.drive_V if drive_V is None else drive_V)
        if state.doubt is not None:
            new = replace(new, last_seq=max(state.last_seq, state.doubt.seq))
        with self.outbox.transaction() as db:
            self.save(target, new, db)
            if row is not None:
                self.outbox.park(row, reason, db)
        return new

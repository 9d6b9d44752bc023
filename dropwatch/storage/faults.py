"""What the storage writers (the record, the outbox) say when the disk fails them.

What belongs here: :class:`StorageError`, a file that cannot be used at all, raised when it is
opened, before any work is done (one line naming the file and what is wrong), and
:class:`StorageHealth`, a writer's state while it runs, cheap enough for the loop to read every
cycle. Nothing that opens or writes a file.
"""

from __future__ import annotations

from dataclasses import dataclass


class StorageError(RuntimeError):
    """A record or outbox that cannot be used: the message is one line naming the file."""


@dataclass(frozen=True, slots=True)
class StorageHealth:
    """A snapshot of one writer, read without a lock (each field is read atomically, the set
    of them is not: close enough for a status line or an event).

    ``failing``: the last write attempt failed and none has succeeded since (``error`` says
    why). ``pending_rows``: rows waiting for the disk. ``lost_cycles``, ``lost_rows``,
    ``lost_events``: what will never reach the file (dropped while the queue was full, or left
    when a bounded close gave up), over the writer's life. ``failures``: failed attempts.

    A change of ``failing`` or of ``lost_cycles`` is news; ``pending_rows`` moves every cycle.
    """

    path: str
    failing: bool
    error: str | None
    pending_rows: int
    lost_cycles: int
    lost_rows: int
    lost_events: int
    failures: int

    @property
    def lost(self) -> bool:
        return self.lost_rows > 0

    def describe(self) -> str:
        """One line: what is wrong now and what was lost ('' when all is well)."""
        parts = []
        if self.failing:
            parts.append(f"cannot be written ({self.error}); {self.pending_rows} rows waiting")
        if self.lost_rows:
            parts.append(f"{self.lost_cycles} cycles ({self.lost_rows} rows, "
                         f"{self.lost_events} events) not written")
        return "; ".join(parts)

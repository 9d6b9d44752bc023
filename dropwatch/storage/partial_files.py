"""Output files that are complete or say they are not.

A file written bit by bit (a ``measure`` CSV, a report's files, a recorded dataset) is written
under another name in the same folder and renamed to its own only once complete: ``os.replace``
in one folder is atomic, so the name a user asked for never holds half a result, and a file
that was there before stays whole until the new one replaces it. When the work stops first
(Ctrl-C, SIGTERM, a dead worker, a crash), what was done is either dropped (a temporary name,
removed) or, where it is worth keeping, left under the name plus :data:`PARTIAL` (``m.csv`` →
``m.csv.partial``), which says what it is.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import IO, Iterator

PARTIAL = ".partial"


def partial_path(path: str | Path) -> Path:
    """Where the unfinished ``path`` is written, and left if the work stops first."""
    path = Path(path)
    return path.with_name(path.name + PARTIAL)


def _temporary_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


@contextlib.contextmanager
def renamed_when_complete(path: str | Path, mode: str = "w", *, keep_partial: bool = False,
                          **open_args) -> Iterator[IO]:
    """An open file that becomes ``path`` when the block ends without an exception.

    ``keep_partial``: written as :func:`partial_path`, and left there when the block raises,
    with a note on the exception naming it (``dropwatch: interrupted …; m.csv.partial holds
    what was done``); otherwise written under a hidden temporary name, removed on a raise."""
    path = Path(path)
    work = partial_path(path) if keep_partial else _temporary_path(path)
    fh = open(work, mode, **open_args)
    try:
        yield fh
        fh.flush()
        os.fsync(fh.fileno())  # the data reaches the disk before the name does
    except BaseException as exc:
        fh.close()
        if keep_partial:
            exc.add_note(f"{work} holds what was done; {path} was not written")
        else:
            with contextlib.suppress(OSError):
                work.unlink()
        raise
    fh.close()
    os.replace(work, path)


def write_bytes_whole(path: str | Path, data: bytes) -> None:
    """``path.write_bytes(data)``, renamed into place once written."""
    with renamed_when_complete(path, "wb") as fh:
        fh.write(data)


def write_text_whole(path: str | Path, text: str) -> None:
    """``path.write_text(text)`` (UTF-8), renamed into place once written."""
    with renamed_when_complete(path, "w", encoding="utf-8") as fh:
        fh.write(text)

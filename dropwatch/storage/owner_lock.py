"""One writer per file: the owner lock a dropwatch holds on its record and outbox while it runs.

What belongs here: :class:`OwnerLock`, an exclusive, non-blocking ``flock`` on ``<file>.lock``
next to the file, and :func:`claim`, which first checks that the path can hold a writer's file
at all (not a folder; its folder exists or can be made, and can be written) and then takes the
lock. Both raise :class:`~dropwatch.storage.faults.StorageError` with one line.

Why ``flock`` on a file of its own. The lock dies with the process that holds it (a ``kill -9``
included: the kernel closes its descriptors), so no stale lock is ever left to clear by hand.
Not on the SQLite file itself: SQLite takes POSIX ``fcntl`` locks on it, and a process that
closes any descriptor of that file drops all of them. The lock file is never removed (removing
it would let a second owner lock a new file while the first still holds the old one); it holds
the owner's pid and start time for the message a second dropwatch gets.

Readers (``run --report``, anyone with ``sqlite3``) do not take it: they read the database as
SQLite lets them, beside the writer. Within one process, the holders of one path share its lock
(the CLI claims the outbox before the outbox opens it): the lock keeps out other processes.
"""

from __future__ import annotations

import fcntl
import os
import threading
import time
from pathlib import Path

from dropwatch.storage.faults import StorageError
from dropwatch.storage.paths import check_file_output

_held: dict[str, list] = {}  # realpath of a lock file -> [descriptor, holders] in this process
_mutex = threading.Lock()


class OwnerLock:
    """``OwnerLock(path, what).acquire()`` … ``.release()``, or ``with OwnerLock(path):``.
    ``what`` names the file in messages ("record", "outbox")."""

    def __init__(self, path: str | Path, what: str = "file") -> None:
        self.path = Path(path)
        self.what = what
        self.lock_path = self.path.with_name(self.path.name + ".lock")
        self._key: str | None = None

    @property
    def held(self) -> bool:
        return self._key is not None

    def acquire(self) -> OwnerLock:
        if self._key is not None:
            return self
        key = os.path.realpath(self.lock_path)
        with _mutex:
            entry = _held.get(key)
            if entry is not None:
                entry[1] += 1
                self._key = key
                return self
            try:
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                raise StorageError(f"{self.what} {self.path}: cannot create its lock file "
                                   f"{self.lock_path} ({exc.strerror})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = _owner(fd)
                os.close(fd)
                raise StorageError(f"{self.what} {self.path} is in use by another dropwatch "
                                   f"({owner})") from None
            except OSError as exc:  # a file system without locks: say so rather than guess
                os.close(fd)
                raise StorageError(f"{self.what} {self.path}: cannot lock {self.lock_path} "
                                   f"({exc.strerror})") from None
            try:
                os.ftruncate(fd, 0)
                stamp = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime())
                os.pwrite(fd, f"{os.getpid()} {stamp}\n".encode(), 0)
            except OSError:  # a full disk: the lock holds all the same, the message is poorer
                pass
            _held[key] = [fd, 1]
            self._key = key
        return self

    def release(self) -> None:
        with _mutex:
            key, self._key = self._key, None
            entry = _held.get(key) if key else None
            if entry is None:
                return
            entry[1] -= 1
            if entry[1] == 0:
                del _held[key]
                os.close(entry[0])  # the lock goes with the descriptor; the file stays

    def __enter__(self) -> OwnerLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _owner(fd: int) -> str:
    try:
        pid, _, since = os.pread(fd, 200, 0).decode(errors="replace").strip().partition(" ")
    except OSError:
        pid = since = ""
    if not pid:
        return "its pid not written yet"
    return f"pid {pid}, since {since}" if since else f"pid {pid}"


def claim(path: str | Path, what: str) -> OwnerLock:
    """Check that ``path`` can be a writer's file, then take its owner lock (held until
    released). Raises StorageError, one line, for a path that is a folder, a folder that
    cannot be made or written, a read-only file, or a file another dropwatch holds."""
    path = check_file_output(path, what)
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StorageError(f"{what} {path}: cannot create its folder {folder} "
                           f"({exc.strerror})") from None
    # SQLite creates the -wal and -shm files beside the file, and the lock lives there too:
    # check_file_output checked that the folder can be written.
    return OwnerLock(path, what).acquire()

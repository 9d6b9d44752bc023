"""Paths dropwatch reads or writes, checked before use: what is at a path that is not a file,
whether a file or folder can be written there, and a dataset frame resolved inside its folder.

What belongs here: the checks every command shares, so the words for "is a folder", "is a
symlink loop", "its folder is a file" are the same for a frame, a record, a CSV or a report.
The writers call :func:`check_file_output` or :func:`check_folder_output` before any long work
(calibrating, measuring, evaluating), so a path that cannot be written is one line at once
(:class:`~dropwatch.storage.faults.StorageError`, exit status 2), not a traceback after the
work. Nothing is created: a folder that does not exist yet only needs the nearest one that does
to be a folder that can be written (the writer makes the rest).

Permissions are read with ``os.access``: it answers for the real user, so for root it says no
only on a read-only file system; the folder and file type checks answer for root too.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from dropwatch.storage.faults import StorageError

_SPECIAL = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a device"),
            (stat.S_ISBLK, "a device"))
IS_FOLDER = "is a folder, not a file"
NOT_FOUND = "file not found"


def not_a_file(path: str | Path) -> str | None:
    """Why ``path`` cannot be read as a regular file ("file not found", "is a folder, not a
    file", "is a symlink loop", "is a broken symlink (to …)", "is a FIFO…"), or None if it can
    be opened as one."""
    try:
        info = os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "is a symlink loop"
        if exc.errno in (errno.ENOENT, errno.ENOTDIR):
            if os.path.islink(path):
                return f"is a broken symlink (to {os.readlink(path)!r})"
            return NOT_FOUND
        return f"cannot be read ({exc.strerror})"
    if stat.S_ISDIR(info.st_mode):
        return IS_FOLDER
    for test, name in _SPECIAL:
        if test(info.st_mode):
            return f"is {name}, not a regular file"
    return None


def _nearest_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (as a name: a broken link exists)."""
    while not os.path.lexists(path) and path != path.parent:
        path = path.parent
    return path


def _creatable(folder: Path) -> tuple[Path, str | None]:
    """The nearest existing part of ``folder`` (which may not exist yet), and why files cannot
    be made under it (a phrase starting with its name), or None."""
    existing = _nearest_existing(folder)
    what = not_a_file(existing)
    if what == IS_FOLDER:
        if os.access(existing, os.W_OK | os.X_OK):
            return existing, None
        return existing, f"{existing} cannot be written"
    return existing, f"{existing} {what}" if what else f"{existing} is a file, not a folder"


def check_file_output(path: str | Path, what: str) -> Path:
    """``path`` as a Path if a file can be written there (created, or replaced: an existing
    file must be writable); else :class:`StorageError`, one line starting ``{what} {path}:``.
    ``what`` names the path as the user gave it ("record", "--out")."""
    path = Path(path)
    problem = not_a_file(path)
    if problem == IS_FOLDER:
        raise StorageError(f"{what} {path}: is a folder, not a file; use a file path")
    if problem not in (None, NOT_FOUND) and not problem.startswith("is a broken"):
        raise StorageError(f"{what} {path}: {problem}")
    existing, why = _creatable(path.parent)
    if why and existing == path.parent:
        raise StorageError(f"{what} {path}: its folder {why}")
    if why:
        raise StorageError(f"{what} {path}: cannot create its folder {path.parent} ({why})")
    if problem is None and not os.access(path, os.W_OK):
        raise StorageError(f"{what} {path}: the file is read-only; use another {what} path")
    return path


def check_folder_output(path: str | Path, what: str, files: tuple[str, ...] = ()) -> Path:
    """``path`` as a Path if it is, or can be made, a folder to write ``files`` into; else
    :class:`StorageError`, one line starting ``{what} {path}:``."""
    path = Path(path)
    problem = not_a_file(path)
    if problem is None:
        raise StorageError(f"{what} {path}: is a file, not a folder")
    if problem == IS_FOLDER:
        if not os.access(path, os.W_OK | os.X_OK):
            raise StorageError(f"{what} {path}: the folder cannot be written")
        for name in files:
            check_file_output(path / name, what)
        return path
    if problem != NOT_FOUND:
        raise StorageError(f"{what} {path}: {problem}")
    _, why = _creatable(path)
    if why:
        raise StorageError(f"{what} {path}: cannot create the folder ({why})")
    return path


def resolve_inside(root: str | Path, relative: str) -> tuple[Path, Path | None]:
    """``root / relative`` with every symlink resolved, and None if it lies inside ``root``
    (resolved too), else the resolved root it escaped. A symlink loop is left as it is (it
    cannot be opened either, and the reader says so)."""
    real_root = Path(os.path.realpath(root))
    target = Path(os.path.realpath(Path(root) / relative))
    return target, None if target.is_relative_to(real_root) else real_root

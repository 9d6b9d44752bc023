"""The processes a test's child started, read from /proc (Linux): which are there, and waiting
for them to end. psutil is not a dependency of the project, and /proc says all these tests ask."""

from __future__ import annotations

import os
import time
from pathlib import Path


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, ppid, start time in clock ticks) of ``pid``, or None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = text[text.rindex(")") + 2:].split()  # the name, in (), may hold spaces
    return fields[0], int(fields[1]), int(fields[19])


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def descendants(pid: int) -> dict[int, int]:
    """Every live process below ``pid``: {pid: start time}, so a later check cannot mistake a
    reused pid for the same process."""
    children: dict[int, list[int]] = {}
    starts: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            if st is not None and st[0] != "Z":
                children.setdefault(st[1], []).append(int(entry))
                starts[int(entry)] = st[2]
    found: dict[int, int] = {}
    todo = [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found[child] = starts[child]
            todo.append(child)
    return found


def alive(processes: dict[int, int]) -> dict[int, str]:
    """Those of ``processes`` still running (a zombie has ended): {pid: command line}."""
    out = {}
    for pid, start in processes.items():
        st = _stat(pid)
        if st is not None and st[0] != "Z" and st[2] == start:
            out[pid] = cmdline(pid)
    return out


def wait_for_children(pid: int, match: str, n: int, timeout_s: float) -> dict[int, int]:
    """The descendants of ``pid`` once ``n`` of them have ``match`` in their command line."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = descendants(pid)
        if sum(match in cmdline(p) for p in found) >= n:
            return found
        time.sleep(0.05)
    raise AssertionError(f"pid {pid} never had {n} children running {match!r}: "
                         f"{[cmdline(p) for p in descendants(pid)]}")


def wait_gone(processes: dict[int, int], timeout_s: float) -> dict[int, str]:
    """Wait up to ``timeout_s`` for ``processes`` to end; returns those still running."""
    deadline = time.monotonic() + timeout_s
    while (left := alive(processes)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


def kill_all(processes: dict[int, int]) -> None:
    """Clean-up after a failed test: SIGKILL what is left of ``processes``, by pid."""
    for pid in alive(processes):
        try:
            os.kill(pid, 9)
        except ProcessLookupError:
            pass

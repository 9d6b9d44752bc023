"""Shared fixtures of the Modbus tests: free loopback ports, sample events and cycles."""

import socket
import time

import pytest

from dropwatch.types import (CycleRecord, Droplet, DropletStatus, Event, EventKind, ProcessSample,
                             Velocity)


@pytest.fixture
def free_port():
    """A TCP port free on loopback right now (for peers that cannot bind port 0 themselves)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _event(kind, cycle=1, event_id=None, **details):
    if event_id is not None:
        details["event_id"] = event_id
    return Event(EventKind(kind), cycle=cycle, t_s=time.monotonic(), message=str(kind),
                 details=details)


def _record(cycle=5, first=(12.5, -3.25, -550.0), second=(12.75, -3.5, -850.0),
            velocity=(0.0125, -0.0625, -1.0), missing_second=False, process=None):
    d1 = Droplet(cycle, 2 * cycle, 0.0, 400.0, DropletStatus.OK, *first)
    d2 = (Droplet(cycle, 2 * cycle + 1, 0.0, 700.0, DropletStatus.MISSING) if missing_second
          else Droplet(cycle, 2 * cycle + 1, 0.0, 700.0, DropletStatus.OK, *second))
    v = None if missing_second else Velocity(*velocity)
    sample = None if process is None else ProcessSample("n0", **process)
    return CycleRecord(cycle, 0.0, (d1, d2), v, (), {"total_s": 0.01}, sample)


def _wait_until(predicate, timeout_s=5.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


@pytest.fixture
def make_event():
    """make_event(kind, cycle=1, event_id=None, **details) → Event."""
    return _event


@pytest.fixture
def make_record():
    """make_record(cycle=5, first=(x, y, z), second=..., velocity=..., missing_second=False,
    process=None): a cycle of two droplets at 400 and 700 µs; ``process`` (a dict of
    ProcessSample fields) gives it a process sample of nozzle n0."""
    return _record


@pytest.fixture
def wait_until():
    """wait_until(predicate, timeout_s=5, what=...): poll, fail the test on timeout."""
    return _wait_until

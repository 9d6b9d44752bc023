"""Build the gcode plugins through the real plugin host, against a Marlin emulator on a pty."""

from __future__ import annotations

from pathlib import Path

import pytest

from dropwatch import RigContext
from dropwatch.types import Event, EventKind, Polarity, ViewRect
from emulators.marlin import Marlin
from emulators.pty_peer import PtyPeer

VIEWS = (ViewRect("real", 0, 0, 8, 6), ViewRect("mirror", 8, 0, 8, 6))
FAST = {"connect_delay_s": 0.0, "timeout_s": 1.0}  # no AVR boot to wait for; stalls fail fast


@pytest.fixture
def marlin():
    return Marlin()


@pytest.fixture
def peer(marlin, tmp_path):
    with PtyPeer(marlin, link=tmp_path / "ttyPRINTER") as p:
        marlin.attach(p.send)
        yield p


@pytest.fixture
def stall_line(marlin):
    """stall_line(text): the first line holding ``text`` is swallowed, never answered: to the
    host, as if its ok were lost (it cannot tell which)."""

    def arm(text):
        line, armed = marlin._line, [text.encode()]

        def maybe_stall(raw):
            if armed and armed[0] in raw:
                armed.clear()
                marlin.stall_next()
            return line(raw)

        marlin._line = maybe_stall

    return arm


@pytest.fixture
def outbox(tmp_path):
    """The outbox file of a run through the core (two runs on it are a restart)."""
    return tmp_path / "outbox.sqlite"


@pytest.fixture
def context():
    return RigContext(polarity=Polarity.DARK, views=VIEWS, config_dir=Path("."))


@pytest.fixture
def build(registry, peer, context):
    """build(role, **settings) → a gcode stage or alarm on the emulator's port, closed after
    the test."""
    built = []

    def make(role, **overrides):
        reg = registry.get(role, "gcode")
        assert reg is not None, f"no gcode {role} registered"
        settings = reg.settings(**{"port": peer.port, **FAST, **overrides})
        obj = reg.factory(settings, context)
        built.append(obj)
        return obj

    yield make
    for obj in built:
        obj.close()


@pytest.fixture
def ev():
    """ev(kind, cycle=1, **details) → an Event as the core delivers it (with an event_id)."""
    counter = iter(range(1, 1_000_000))

    def make(kind, cycle=1, event_id=None, **details):
        details.setdefault("event_id", event_id or f"ev{next(counter)}")
        return Event(EventKind(kind), cycle, 0.0, f"{kind} in cycle {cycle}", details)

    return make

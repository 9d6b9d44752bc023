"""``timeout_s`` bounds a whole request (issue 14, case 9): a Moonraker that trickles its answer
a byte at a time gives a TimeoutError at the bound, which the core's delivery thread retries and
reports as a lost link, instead of a stall with no sign."""

from __future__ import annotations

import json
import logging
import socket
import threading
import time
from pathlib import Path

import pytest

from dropwatch import RigContext
from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from dropwatch.types import Event, EventKind, Polarity
from dropwatch_plugins.moonraker_http import MoonrakerClient

CONTEXT = RigContext(polarity=Polarity.DARK, views=(), config_dir=Path("."))
ANSWER = {"result": {"eventtime": 1.0, "status": {"gcode": {"commands": {"PAUSE": {}}}}}}
LATE_S = 0.5  # how far past the bound the error may come on a loaded machine


class Trickler:
    """A TCP peer that reads each request and sends a valid HTTP answer, ``slow`` part of it
    ("all", "body" or "none") one byte every ``interval_s``."""

    def __init__(self, slow: str, interval_s: float = 0.2) -> None:
        self.slow, self.interval_s = slow, interval_s
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.listener.getsockname()[1]}"
        self.requests = 0
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._accept, daemon=True)]
        self._threads[0].start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:  # closed
                return
            thread = threading.Thread(target=self._answer, args=(conn,), daemon=True)
            self._threads.append(thread)
            thread.start()

    def _answer(self, conn: socket.socket) -> None:
        # each byte its own segment at once, not held back by Nagle until the last is acked
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with conn:
            request = b""
            while b"\r\n\r\n" not in request:
                data = conn.recv(4096)
                if not data:
                    return
                request += data
            head, _, body = request.partition(b"\r\n\r\n")
            for line in head.split(b"\r\n"):
                if line.lower().startswith(b"content-length:"):
                    while len(body) < int(line.split(b":")[1]):
                        body += conn.recv(4096)
            self.requests += 1
            payload = json.dumps(ANSWER).encode()
            headers = (b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\n"
                       b"Content-Length: %d\r\nConnection: close\r\n\r\n" % len(payload))
            fast, slow = {"all": (b"", headers + payload), "body": (headers, payload),
                          "none": (headers + payload, b"")}[self.slow]
            try:
                conn.sendall(fast)
                for i in range(len(slow)):
                    if self._stop.wait(self.interval_s):
                        return
                    conn.sendall(slow[i:i + 1])
            except OSError:  # the client gave up and shut its socket
                return

    def close(self) -> None:
        self._stop.set()
        self.listener.shutdown(socket.SHUT_RDWR)  # wakes the accept(); close() alone does not
        self.listener.close()
        for thread in self._threads:
            thread.join(2.0)


@pytest.fixture
def trickler(request):
    peer = Trickler(request.param)
    yield peer
    peer.close()


def timed(fn, *args):
    start = time.monotonic()
    try:
        return fn(*args), time.monotonic() - start
    except Exception as exc:
        return exc, time.monotonic() - start


@pytest.mark.parametrize("trickler", ["all", "body"], indirect=True)
def test_an_answer_trickled_a_byte_every_200_ms_times_out_at_the_bound(trickler):
    # Each byte comes well within 1 s: a per-read timeout would wait for all 170 (or 80) of them.
    client = MoonrakerClient(trickler.url, timeout_s=1.0)
    error, elapsed = timed(client.query, {"gcode": ["commands"]})
    assert isinstance(error, TimeoutError), error
    assert 1.0 <= elapsed < 1.0 + LATE_S
    assert str(error) == (f"{trickler.url} GET /printer/objects/query: no answer within 1 s "
                          "(the whole request: connect, send and reply)")


@pytest.mark.parametrize("trickler", ["all"], indirect=True)
def test_a_script_is_bounded_too_and_its_own_timeout_overrides(trickler):
    client = MoonrakerClient(trickler.url, timeout_s=10.0)
    error, elapsed = timed(lambda: client.script("M400", timeout_s=0.5))
    assert isinstance(error, TimeoutError) and "no answer within 0.5 s" in str(error)
    assert 0.5 <= elapsed < 0.5 + LATE_S


@pytest.mark.parametrize("trickler", ["none"], indirect=True)
def test_a_prompt_answer_still_works(trickler):
    # Taken when it is complete, not at the deadline: well inside a bound generous enough for a
    # loaded CI machine (one answer took 0.83 s of a 1 s bound there).
    client = MoonrakerClient(trickler.url, timeout_s=5.0)
    status, elapsed = timed(client.query, {"gcode": ["commands"]})
    assert status == ANSWER["result"]["status"] and elapsed < 2.5


def test_a_slow_answer_that_ends_within_the_bound_is_taken():
    peer = Trickler("body", interval_s=0.01)  # ~70 body bytes: about 0.8 s
    try:
        client = MoonrakerClient(peer.url, timeout_s=3.0)
        status, elapsed = timed(client.query, {"gcode": ["commands"]})
        assert status == ANSWER["result"]["status"] and elapsed < 3.0
    finally:
        peer.close()


@pytest.mark.parametrize("trickler", ["all"], indirect=True)
def test_the_alarms_start_up_command_check_is_bounded_and_deferred(registry, trickler, caplog):
    reg = registry.get("alarm", "moonraker")
    settings = reg.settings(url=trickler.url, timeout_s=1.0)  # check_commands by default
    with caplog.at_level(logging.WARNING):
        alarm, elapsed = timed(reg.factory, settings, CONTEXT)
    assert not isinstance(alarm, Exception), alarm
    assert 1.0 <= elapsed < 1.0 + LATE_S
    assert "no answer within 1 s" in caplog.text
    assert "its scripts are checked once it answers" in caplog.text


@pytest.mark.parametrize("trickler", ["body"], indirect=True)
def test_through_the_core_a_trickling_peer_counts_failures_and_raises_link_lost(
        registry, trickler, tmp_path):
    reg = registry.get("alarm", "moonraker")
    alarm = reg.factory(reg.settings(url=trickler.url, timeout_s=0.5, check_commands=False),
                        CONTEXT)
    policy = DeliveryPolicy(backoff_initial_s=0.05, backoff_max_s=0.1, drain_timeout_s=0.5)
    dispatcher = Dispatcher([("moonraker", alarm)], tmp_path / "outbox.sqlite", policy)
    try:
        dispatcher.submit([Event(EventKind.OUT_OF_TOLERANCE, 1, 1.0, "out of tolerance")])
        worker, notices = dispatcher.workers[0], []
        deadline = time.monotonic() + 3.0
        while worker.stats.failures == 0 or not notices:
            assert time.monotonic() < deadline, (worker.stats, notices)
            notices += dispatcher.notices()
            time.sleep(0.02)
        assert [n.kind for n in notices] == [EventKind.LINK_LOST]
        assert "TimeoutError" in notices[0].message and "no answer within 0.5 s" in \
            notices[0].message
        assert worker.stats.delivered == 0 and trickler.requests >= 1
    finally:
        dispatcher.close()

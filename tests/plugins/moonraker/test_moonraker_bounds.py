"""What a Moonraker peer or a config can hand the moonraker plugin (issue 15, item 7): a reply
body is bounded (a 2 GB one is refused, not read into memory), every failure names its reason,
and a url that cannot be reached as written is refused when the config is loaded."""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
import tracemalloc
from pathlib import Path

import pytest
from pydantic import ValidationError

from dropwatch import RigContext
from dropwatch.config import ConfigError, PluginChoice, parse_config
from dropwatch.monitor.rig import RigError, _build
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.types import Polarity
from dropwatch_plugins import moonraker_http
from dropwatch_plugins.moonraker_http import MAX_REPLY_BYTES, MoonrakerClient, MoonrakerError

CONTEXT = RigContext(polarity=Polarity.DARK, views=(), config_dir=Path("."))
GB2 = 2 * 1024 ** 3


@pytest.fixture(scope="module")
def registry():
    return build_registry(make_plugin_manager())


class Flooder:
    """Answers every request 200 with a body of zeros, sent until the client hangs up or
    ``stop_after`` bytes; ``declared`` is the Content-Length it claims (None: none, the body
    ends when the connection closes)."""

    def __init__(self, declared: int | None, stop_after: int = 64 * 1024 * 1024) -> None:
        self.declared, self.stop_after = declared, stop_after
        self.sent = 0
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.listener.getsockname()[1]}"
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:
                return
            with conn:
                request = b""
                while b"\r\n\r\n" not in request:
                    data = conn.recv(4096)
                    if not data:
                        break
                    request += data
                length = (b"" if self.declared is None
                          else b"Content-Length: %d\r\n" % self.declared)
                chunk = b"0" * 65536
                try:
                    conn.sendall(b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\n"
                                 + length + b"Connection: close\r\n\r\n")
                    while self.sent < self.stop_after:
                        conn.sendall(chunk)
                        self.sent += len(chunk)
                except OSError:  # the client hung up: what it should do
                    pass

    def close(self) -> None:
        self.listener.shutdown(socket.SHUT_RDWR)
        self.listener.close()
        self._thread.join(5)


@pytest.fixture
def flooder(request):
    peer = Flooder(request.param)
    yield peer
    peer.close()


def measured(fn):
    """(the exception fn raised, seconds, peak bytes allocated meanwhile)."""
    tracemalloc.start()
    start = time.monotonic()
    try:
        fn()
    except Exception as exc:
        error = exc
    else:
        error = None
    elapsed = time.monotonic() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return error, elapsed, peak


@pytest.mark.parametrize("flooder", [GB2], indirect=True)
def test_a_reply_declaring_2_gb_is_refused_before_its_body_is_read(flooder):
    client = MoonrakerClient(flooder.url, timeout_s=10)
    error, elapsed, peak = measured(lambda: client.query({"gcode": ["commands"]}))
    assert isinstance(error, MoonrakerError), error
    assert f"reply body of {GB2} bytes (Content-Length) is over the {MAX_REPLY_BYTES}" in str(
        error)
    assert peak < 4 * 1024 * 1024 and elapsed < 5


@pytest.mark.parametrize("flooder", [None], indirect=True)
def test_a_reply_body_with_no_length_is_cut_at_the_bound_not_read_whole(flooder, monkeypatch):
    # the peer would send 64 MiB; past the (here 1 MiB) bound the client stops reading
    monkeypatch.setattr(moonraker_http, "MAX_REPLY_BYTES", 1024 * 1024)
    client = MoonrakerClient(flooder.url, timeout_s=10)
    error, elapsed, peak = measured(lambda: client.script("PAUSE"))
    assert isinstance(error, MoonrakerError), error
    assert "reply body is over the 1048576 bytes a Moonraker answer may have" in str(error)
    assert peak < 8 * 1024 * 1024 and elapsed < 5


def test_the_default_bound_is_far_above_a_real_answer_and_documented():
    assert MAX_REPLY_BYTES == 16 * 1024 * 1024
    assert "MAX_REPLY_BYTES" in moonraker_http.__doc__ and "16 MiB" in moonraker_http.__doc__


@pytest.mark.parametrize("flooder", [GB2], indirect=True)
def test_an_alarm_whose_printer_floods_its_start_up_check_cannot_start_and_says_why(
        registry, flooder):
    reg = registry.get("alarm", "moonraker")
    choice = PluginChoice("alarm", "moonraker", reg.settings(url=flooder.url), "alarms[0]")
    with pytest.raises(RigError) as exc:
        _build(choice, registry, CONTEXT)
    assert str(exc.value).startswith("alarms[0] (moonraker): cannot start: reply body of "
                                     f"{GB2} bytes (Content-Length) is over the")


def test_a_start_failure_with_no_text_names_its_exception_type(registry, monkeypatch):
    # `cannot start: ` with nothing after it was what a MemoryError gave
    reg = registry.get("alarm", "moonraker")

    def fail(*_):
        raise MemoryError()

    failing = dataclasses.replace(reg, factory=fail)
    choice = PluginChoice("alarm", "moonraker", reg.settings(), "alarms[0]")
    monkeypatch.setattr(registry, "get", lambda *_: failing)
    with pytest.raises(RigError, match=r"^alarms\[0\] \(moonraker\): cannot start: MemoryError$"):
        _build(choice, registry, CONTEXT)


def test_a_connection_error_with_no_text_still_names_its_type(monkeypatch):
    def refuse(*_):
        raise ConnectionResetError()

    monkeypatch.setattr(moonraker_http, "_connect", refuse)
    with pytest.raises(ConnectionResetError) as exc:
        MoonrakerClient("http://127.0.0.1:9", timeout_s=1).script("M400")
    assert str(exc.value) == "http://127.0.0.1:9 POST /printer/gcode/script: ConnectionResetError"


@pytest.mark.parametrize("url, problem", [
    ("http://print\ner.local:7125", r"character '\\n' at 12 is not allowed"),
    ("http://printer.local:7125\r", r"character '\\r' at 25"),
    ("http://print\ter.local", r"character '\\t'"),
    ("http://pr\x00inter", r"character '\\x00'"),
    ("http://printer local:7125", "character ' ' at 14"),
    ("http://prïnter:7125", "xn-- form"),
    ("http://pr%0ainter:7125", "'pr%0ainter' is not a host name"),
    ("http://a..b:7125", "'a..b' is not a host name"),
    ("ftp://printer.local", "expected http://host"),
    ("http://:7125", "expected http://host"),
    ("printer.local:7125", "expected http://host"),
    ("http://printer.local:99999", "url 'http://printer.local:99999': Port out of range"),
    ("http://printer.local:x", "url 'http://printer.local:x': Port could not be cast"),
    ("http://printer.local:0", "port 0"),
    ("http://me:secret@printer.local", "no user, query or fragment"),
    ("http://printer.local/?x=1", "no user, query or fragment"),
])
def test_an_unusable_url_is_refused_when_the_settings_are_loaded(registry, url, problem):
    for role in ("stage", "alarm"):
        with pytest.raises(ValidationError, match=problem):
            registry.get(role, "moonraker").settings(url=url)


@pytest.mark.parametrize("url", ["http://printer.local:7125", "https://[::1]:7125",
                                 "http://10.0.0.5:7125/moonraker", "http://my_printer",
                                 "http://printer.local."])
def test_usable_urls_are_taken(registry, url):
    assert registry.get("stage", "moonraker").settings(url=url).url == url


def test_a_url_with_a_newline_is_one_config_line_naming_the_key(registry):
    data = {"rig": {"name": "t"}, "scene": {"views": {"real": [0, 0, 8, 8],
                                                      "mirror": [8, 0, 8, 8]}},
            "stage": {"type": "sim"}, "strobe": {"type": "sim"}, "camera": {"type": "sim"},
            "detector": {"type": "paper"},
            "alarms": [{"type": "moonraker", "url": "http://printer\n.local:7125"}]}
    with pytest.raises(ConfigError) as exc:
        parse_config(data, registry)
    assert "\n" not in str(exc.value)
    assert "alarms[0].url" in str(exc.value) and "is not allowed" in str(exc.value)

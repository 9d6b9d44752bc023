"""A small client for Moonraker's HTTP API, standard library only.

One connection per request: a Moonraker that restarted is simply reached again by the next call,
with no stale keep-alive socket to notice first. ``http.client`` rather than ``urllib`` because
urllib honours ``http_proxy`` from the environment, and printer traffic must not go through a
proxy. ``timeout_s`` bounds each request as a whole, from connect to the reply's last byte: a
watchdog shuts the socket down when it passes, so a peer that trickles its answer a byte at a
time cannot stall the caller (a per-read timeout would restart with every byte). Name lookup is
the system resolver's and has its own timeout.

Failures come out as the exceptions the core's delivery thread sorts on: ``ConnectionError`` /
``TimeoutError`` when the printer could not be reached or did not answer in time (the core retries
them), and :class:`MoonrakerError` when Moonraker answered with an error (a script Klipper
refused, a wrong API key). Klipper being disconnected from Moonraker (HTTP 503) is a link
problem too, so :class:`KlippyUnavailable` is both. A reply body longer than
:data:`MAX_REPLY_BYTES` (16 MiB; Moonraker's largest, the ``gcode.commands`` list, is tens of
kB) is refused as not a Moonraker answer, without reading it into memory. Every failure message
names its reason, even when the underlying exception has no text.

The ``url`` is checked when the settings are loaded: http or https, a host name or address,
printable ASCII without spaces (``urlsplit`` silently drops a newline or a tab, so such a url
would name another host than the one written), no user, query or fragment.
"""

from __future__ import annotations

import http.client
import ipaddress
import json
import re
import socket
import threading
import time
import urllib.parse
from typing import Any, Mapping, Sequence

from dropwatch.api import error_text

MAX_REPLY_BYTES = 16 * 1024 * 1024  # far above any real answer; bounds memory on a bad peer
LABEL = re.compile(r"[A-Za-z0-9_]([A-Za-z0-9_-]{0,62})")  # one dot-separated part of a name


class MoonrakerError(Exception):
    """Moonraker answered ``{"error": {"code": …, "message": …}}``; ``message`` is its text."""

    def __init__(self, message: str, code: int | None = None, where: str = "") -> None:
        super().__init__(f"{message} ({where}: HTTP {code})" if where else message)
        self.message = message
        self.code = code


class KlippyUnavailable(MoonrakerError, ConnectionError):
    """HTTP 503: Moonraker is up but Klipper is not connected to it (restarting, or stopped)."""


class MoonrakerClient:
    def __init__(self, url: str, api_key: str | None = None, timeout_s: float = 10.0) -> None:
        parts = _check_url(url)
        self.url = url.rstrip("/")
        self._https = parts.scheme == "https"
        self._host = parts.hostname
        self._port = parts.port
        self._prefix = parts.path.rstrip("/")  # Moonraker behind a reverse proxy's sub-path
        self._api_key = api_key
        self.timeout_s = timeout_s

    # --- the two endpoints dropwatch uses ------------------------------------------------------

    def script(self, script: str, timeout_s: float | None = None) -> Any:
        """Run G-code through ``POST /printer/gcode/script``; returns when Klipper has run it."""
        return self.request("POST", "/printer/gcode/script", {"script": script}, timeout_s)

    def query(self, objects: Mapping[str, Sequence[str]],
              timeout_s: float | None = None) -> dict[str, Any]:
        """``GET /printer/objects/query?obj=attr,attr``; returns ``result.status``."""
        query = urllib.parse.urlencode({name: ",".join(attrs) for name, attrs in objects.items()},
                                       safe=",")
        result = self.request("GET", f"/printer/objects/query?{query}", None, timeout_s)
        status = result.get("status") if isinstance(result, dict) else None
        if not isinstance(status, dict):
            raise MoonrakerError(f"malformed object query answer {result!r}", 200, self.url)
        return status

    # --- transport -----------------------------------------------------------------------------

    def request(self, method: str, path: str, body: Any = None,
                timeout_s: float | None = None) -> Any:
        """One request; returns the ``result`` of Moonraker's ``{"result": …}`` answer."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        where = f"{self.url} {method} {path.split('?')[0]}"
        status, raw = self._exchange(method, path, body, timeout, where)
        try:
            doc = json.loads(raw) if raw else None
        except ValueError:
            doc = None
        error = doc.get("error") if isinstance(doc, dict) else None
        if status >= 400 or error is not None:
            message = error.get("message") if isinstance(error, dict) else error
            code = error.get("code", status) if isinstance(error, dict) else status
            if not message:
                message = raw.decode("utf-8", "replace").strip()[:200] or f"HTTP {status}"
            cls = KlippyUnavailable if status == 503 or code == 503 else MoonrakerError
            raise cls(str(message), code, where)
        if not isinstance(doc, dict) or "result" not in doc:
            raise MoonrakerError(f"not a Moonraker answer: {raw[:200]!r}", status, where)
        return doc["result"]

    def _exchange(self, method: str, path: str, body: Any, timeout: float,
                  where: str) -> tuple[int, bytes]:
        deadline = time.monotonic() + timeout
        cls = http.client.HTTPSConnection if self._https else http.client.HTTPConnection
        conn = cls(self._host, self._port, timeout=timeout)
        watchdog = _Watchdog(timeout)
        # http.client's hook for making the socket (private, but long-standing): one deadline
        # for connecting, whatever the number of addresses the host name has
        conn._create_connection = lambda address, *_: watchdog.watch(_connect(address, deadline))
        headers = {"Accept": "application/json"}
        data = None
        if body is not None:
            data = json.dumps(body).encode()
            headers["Content-Type"] = "application/json"
        if self._api_key:
            headers["X-Api-Key"] = self._api_key
        try:
            conn.connect()
            # The socket the reply is read from: TLS's, once connected; held here because
            # http.client lets go of conn.sock when the reply says "Connection: close".
            watchdog.watch(conn.sock)
            watchdog.check()  # it may have passed while no socket was there to shut down
            conn.request(method, self._prefix + path, body=data, headers=headers)
            response = conn.getresponse()
            reply = response.status, _read_body(response, where)
            watchdog.check()  # a reply cut short by the watchdog (read to EOF) is no reply
            return reply
        except (OSError, http.client.HTTPException) as exc:
            if watchdog.expired or isinstance(exc, TimeoutError):
                raise TimeoutError(f"{where}: no answer within {timeout:g} s (the whole "
                                   "request: connect, send and reply)") from exc
            if isinstance(exc, ConnectionError):
                raise type(exc)(f"{where}: {exc.strerror or error_text(exc)}") from exc
            # DNS, TLS, a garbled answer
            raise ConnectionError(f"{where}: {error_text(exc)}") from exc
        finally:
            watchdog.cancel()
            conn.close()


def _check_url(url: str) -> urllib.parse.SplitResult:
    """The parts of a usable Moonraker url; ValueError naming what is wrong otherwise."""
    bad = next((i for i, c in enumerate(url) if not "!" <= c <= "~"), None)
    if bad is not None:
        hint = "; write a non-ASCII host name in its xn-- form" if url[bad] > "~" else ""
        raise ValueError(f"url {url!r}: character {url[bad]!r} at {bad} is not allowed "
                         f"(printable ASCII without spaces{hint})")
    parts = urllib.parse.urlsplit(url)
    try:
        port = parts.port
    except ValueError as exc:  # not a number, or past 65535
        raise ValueError(f"url {url!r}: {exc}") from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"url {url!r}: expected http://host[:port] or https://host[:port]")
    try:
        ipaddress.ip_address(parts.hostname)
    except ValueError:
        labels = parts.hostname.removesuffix(".").split(".")
        if len(parts.hostname) > 253 or not all(LABEL.fullmatch(p) for p in labels):
            raise ValueError(f"url {url!r}: {parts.hostname!r} is not a host name "
                             "(letters, digits, - and .) or an IP address") from None
    if parts.username is not None or parts.query or parts.fragment or "#" in url:
        raise ValueError(f"url {url!r}: no user, query or fragment: Moonraker takes its "
                         "key as api_key or api_key_env")
    if port == 0:
        raise ValueError(f"url {url!r}: port 0 is not a port to connect to")
    return parts


def _read_body(response: http.client.HTTPResponse, where: str) -> bytes:
    """The reply body, refused past :data:`MAX_REPLY_BYTES` before it is all read."""
    declared = response.getheader("Content-Length")
    try:
        if declared and declared.strip().isdigit() and int(declared) > MAX_REPLY_BYTES:
            raise MoonrakerError(f"reply body of {int(declared)} bytes (Content-Length) is "
                                 f"over the {MAX_REPLY_BYTES} bytes a Moonraker answer may have",
                                 response.status, where)
        body = response.read(MAX_REPLY_BYTES + 1)
        if len(body) > MAX_REPLY_BYTES:
            raise MoonrakerError(f"reply body is over the {MAX_REPLY_BYTES} bytes a Moonraker "
                                 "answer may have", response.status, where)
        return body
    except MoonrakerError:
        response.close()  # hang up now: the peer's socket may hold the connection open
        raise


class _Watchdog:
    """Shuts the watched socket down ``timeout`` seconds from now: a blocked read, write or TLS
    handshake then returns at once, whatever the peer does (connecting has its own deadline)."""

    def __init__(self, timeout: float) -> None:
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._cancelled = False
        self.expired = False
        self._timer = threading.Timer(timeout, self._expire)
        self._timer.daemon = True
        self._timer.start()

    def watch(self, sock: socket.socket) -> socket.socket:
        with self._lock:
            self._sock = sock
        return sock

    def _expire(self) -> None:
        with self._lock:
            if self._cancelled:
                return
            self.expired = True
            sock = self._sock
        if sock is not None:
            try:  # socket.socket's shutdown: an SSLSocket's drops its TLS state under the reader
                socket.socket.shutdown(sock, socket.SHUT_RDWR)
            except OSError:  # closed, or detached into the TLS socket
                pass

    def check(self) -> None:
        with self._lock:
            if self.expired:
                raise TimeoutError("deadline passed")

    def cancel(self) -> None:
        with self._lock:
            self._cancelled = True
        self._timer.cancel()


def _connect(address: tuple[str, int], deadline: float) -> socket.socket:
    """``socket.create_connection`` with one deadline for all the addresses it tries (its own
    gives each address the whole timeout)."""
    host, port = address
    error: OSError | None = None
    for family, kind, proto, _, addr in socket.getaddrinfo(host, port, 0, socket.SOCK_STREAM):
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f"connect to {host}:{port} timed out")
        sock = socket.socket(family, kind, proto)
        try:
            sock.settimeout(remaining)
            sock.connect(addr)
        except OSError as exc:
            sock.close()
            error = exc
            continue
        sock.settimeout(max(deadline - time.monotonic(), 1e-3))  # no read outlasts the deadline
        return sock
    raise error or OSError(f"{host}: no address to connect to")

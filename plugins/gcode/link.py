"""One serial port to a printer: one command at a time, each waited for until its ``ok``.

Opened lazily; any serial error closes the port and raises ConnectionError, and a command that
gets no ``ok`` in time closes it and raises TimeoutError, so the next command reconnects and
starts from a known state (``M110 N0``) instead of guessing which late ``ok`` belongs to whom.
A stage and an alarm target on the same port share one link (:func:`acquire`); its lock
makes their commands take turns.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import serial

from ..serial_port import close_quietly
from .ports import open_port
from .protocol import ReplyKind, classify, frame

log = logging.getLogger(__name__)

POLL_S = 0.05  # serial read timeout: how often a wait looks at its deadline
RESEND_GRACE_S = 0.3  # Marlin sends ok right after "Resend:"; "rs", or a bare line error, may not
MAX_RESENDS = 5  # per command: more means a bad cable or baudrate, not bad luck
HISTORY = 32  # sent lines kept for resending


class PrinterPaused(TimeoutError):
    """The printer still executes an earlier command that waits for a person (M0, M600)."""


@dataclass
class Response:
    lines: list[str] = field(default_factory=list)  # what the printer said, ok line included
    errors: list[str] = field(default_factory=list)  # "Error:", "!!", "Unknown command" lines
    paused: bool = False  # accepted; the printer now waits for a person before its ok


class GcodeLink:
    def __init__(self, port: str, baudrate: int = 115200, *, line_numbers: bool = True,
                 connect_delay_s: float = 0.0) -> None:
        self.port, self.baudrate = port, baudrate
        self.line_numbers, self.connect_delay_s = line_numbers, connect_delay_s
        self.lock = threading.RLock()
        self.init_commands: list[str] = []  # sent after every (re)connect, e.g. the stage's G90
        self.users = 0
        self._ser: serial.Serial | None = None
        self._buf = bytearray()
        self._next = 1
        self._history: dict[int, str] = {}
        self._inited: set[str] = set()
        self._paused: tuple[int | None, str] | None = None

    @property
    def params(self) -> tuple:
        return self.baudrate, self.line_numbers, self.connect_delay_s

    def command(self, cmd: str, timeout_s: float, max_wait_s: float | None = None) -> Response:
        """Send ``cmd`` and wait for its ``ok``: ``timeout_s`` of silence at most, each busy
        keepalive restarting that wait, up to ``max_wait_s`` in all."""
        with self.lock:
            return self._guarded(cmd, lambda: self._command(cmd, timeout_s, max_wait_s))

    def paused_by(self) -> str | None:
        """The command the printer is still waiting for a person on, or None."""
        with self.lock:
            return None if self._ser is None else self._guarded("(status)", self._check_paused)

    def close(self) -> None:
        with self.lock:
            close_quietly(self._ser)
            self._ser = None
            self._buf.clear()

    def _guarded(self, what: str, fn):
        try:
            return fn()
        except PrinterPaused:
            raise  # the link is fine; the printer is waiting for its operator
        except (TimeoutError, ConnectionError):
            self.close()
            raise
        except (serial.SerialException, OSError) as exc:
            self.close()
            raise ConnectionError(f"{self.port}: link lost sending {what!r}: {exc}") from exc

    def _command(self, cmd: str, timeout_s: float, max_wait_s: float | None) -> Response:
        self._open(timeout_s)
        if self._check_paused() is not None:
            line, paused_cmd = self._paused
            raise PrinterPaused(f"{self.port}: the printer waits for the user since "
                                f"{paused_cmd!r} (line {line}); {cmd!r} not sent")
        for init in self.init_commands:
            if init not in self._inited:
                self._transact(init, timeout_s, timeout_s)
                self._inited.add(init)
        return self._transact(cmd, timeout_s, max_wait_s)

    def _open(self, timeout_s: float) -> None:
        if self._ser is not None:
            return
        self._ser = ser = open_port(self.port, self.baudrate, POLL_S, max(timeout_s, 1.0))
        if self.connect_delay_s > 0:  # an AVR board resets on open and misses what comes early
            time.sleep(self.connect_delay_s)
        ser.reset_input_buffer()  # boot banner, or replies meant for an earlier connection
        self._buf.clear()
        self._history.clear()
        self._inited.clear()
        self._paused = None
        self._transact("M110 N0", timeout_s, timeout_s, number=0)  # numbering restarts at 1
        log.info("%s: connected", self.port)

    def _transact(self, cmd: str, timeout_s: float, max_wait_s: float | None,
                  number: int | None = None) -> Response:
        n = None
        if self.line_numbers:
            n = self._next if number is None else number
            self._next = n + 1
            self._history[n] = cmd
            self._history.pop(n - HISTORY, None)
        self._write(frame(cmd, n))
        start = time.monotonic()
        deadline, hard = start + timeout_s, start + max(timeout_s, max_wait_s or 0.0)
        pending: deque = deque([n])  # lines awaiting their ok, in order; the first is in flight
        resend_from = resend_at = None
        resends = 0
        response = Response()
        while pending:
            text = self._readline(deadline if resend_at is None else min(deadline, resend_at))
            now = time.monotonic()
            reply = classify(text) if text is not None else None
            if reply is None and (resend_at is None or now < resend_at):
                raise TimeoutError(self._timeout_message(cmd, n, now - start, response))
            if reply is None or (reply.kind is ReplyKind.OK and resend_from is not None):
                resends += 1  # the ok after "Resend:" only says: go on, from that line
                pending = self._resend(resend_from, n, cmd, resends)
                resend_from = resend_at = None
                deadline = now + timeout_s
            elif reply.kind is ReplyKind.OK:
                response.lines.append(reply.text)
                pending.popleft()
                if pending:
                    self._write(frame(self._history[pending[0]], pending[0]))
                    deadline = now + timeout_s
            elif reply.kind is ReplyKind.RESEND:
                resend_from, resend_at = reply.line, now + RESEND_GRACE_S
            elif reply.kind is ReplyKind.BUSY:
                deadline = min(max(deadline, now + timeout_s), hard)
            elif reply.kind is ReplyKind.PAUSED:
                self._paused, response.paused = (n, cmd), True
                log.warning("%s: the printer waits for the user after %r", self.port, cmd)
                return response
            elif reply.kind is ReplyKind.ERROR:
                response.errors.append(reply.text)
                log.warning("%s: %s (after %r)", self.port, reply.text, cmd)
            elif reply.kind is ReplyKind.LINE_ERROR:
                log.info("%s: %s (line %s garbled on the way)", self.port, reply.text, n)
                if reply.line is not None and resend_from is None:
                    # Marlin follows with "Resend:" and ok; a firmware that does not (OctoPrint's
                    # virtual printer after "No Line Number with checksum") gets the line after
                    # its last one again once the grace is over.
                    resend_from, resend_at = reply.line + 1, now + RESEND_GRACE_S
            else:
                response.lines.append(reply.text)
                log.debug("%s: %s", self.port, reply.text)
        return response

    def _resend(self, k: int | None, n: int | None, cmd: str, resends: int) -> deque:
        if n is None:
            raise ConnectionError(f"{self.port}: the printer asked for a resend of line {k} but "
                                  "line numbers are off (set line_numbers: true)")
        if resends > MAX_RESENDS:
            raise ConnectionError(f"{self.port}: {cmd!r} (line {n}) still garbled after "
                                  f"{MAX_RESENDS} resends; check the cable and the baudrate")
        if k == n + 1:
            return deque()  # the printer has line n already: it is done
        if k is None or k > n or k not in self._history:
            raise ConnectionError(f"{self.port}: the printer asked to resend line {k}, but the "
                                  f"last line sent was {n}")
        log.info("%s: resending from line %d (%r)", self.port, k, self._history[k])
        self._write(frame(self._history[k], k))
        return deque(range(k, n + 1))

    def _check_paused(self) -> str | None:
        if self._paused is None:
            return None
        waiting = self._ser.in_waiting
        if waiting:
            self._buf += self._ser.read(waiting)
        while (text := self._readline(0.0)) is not None:  # only what has arrived: never wait
            if classify(text).kind is ReplyKind.OK:
                log.info("%s: the user resumed after %r", self.port, self._paused[1])
                self._paused = None
        return None if self._paused is None else self._paused[1]

    def _readline(self, until: float) -> str | None:
        while True:
            end = self._buf.find(b"\n")
            if end >= 0:
                raw = bytes(self._buf[:end])
                del self._buf[:end + 1]
                text = raw.decode("ascii", "replace").strip()
                if text:
                    return text
                continue
            if time.monotonic() >= until:
                return None
            self._buf += self._ser.read(self._ser.in_waiting or 1)

    def _write(self, data: bytes) -> None:
        log.debug("%s: > %s", self.port, data.decode("ascii").rstrip())
        self._ser.write(data)

    def _timeout_message(self, cmd: str, n: int | None, elapsed_s: float,
                         response: Response) -> str:
        line = f" (line {n})" if n is not None else ""
        said = f"; the printer last said {response.errors[-1]!r}" if response.errors else ""
        return f"{self.port}: no 'ok' for {cmd!r}{line} within {elapsed_s:.1f} s{said}"


def acquire(context, settings) -> GcodeLink:
    """The run's link for ``settings.port``, shared by every gcode section that names it."""
    links = context.shared.setdefault("gcode.links", {})
    link = links.get(settings.port)
    wanted = (settings.baudrate, settings.line_numbers, settings.connect_delay_s)
    if link is None:
        link = links[settings.port] = GcodeLink(settings.port, settings.baudrate,
                                                line_numbers=settings.line_numbers,
                                                connect_delay_s=settings.connect_delay_s)
    elif link.params != wanted:
        raise ValueError(f"{settings.port}: gcode sections sharing this port must agree on "
                         f"baudrate, line_numbers and connect_delay_s ({link.params} vs {wanted})")
    link.users += 1
    return link


def release(link: GcodeLink) -> None:
    link.users -= 1
    if link.users <= 0:
        link.close()

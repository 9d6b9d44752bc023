"""The ``serial`` strobe: dropwatch's own strobe controller (``deploy/strobe/strobe.ino``, an
Arduino Uno/Nano) on a serial port (pyserial).

The protocol is ``deploy/strobe/PROTOCOL.md``: one command line (``D 400``, ``W 2``, ``L 100``,
``A``, ``X``, ``F``, ``R``, ``V``) and one reply line (``OK …`` or ``ERR <code> <text>``). The
constants below mirror the sketch's ``#define``s; a test compares them so they cannot drift.
Settings are sent only when they change, and again after every reconnect (opening the port
resets the board to its defaults).

Its flash count (the optional ``flash_count`` of the Strobe role, set beside the camera's
exposure count): in fire mode every ``F`` reply carries ``COUNT=``, so the count costs nothing.
In arm mode the printer's pulse fires the flash after ``A`` was answered, so only ``R`` can tell;
it is asked every ``count_every_arms`` arms (default 8: one round trip in 8 flashes instead of
one per flash), and between those the count is unknown (None) and those frames go unchecked. A
mismatch is still seen (the counts compared span every flash since the last ``R``), within at
most that many flashes. A reconnect resets the controller's count to 0; the loop re-bases on it.
"""

from __future__ import annotations

import logging
import math
import numbers
import re
import time

import serial
from pydantic import Field

from dropwatch.api import Registration, RigContext, Settings, hookimpl

from .serial_port import close_quietly

log = logging.getLogger(__name__)

PROTOCOL_VERSION = 1
BAUD = 115200
LINE_MAX = 32
DELAY_MIN_US, DELAY_MAX_US = 0, 20000
WIDTH_MIN_US, WIDTH_MAX_US = 1, 100
LEAD_MIN_US, LEAD_MAX_US = 0, 5000
LEAD_DEFAULT_US = 100
COMMANDS = {"DELAY": "D", "WIDTH": "W", "LEAD": "L", "ARM": "A", "DISARM": "X", "FIRE": "F",
            "REPORT": "R", "VERSION": "V"}
ERR_OUT_OF_RANGE = 3

IDENTITY = re.compile(rb"OK DROPSTROBE PROTO=(\d+) FW=(\S+)")
SET = re.compile(rb"OK ([DWL])=(\d+)")
ARMED = re.compile(rb"OK ARMED")
DISARMED = re.compile(rb"OK DISARMED")
FIRED = re.compile(rb"OK FIRED COUNT=(\d+) LATE=(\d+)")
REPORT = re.compile(rb"OK D=(\d+) W=(\d+) L=(\d+) ARMED=([01]) COUNT=(\d+) LATE=(\d+)")
ERROR = re.compile(rb"ERR (\d+) (.+)")


class SerialStrobeSettings(Settings):
    """The dropwatch strobe controller on a serial port."""

    port: str = Field(description="Serial port of the controller, e.g. /dev/ttyACM0 or a udev "
                      "link.")
    baudrate: int = Field(BAUD, description="Baud rate; the sketch uses 115200.")
    timeout_s: float = Field(1.0, gt=0, description="Longest wait for a reply, s (a fire waits "
                             "this plus the flash delay).")
    reset_wait_s: float = Field(2.0, ge=0, description="Quiet wait after opening the port, s: "
                                "an Uno/Nano resets then and its bootloader listens ~1-2 s. 0 "
                                "for boards that do not reset.")
    camera_lead_us: int = Field(LEAD_DEFAULT_US, ge=LEAD_MIN_US, le=LEAD_MAX_US,
                                description="Camera trigger this long before the flash, µs, so "
                                "the exposure is open when the flash comes.")
    count_every_arms: int = Field(8, ge=1, description="Arm mode: ask the controller's flash "
                                  "count (R) once every this many arms, to check frames "
                                  "against the camera's exposure count; 1: every flash (one "
                                  "more serial round trip per flash). Fire mode needs none: "
                                  "each F reply carries the count.")


def whole_us(name: str, value: float, lo: int, hi: int) -> int:
    """``value`` as whole µs within [lo, hi]; ValueError rather than rounding or clamping."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) \
            or not math.isfinite(value):
        raise ValueError(f"serial strobe: {name} must be a finite number of µs, got {value!r}")
    if value != int(value):
        raise ValueError(f"serial strobe: {name}={value!r} µs: the controller works in whole µs")
    if not lo <= value <= hi:
        raise ValueError(f"serial strobe: {name}={value:g} µs is outside the controller's "
                         f"{lo}..{hi} µs")
    return int(value)


class SerialStrobe:
    """A :class:`dropwatch.api.Strobe` on the controller. Opens the port at construction and
    again on the first call after a link error (each such error closes it and raises)."""

    def __init__(self, settings: SerialStrobeSettings, context: RigContext) -> None:
        self.s = settings
        self._ser: serial.Serial | None = None
        self._want = {"L": settings.camera_lead_us}  # what the controller should hold
        self._held: dict[str, int] = {}  # what it confirmed holding since the port opened
        self._late = 0
        self._count: int | None = None  # COUNT= of the last reply that carried it, this link
        self._arms_uncounted = 0  # arms since the count was last asked (arm mode)
        self._armed_last = False  # the last flash was armed: only R can count it
        self.firmware = ""
        self._sync()

    # -- the Strobe role ----------------------------------------------------------------------
    def set_timing(self, delay_us: float, pulse_width_us: float) -> None:
        delay = whole_us("delay_us", delay_us, DELAY_MIN_US, DELAY_MAX_US)
        width = whole_us("pulse_width_us", pulse_width_us, WIDTH_MIN_US, WIDTH_MAX_US)
        before = dict(self._want)
        self._want.update(D=delay, W=width)
        try:
            self._sync()
        except (ValueError, RuntimeError):  # refused: do not retry it on every arm/fire
            self._want = before
            raise

    def arm(self) -> None:
        self._sync()
        self._command(COMMANDS["ARM"], ARMED)
        self._armed_last = True
        self._arms_uncounted += 1

    def fire(self) -> None:
        self._sync()
        wait_s = self._want.get("D", 0) / 1e6  # the reply comes after the flash
        m = self._command(COMMANDS["FIRE"], FIRED, extra_s=wait_s)
        self._count, self._armed_last = int(m.group(1)), False
        late = int(m.group(2))
        if late > self._late:
            log.warning("serial strobe %s: %d late flash(es) so far: the camera trigger or the "
                        "LED came > 4 µs after its time", self.s.port, late)
        self._late = late

    def report(self) -> dict[str, int]:
        """The controller's state (``R``): D, W, L, ARMED, COUNT, LATE."""
        m = self._command(COMMANDS["REPORT"], REPORT)
        state = dict(zip(("D", "W", "L", "ARMED", "COUNT", "LATE"), map(int, m.groups())))
        self._count = state["COUNT"]
        return state

    def flash_count(self) -> int | None:
        """Flashes since the controller's last reset; None when not known without asking (arm
        mode, between the ``R`` asked every ``count_every_arms`` arms)."""
        if self._armed_last:
            if self._arms_uncounted < self.s.count_every_arms:
                return None
            self.report()
            self._arms_uncounted = 0
        return self._count

    def close(self) -> None:
        if self._ser is not None:
            try:  # a forgotten arm must not flash later; best effort, close must not raise
                self._command(COMMANDS["DISARM"], DISARMED)
            except Exception:
                pass
        self._drop()

    # -- the link -----------------------------------------------------------------------------
    def _sync(self) -> None:
        """Send every setting the controller does not hold yet (all of them after a reset)."""
        for key, value in self._want.items():
            if self._held.get(key) != value:
                m = self._command(f"{key} {value}", SET)
                if m.group(1).decode() != key or int(m.group(2)) != value:
                    raise self._fail(f"sent '{key} {value}' but the controller holds "
                                     f"{m.group(0).decode()!r}")
                self._held[key] = value

    def _link(self) -> serial.Serial:
        if self._ser is not None:
            return self._ser
        try:
            self._ser = serial.Serial(self.s.port, self.s.baudrate, timeout=0,
                                      write_timeout=self.s.timeout_s, exclusive=True)
        except (serial.SerialException, OSError) as exc:
            raise ConnectionError(f"serial strobe: cannot open {self.s.port}: {exc}") from exc
        self._late = 0
        time.sleep(self.s.reset_wait_s)
        self._write(COMMANDS["VERSION"])
        deadline, seen = time.monotonic() + self.s.timeout_s, []
        while True:  # lines before the identity (bootloader noise) are skipped
            line = self._read_line(deadline, "V")
            m = IDENTITY.fullmatch(line or b"")
            if m:
                break
            seen.append(line)
            if line is None:
                raise self._fail(f"no dropwatch strobe controller answered 'V' (got {seen!r}); "
                                 "check the port, baud rate and that strobe.ino is flashed")
        if int(m.group(1)) != PROTOCOL_VERSION:
            raise self._fail(f"controller speaks protocol {m.group(1).decode()}, this plugin "
                             f"speaks {PROTOCOL_VERSION}")
        self.firmware = m.group(2).decode()
        return self._ser

    def _drop(self) -> None:
        self._held = {}  # unknown once the link is gone (and reopening resets an Uno)
        self._count = None  # and the count restarts from 0
        close_quietly(self._ser)
        self._ser = None

    def _fail(self, what: str, exc: Exception | None = None) -> ConnectionError:
        self._drop()
        return ConnectionError(f"serial strobe {self.s.port}: {what}"
                               + (f": {exc}" if exc else "")
                               + " (port closed; reconnects on the next call)")

    def _write(self, command: str) -> None:
        ser = self._ser
        try:
            ser.timeout = 0
            ser.read(ser.in_waiting)  # a stale or late line must not pass for the reply
            ser.write(command.encode("ascii") + b"\n")
        except (serial.SerialException, OSError) as exc:
            raise self._fail(f"cannot send {command!r}", exc) from exc

    def _read_line(self, deadline: float, command: str) -> bytes | None:
        """One reply line without its CR LF; None when the deadline passes first."""
        buf = bytearray()
        try:
            while not buf.endswith(b"\n"):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or len(buf) > 4 * LINE_MAX:
                    return None if remaining <= 0 else bytes(buf)
                self._ser.timeout = remaining
                buf += self._ser.read_until(b"\n")
        except (serial.SerialException, OSError) as exc:
            raise self._fail(f"read failed after {command!r}", exc) from exc
        return bytes(buf).rstrip(b"\r\n")

    def _command(self, command: str, pattern: re.Pattern, extra_s: float = 0.0) -> re.Match:
        self._link()
        self._write(command)
        line = self._read_line(time.monotonic() + self.s.timeout_s + extra_s, command)
        if line is None:
            self._drop()  # a late reply would be taken for the next command's
            raise TimeoutError(f"serial strobe {self.s.port}: no reply to {command!r} within "
                               f"{self.s.timeout_s + extra_s:g} s")
        m = pattern.fullmatch(line)
        if m:
            return m
        err = ERROR.fullmatch(line)
        if err is None:
            raise self._fail(f"garbled reply to {command!r}: {line!r}")
        text = (f"serial strobe {self.s.port}: controller refused {command!r}: "
                f"{line.decode('ascii', 'replace')}")
        raise ValueError(text) if int(err.group(1)) == ERR_OUT_OF_RANGE else RuntimeError(text)


@hookimpl
def dropwatch_strobes():
    yield Registration("serial", SerialStrobe, SerialStrobeSettings,
                       "dropwatch strobe controller (Arduino, deploy/strobe): piezo, LED, camera.")

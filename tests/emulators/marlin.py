"""A Marlin 2.1 printer's serial side, for :class:`PtyPeer`: enough to test a G-code host against.

Framing is checked as ``GCodeQueue::get_serial_commands`` does: ``;`` starts a comment; a line
starting with N must be number last_N + 1 (M110 exempt, and its own ``N`` sets the number); a
duplicate of the last one or two lines is dropped silently; the checksum is the XOR of every byte
before the last ``*``. A bad line gets ``Error:<why>, Last Line: n`` / ``Resend: n+1`` / ``ok``.

Commands: G0/G1 (X Y Z E F, absolute or G91 relative; a move takes distance / feed rate times
``time_scale``), G4 (dwell), G28, G90, G91, G92, M0/M1 (wait for :meth:`resume`), M25, M24, M105,
M110, M114 (Marlin's format, 2 decimals, then ``Count`` in steps), M206 (home offset: M114
reports native + offset; with words it sets the offset and reports the position as M114 does,
without words it prints its replayable line ``  M206 X0.00 Y0.00 Z0.00``, as
``GcodeSuite::M206``/``M206_report`` in Marlin 2.1's ``gcode/geometry/M206_M428.cpp`` do), M503
(the settings report of a default Marlin 2.1 build, ``MarlinSettings::report`` in
``module/settings.cpp``: each section an ``echo:; <heading>:`` line and its ``echo:  <command>``
line, the home offset among them; ``M503 S0`` prints the commands alone, without ``echo:``),
M117 (LCD message), M400 (ok once moves are done), and the codes in ``custom`` (a custom build's
own M-codes, e.g. a drive-voltage command: run, answered ok). Long waits send
``echo:busy: processing`` (``paused for user`` in M0) every ``busy_interval_s``, as
HOST_KEEPALIVE_FEATURE does; None turns keepalives off. Anything else:
``echo:Unknown command: "…"`` and ok (``STR_UNKNOWN_COMMAND`` and the command as received).

Faults: :meth:`corrupt_next` (flip a bit of the next line on the way in), :meth:`stall_next`
(swallow the next line: no reply ever), :meth:`chatter` (spontaneous lines before the next reply),
:meth:`refuse` (answer a command with ``Error:…`` and ok, and not run it: a printer that refuses
a pause or an offset), ``errors`` (command prefix → the line a command starting with it is
answered with, then ``ok``, instead of being run: ``Error:Printer halted. kill() called!``).
Everything the host sent is in ``received`` (raw, without newline); every command Marlin ran, in
order and without line number or checksum, is in ``executed`` (with those ``errors`` answered,
not those ``refuse`` refused, which are in ``refused``), and when it arrived
(``time.monotonic()``) in ``executed_at``.
"""

from __future__ import annotations

import math
import re
import threading
import time
from typing import Callable

WORD = re.compile(r"([A-Z])\s*(-?\d*\.?\d*)")


def xor(data: bytes) -> int:
    value = 0
    for byte in data:
        value ^= byte
    return value


def _f2(value: float) -> str:
    """A float as Marlin's serial print gives it: two decimals, and no "-" on a zero (Arduino's
    printFloat tests ``< 0``, which -0.0 is not)."""
    return f"{value + 0.0:.2f}"


def _strtol(text: bytes) -> int:
    match = re.match(rb"\s*(-?\d+)", text)
    return int(match.group(1)) if match else 0


class Marlin:
    def __init__(self, *, steps_per_mm: float = 400.0, time_scale: float = 1.0,
                 busy_interval_s: float | None = 0.1) -> None:
        self.steps_per_mm, self.time_scale, self.busy_interval_s = (steps_per_mm, time_scale,
                                                                    busy_interval_s)
        self.native = {"X": 0.0, "Y": 0.0, "Z": 0.0, "E": 0.0}  # where the carriage is, mm
        self.home_offset = {"X": 0.0, "Y": 0.0, "Z": 0.0}
        self.relative = False
        self.feedrate_mm_min = 1500.0
        self.last_n = 0
        self.moves_done_at = 0.0
        self.received: list[bytes] = []
        self.executed: list[str] = []
        self.line_errors: list[str] = []
        self.busy_sent = 0
        self.paused = False
        self.custom: set[str] = set()  # extra codes this build knows, e.g. {"M1001"}
        self.refused: list[str] = []
        self._refuse: dict[str, tuple[str, int | None]] = {}
        self.errors: dict[str, str] = {}  # command prefix → the line that refuses it
        self.executed_at: list[float] = []
        self._send: Callable[[bytes], None] | None = None
        self._rx = bytearray()
        self._out: list[str] = []
        self._corrupt = self._stall = 0
        self._chatter: list[str] = []
        self._resume = threading.Event()

    # -- test controls -----------------------------------------------------------------------
    def attach(self, send: Callable[[bytes], None]) -> None:
        """Where keepalives go while a command blocks (``PtyPeer.send``)."""
        self._send = send

    def corrupt_next(self, n: int = 1) -> None:
        self._corrupt += n

    def stall_next(self, n: int = 1) -> None:
        self._stall += n

    def chatter(self, *lines: str) -> None:
        self._chatter.extend(lines)

    def refuse(self, code: str, error: str = "Printer halted. kill() called!",
               times: int | None = None) -> None:
        """Answer ``code`` (e.g. ``"M25"``) with ``Error:<error>`` and ``ok`` instead of running
        it: ``times`` times, or until ``refuse(code, None)``."""
        if error is None:
            self._refuse.pop(code.upper(), None)
        else:
            self._refuse[code.upper()] = (error, times)

    def resume(self) -> None:
        """The operator presses the knob: M0 ends."""
        self._resume.set()

    def logical(self, axis: str) -> float:
        return self.native[axis] + self.home_offset.get(axis, 0.0)

    # -- the serial side ---------------------------------------------------------------------
    def feed(self, data: bytes) -> bytes:
        self._rx += data
        self._out = []  # replies not yet written; a blocking command flushes them
        while (end := self._rx.find(b"\n")) >= 0:
            raw = bytes(self._rx[:end]).rstrip(b"\r")
            del self._rx[:end + 1]
            if raw.strip():
                self._out += self._line(raw)
        return "".join(f"{line}\n" for line in self._out).encode("ascii")

    def _line(self, raw: bytes) -> list[str]:
        if self._corrupt:
            self._corrupt -= 1
            raw = self._flip(raw)
        self.received.append(raw)  # as it arrived, garbled or not
        if self._stall:
            self._stall -= 1
            return []
        command = raw.split(b";", 1)[0].lstrip(b" ")
        self._out += self._chatter
        self._chatter = []
        if command.startswith(b"N"):
            is_m110 = b"M110" in command
            npos = command
            if is_m110 and (i := command.find(b"N", 4)) >= 0:
                npos = command[i:]
            n = _strtol(npos[1:])
            if n != self.last_n + 1 and not is_m110:
                if self.last_n - 1 <= n <= self.last_n:
                    return []  # a resend already in transit: Marlin drops the duplicate
                return self._line_error("Line Number is not Last Line Number+1")
            star = command.rfind(b"*")
            if star < 0:
                return self._line_error("No Checksum with line number")
            if _strtol(command[star + 1:]) != xor(command[:star]):
                return self._line_error("checksum mismatch")
            self.last_n = n
            command = re.sub(rb"^N-?\d+\s*", b"", command[:star])
        text = command.decode("ascii", "replace").strip()
        return self._execute(text) if text else ["ok"]

    def _flip(self, raw: bytes) -> bytes:
        """One bit flipped in the middle of the command: line noise a checksum must catch."""
        star = raw.rfind(b"*")
        end = star if star > 0 else len(raw)
        start = raw.find(b" ") + 1 if raw.startswith(b"N") else 0
        i = (start + end) // 2
        return raw[:i] + bytes([raw[i] ^ 0x02]) + raw[i + 1:]

    def _line_error(self, why: str) -> list[str]:
        self.line_errors.append(why)
        self._rx.clear()  # Marlin empties its RX buffer too: the host resends from n+1 anyway
        return [f"Error:{why}, Last Line: {self.last_n}", f"Resend: {self.last_n + 1}", "ok"]

    # -- the interpreter ---------------------------------------------------------------------
    def _execute(self, text: str) -> list[str]:
        refusal = next((r for p, r in self.errors.items() if text.startswith(p)), None)
        if refusal is not None:
            self.executed.append(text)
            self.executed_at.append(time.monotonic())
            return [refusal, "ok"]
        code, _, rest = text.partition(" ")
        code = code.upper()
        if code in self._refuse:
            error, times = self._refuse[code]
            if times is not None and times <= 1:
                del self._refuse[code]
            elif times is not None:
                self._refuse[code] = (error, times - 1)
            self.refused.append(text)
            return [f"Error:{error}", "ok"]
        self.executed.append(text)
        self.executed_at.append(time.monotonic())
        words = {k: float(v) for k, v in WORD.findall(rest.upper()) if v not in ("", "-", ".")}
        if code in ("G0", "G1"):
            self._move(words)
        elif code == "G4":
            seconds = words.get("S", 0.0) + words.get("P", 0.0) / 1000.0
            self._block(lambda end=time.monotonic() + seconds: time.monotonic() >= end)
        elif code == "G28":
            self.native.update(X=0.0, Y=0.0, Z=0.0)
        elif code in ("G90", "G91"):
            self.relative = code == "G91"
        elif code == "G92":
            for axis, v in words.items():
                if axis in self.native:
                    self.native[axis] = v - self.home_offset.get(axis, 0.0)
        elif code == "M114":
            return [self._position(), "ok"]
        elif code == "M400":
            self._block(lambda: time.monotonic() >= self.moves_done_at)
        elif code in ("M0", "M1"):
            self.paused = True
            self._resume.clear()
            self._block(self._resume.is_set, "paused for user")
            self.paused = False
        elif code == "M206":
            if not words:  # M206_report(forReplay=true): no heading, no "echo:"
                return [self._m206_line(), "ok"]
            for axis, v in words.items():
                if axis in self.home_offset:
                    self.home_offset[axis] = v
            return [self._position(), "ok"]  # report_current_position()
        elif code == "M503":
            return [*self._settings_report(for_replay=words.get("S", 1.0) == 0), "ok"]
        elif code == "M105":
            return ["ok T:25.00 /0.00 B:24.00 /0.00 @:0 B@:0"]
        elif code not in ("M110", "M25", "M24", "M82", "M83", "M117") and code not in self.custom:
            return [f'echo:Unknown command: "{text}"', "ok"]
        if code == "M110" and "N" in words:
            self.last_n = int(words["N"])
        return ["ok"]

    def _position(self) -> str:
        """M114's line (report_logical_position, then the stepper counts)."""
        logical = {a: self.logical(a) for a in "XYZ"}
        counts = " ".join(f"{a}:{round(self.native[a] * self.steps_per_mm)}" for a in "XYZ")
        return (f"X:{_f2(logical['X'])} Y:{_f2(logical['Y'])} Z:{_f2(logical['Z'])} "
                f"E:{_f2(self.native['E'])} Count {counts}")

    def _m206_line(self) -> str:
        o = self.home_offset
        return f"  M206 X{_f2(o['X'])} Y{_f2(o['Y'])} Z{_f2(o['Z'])}"

    def _settings_report(self, for_replay: bool) -> list[str]:
        """M503 as MarlinSettings::report prints it for a default Configuration.h (no EEPROM
        needed, no leveling, no probe, PIDTEMP on): sections in Marlin's order, two decimals."""
        s = _f2(self.steps_per_mm)
        sections = [
            ("Linear Units", "  G21 ; (mm)"),
            ("Temperature Units", "  M149 C ; Units in Celsius"),
            ("Filament settings (Disabled)", "  M200 S0 D1.75"),
            ("Steps per unit", f"  M92 X{s} Y{s} Z{s} E500.00"),
            ("Max feedrates (units/s)", "  M203 X300.00 Y300.00 Z5.00 E25.00"),
            ("Max Acceleration (units/s2)", "  M201 X3000.00 Y3000.00 Z100.00 E10000.00"),
            ("Acceleration (units/s2) (P<print-accel> R<retract-accel> T<travel-accel>)",
             "  M204 P3000.00 R3000.00 T3000.00"),
            ("Advanced (B<min_segment_time_us> S<min_feedrate> T<min_travel_feedrate> "
             "J<junc_dev>)", "  M205 B20000.00 S0.00 T0.00 J0.01"),
            ("Home offset", self._m206_line()),
            ("Hotend PID", "  M301 P22.20 I1.08 D114.00"),
        ]
        if for_replay:  # report_heading and report_echo_start print nothing for a replay
            return [line for _, line in sections]
        return [text for heading, line in sections for text in (f"echo:; {heading}:",
                                                                f"echo:{line}")]

    def _move(self, words: dict[str, float]) -> None:
        if "F" in words:
            self.feedrate_mm_min = words["F"]
        start = dict(self.native)
        for axis in ("X", "Y", "Z", "E"):
            if axis in words:
                base = self.logical(axis) if self.relative else 0.0
                self.native[axis] = base + words[axis] - self.home_offset.get(axis, 0.0)
        distance = math.dist([start[a] for a in "XYZ"], [self.native[a] for a in "XYZ"])
        duration = distance / (self.feedrate_mm_min / 60.0) * self.time_scale
        self.moves_done_at = max(time.monotonic(), self.moves_done_at) + duration

    def _block(self, done: Callable[[], bool], state: str = "processing") -> None:
        """Wait like a blocking Marlin command: nothing else is read, keepalives go out."""
        if self._out and self._send:  # replies to earlier lines of this chunk go out first
            self._write("".join(f"{line}\n" for line in self._out))
            self._out.clear()
        next_busy = time.monotonic() + (self.busy_interval_s or math.inf)
        while not done():
            time.sleep(0.005)
            if self.busy_interval_s is not None and time.monotonic() >= next_busy:
                self.busy_sent += 1
                if not self._write(f"echo:busy: {state}\n"):
                    return  # hung up
                next_busy += self.busy_interval_s

    def _write(self, text: str) -> bool:
        try:
            if self._send:
                self._send(text.encode("ascii"))
            return True
        except OSError:
            return False

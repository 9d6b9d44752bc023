"""The ``velmex`` stage: a Velmex VXM stepping-motor controller on a serial port (pyserial).

What we send, following the VXM user manual (assumptions listed in docs/plugins/velmex.md):
``F`` (on-line, echo off) once per connection; per move one program
``C,S1M<v>,IA1M<n>,S2M<v>,IA2M<n>,S3M<v>,IA3M<n>,R`` (clear, speed and absolute index per motor,
run); the VXM answers ``^`` when the program is done. ``X``/``Y``/``Z``/``T`` ask motors 1–4 for
their position (``+0001234`` and CR), ``V`` for the status (``R`` ready, ``B`` busy, ``J``/``b``
jog), ``K`` kills a move, ``N`` zeroes the position registers. Every command ends with CR. One VXM
moves its motors one after another, never together, so a move runs X, then Y, then Z.
"""

from __future__ import annotations

import math
import re
import time
from typing import Literal

import serial
from pydantic import Field, model_validator

from dropwatch.api import Registration, RigContext, Settings, hookimpl

from .serial_port import close_quietly

Vec3 = tuple[float, float, float]
Sign = Literal[-1, 1]
QUERY = {1: b"X", 2: b"Y", 3: b"Z", 4: b"T"}  # position query letter of each motor
DONE = 0x5E  # '^': program finished
MAX_SPEED_STEPS_S = 6000  # VXM speed range for S<m>M<x>: 1–6000 steps/s
POSITION = re.compile(rb"\s*([+-]\d+)\r")  # a complete position reply
POSITION_PREFIX = re.compile(rb"\s*([+-]\d*)?")  # what a reply still being received looks like
FIXED_WIDTH = re.compile(rb"\s*[+-]\d{7}")  # sign and 7 digits: complete even without a CR
QUIET_S = 0.05  # a fixed-width reply with no CR is taken as complete after this much silence
STATUS_POLL_S = 0.2


class VelmexSettings(Settings):
    """A Velmex VXM controller driving three motors as the X, Y and Z axes."""

    port: str = Field(description="Serial port of the VXM, e.g. /dev/ttyUSB0 or a udev link.")
    baudrate: int = Field(9600, description="VXM baud rate (8N1, no handshake).")
    timeout_s: float = Field(1.0, gt=0, description="Longest wait for a reply to a position or "
                             "status query, s.")
    steps_per_um: Vec3 | None = Field(None, description="Motor steps per µm for X, Y, Z (give "
                                      "this or um_per_step).")
    um_per_step: Vec3 | None = Field(None, description="µm per motor step for X, Y, Z, as "
                                     "Velmex specifies lead screws (e.g. 2.5 for a 1 mm lead at "
                                     "400 steps/rev); give this or steps_per_um.")
    motors: tuple[int, int, int] = Field((1, 2, 3), description="VXM motor number (1–4) of the "
                                         "X, Y and Z axes.")
    signs: tuple[Sign, Sign, Sign] = Field((1, 1, 1), description="+1 or -1 per axis: -1 when "
                                           "positive motor steps move the axis toward -µm.")
    speed_steps_s: int = Field(2000, ge=1, le=MAX_SPEED_STEPS_S, description="Motor speed "
                               "sent with every move (S<m>M<speed>), steps/s.")
    home_offset_um: Vec3 = Field((0.0, 0.0, 0.0), description="Stage position, µm, of motor "
                                 "step 0 on each axis.")
    zero_on_start: bool = Field(False, description="Send N at start-up: the position where the "
                                "stage is becomes step 0 (home_offset_um). Never sent again on "
                                "a reconnect.")
    kill_on_timeout: bool = Field(True, description="Send K (kill) when wait_settled times out, "
                                  "so a stage the software gave up on does not keep moving.")

    @model_validator(mode="after")
    def _check(self) -> "VelmexSettings":
        if (self.steps_per_um is None) == (self.um_per_step is None):
            raise ValueError("give exactly one of steps_per_um and um_per_step")
        scale = self.steps_per_um or self.um_per_step
        if not all(math.isfinite(v) and v > 0 for v in scale):
            raise ValueError(f"steps_per_um / um_per_step must be > 0 per axis, got {scale}")
        if any(m not in QUERY for m in self.motors) or len(set(self.motors)) != 3:
            raise ValueError(f"motors must be three different numbers 1–4, got {self.motors}")
        return self


class VelmexStage:
    """A :class:`dropwatch.api.Stage` on a VXM. Opens the port at construction and again on the
    first call after a serial error (each such error closes it and raises ConnectionError)."""

    def __init__(self, settings: VelmexSettings, context: RigContext) -> None:
        self.s = settings
        self.steps_per_um = (settings.steps_per_um
                             or tuple(1.0 / v for v in settings.um_per_step))
        self._ser: serial.Serial | None = None
        self._rx = bytearray()  # received bytes other than '^'
        self._done = False  # a '^' arrived since the last program was sent
        self._pending = False  # a program was run and its '^' has not been seen
        self._unsure = False  # the link dropped while pending: the '^' may have been lost
        self._program, self._target = b"", [0, 0, 0]  # the last move, in case it must be resent
        self._link()
        if settings.zero_on_start:
            self._send(b"N")

    # -- conversion: half a step is the largest rounding error (0.5 / steps_per_um µm) --------
    def to_steps(self, axis: int, um: float) -> int:
        if not math.isfinite(um):
            raise ValueError(f"velmex {self.s.port}: position must be finite, got {um!r}")
        exact = self.s.signs[axis] * (um - self.s.home_offset_um[axis]) * self.steps_per_um[axis]
        return math.floor(exact + 0.5)  # half up: -0.5 → 0, so 'M-0' (set zero!) never appears

    def to_um(self, axis: int, steps: int) -> float:
        return self.s.signs[axis] * steps / self.steps_per_um[axis] + self.s.home_offset_um[axis]

    # -- the Stage role -----------------------------------------------------------------------
    def move_to(self, x_um: float, y_um: float, z_um: float) -> None:
        steps = [self.to_steps(i, v) for i, v in enumerate((x_um, y_um, z_um))]
        self._pump(0)
        if self._pending and not self._done and self._status() != b"R":
            raise RuntimeError(f"velmex {self.s.port}: the previous move is still running; "
                               "call wait_settled first")
        speed = self.s.speed_steps_s
        program = ",".join(f"S{m}M{speed},IA{m}M{n}" for m, n in zip(self.s.motors, steps))
        self._target, self._program = steps, f"C,{program},R".encode()
        self._run()

    def _run(self) -> None:
        self._rx.clear()
        self._done = self._unsure = False
        self._pending = True  # before sending: a send that fails leaves it unsure, not done
        self._send(self._program)

    def wait_settled(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        next_poll = 0.0
        while self._pending:
            self._pump(0)
            if self._done:
                break
            now = time.monotonic()
            if self._unsure and now >= next_poll:  # the '^' may be lost: ask instead
                if self._status() == b"R":
                    if self._at_target():
                        break
                    self._run()  # it never arrived; absolute moves, so sending again is safe
                next_poll = now + STATUS_POLL_S
            if now >= deadline:
                killed = self.s.kill_on_timeout
                if killed:
                    self._send(b"K")
                    self._pending = False
                raise TimeoutError(
                    f"velmex {self.s.port}: move not finished after {timeout_s:g} s (no '^' from "
                    "the VXM: stalled, at a limit, or the timeout is too short)"
                    + ("; sent K to stop it" if killed else ""))
            self._pump(min(deadline - now, 0.05))
        self._pending = self._done = self._unsure = False

    def position_um(self) -> tuple[float, float, float]:
        return tuple(self.to_um(i, self._query(QUERY[m]))  # type: ignore[return-value]
                     for i, m in enumerate(self.s.motors))

    def close(self) -> None:
        self._drop()

    def _at_target(self) -> bool:
        return all(self._query(QUERY[m]) == n for m, n in zip(self.s.motors, self._target))

    # -- the link -----------------------------------------------------------------------------
    def _link(self) -> serial.Serial:
        if self._ser is None:
            try:
                self._ser = serial.Serial(self.s.port, self.s.baudrate, timeout=0,
                                          write_timeout=self.s.timeout_s, exclusive=True)
            except (serial.SerialException, OSError) as exc:
                raise ConnectionError(f"velmex: cannot open {self.s.port}: {exc}") from exc
            self._rx.clear()
            self._unsure = self._pending
            self._send(b"F")  # on-line, echo off: replies are then only what we asked for
        return self._ser

    def _drop(self) -> None:
        close_quietly(self._ser)
        self._ser = None

    def _fail(self, what: str, exc: Exception) -> ConnectionError:
        self._drop()
        return ConnectionError(f"velmex {self.s.port}: {what}: {exc} (port closed; reconnects on "
                               "the next call)")

    def _send(self, command: bytes) -> None:
        ser = self._link()
        try:
            ser.write(command + b"\r")
        except (serial.SerialException, OSError) as exc:
            raise self._fail(f"cannot send {command.decode()!r}", exc) from exc

    def _pump(self, wait_s: float) -> bool:
        """Read what has arrived (waiting up to ``wait_s`` for a first byte); note any '^'."""
        ser = self._link()
        try:
            ser.timeout = wait_s
            data = ser.read(1)
            if data:
                ser.timeout = 0
                data += ser.read(ser.in_waiting or 1)
        except (serial.SerialException, OSError) as exc:
            raise self._fail("read failed", exc) from exc
        for byte in data:
            if byte == DONE:
                self._done = True
            else:
                self._rx.append(byte)
        return bool(data)

    def _exchange(self, command: bytes) -> None:
        self._pump(0)
        self._rx.clear()  # stale bytes (echo, noise) must not be read as the reply
        self._send(command)

    def _query(self, letter: bytes) -> int:
        """Send a position query; return the motor position in steps."""
        self._exchange(letter)
        deadline = time.monotonic() + self.s.timeout_s
        last_byte = time.monotonic()
        while True:
            m = POSITION.match(self._rx)
            if m:
                return int(m.group(1))
            quiet = time.monotonic() - last_byte
            if FIXED_WIDTH.fullmatch(self._rx) and quiet >= QUIET_S:
                return int(self._rx)  # the manual's fixed width, sent without a CR
            if POSITION_PREFIX.fullmatch(self._rx) is None:
                garbage = bytes(self._rx)
                raise self._fail(f"garbled reply to {letter.decode()!r}", ValueError(garbage))
            now = time.monotonic()
            if now >= deadline:
                self._drop()
                raise TimeoutError(f"velmex {self.s.port}: no reply to {letter.decode()!r} "
                                   f"within {self.s.timeout_s:g} s (got {bytes(self._rx)!r})")
            if self._pump(min(deadline - now, QUIET_S)):
                last_byte = time.monotonic()

    def _status(self) -> bytes:
        """``V``: b'R' ready, b'B' busy, b'J'/b'b' jog mode."""
        self._exchange(b"V")
        deadline = time.monotonic() + self.s.timeout_s
        while True:
            text = bytes(self._rx).strip()
            if text:
                if text[:1] in (b"R", b"B", b"J", b"b"):
                    return text[:1]
                raise self._fail("garbled reply to 'V'", ValueError(text))
            now = time.monotonic()
            if now >= deadline:
                self._drop()
                raise TimeoutError(f"velmex {self.s.port}: no reply to 'V' within "
                                   f"{self.s.timeout_s:g} s")
            self._pump(min(deadline - now, 0.05))


@hookimpl
def dropwatch_stages():
    yield Registration("velmex", VelmexStage, VelmexSettings,
                       "Velmex VXM stepping-motor controller (serial): XYZ stage.")

"""The G-code line protocol as Marlin, RepRapFirmware and Klipper speak it on a serial port: line
framing with numbers and XOR checksums, classifying what the printer says back, and reading the
position out of an M114 report. Pure functions; :mod:`.link` does the I/O."""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass
from typing import Iterable, Mapping


class ReplyKind(str, enum.Enum):
    OK = "ok"  # the command was processed: send the next one
    RESEND = "resend"  # Marlin "Resend: n", RRF/Repetier "rs n": the printer wants line n again
    BUSY = "busy"  # Marlin's keepalive while a long command runs: keep waiting
    PAUSED = "paused"  # keepalive while a command waits for a person (M0, M600)
    LINE_ERROR = "line_error"  # Marlin's complaint about a garbled line; a Resend follows
    ERROR = "error"  # the printer refused or failed the command (an ok may still follow)
    INFO = "info"  # anything else: echo:, temperature reports, // messages, boot banner


@dataclass(frozen=True)
class Reply:
    kind: ReplyKind
    text: str
    line: int | None = None  # RESEND: the line asked for; LINE_ERROR: the last one taken, if said


_OK = re.compile(r"^ok\b", re.IGNORECASE)  # "ok", "ok N12 P15 B3" (ADVANCED_OK), "ok T:20"
_RESEND = re.compile(r"^(?:resend|rs)\b[:\s]*N?:?\s*(\d+)", re.IGNORECASE)
_LAST_LINE = re.compile(r"last line:?\s*(\d+)", re.IGNORECASE)
# Complaints about the line, not the command. Marlin's end in "Last Line: n"; Repetier's
# ("expected line 5 got 6") and OctoPrint's virtual printer's ("Checksum mismatch") do not: these
# are the words OctoPrint's host takes as communication errors (octoprint/util/comm.py).
_LINE_ERROR_WORDS = ("last line", "line number", "linenumber", "checksum", "format error",
                     "expected line")
_POSITION_LINE = re.compile(r"^(?:ok\s+)?(?:C:\s*)?X:")  # some old firmwares prefix "ok C:"
_AXIS_WORD = re.compile(r"(?<![A-Za-z])([XYZ]):\s*(-?\d+(?:\.(\d*))?)")


def checksum(payload: str) -> int:
    """XOR of every byte of ``payload`` (``N<n> <cmd>``, everything before ``*``), as Marlin's
    ``get_serial_commands`` and RRF's ``StringParser`` compute it."""
    value = 0
    for byte in payload.encode("ascii"):
        value ^= byte
    return value


def frame(command: str, number: int | None) -> bytes:
    """One line on the wire: ``N<n> <cmd>*<cs>\\n``, or the bare command when ``number`` is
    None (line numbers off)."""
    if number is None:
        return f"{command}\n".encode("ascii")
    payload = f"N{number} {command}"
    return f"{payload}*{checksum(payload)}\n".encode("ascii")


def classify(line: str) -> Reply:
    """What one line from the printer means to a host that waits for ``ok`` after each line."""
    text = line.strip()
    low = text.lower()
    if _OK.match(text):
        return Reply(ReplyKind.OK, text)
    resend = _RESEND.match(text)
    if resend:
        return Reply(ReplyKind.RESEND, text, int(resend.group(1)))
    if low.startswith(("echo:busy:", "busy:")):
        return Reply(ReplyKind.PAUSED if "paused" in low else ReplyKind.BUSY, text)
    if low.startswith("error:") or text.startswith("!!"):  # Marlin/RRF "Error:", Klipper "!!"
        # Checksum and line-number complaints are part of the resend exchange, not a refusal.
        if any(word in low for word in _LINE_ERROR_WORDS):
            last = _LAST_LINE.search(text)
            return Reply(ReplyKind.LINE_ERROR, text, int(last.group(1)) if last else None)
        return Reply(ReplyKind.ERROR, text)
    if low.startswith("echo:unknown command"):  # Marlin does not know the command: nothing done
        return Reply(ReplyKind.ERROR, text)
    return Reply(ReplyKind.INFO, text)


def parse_position(lines: Iterable[str]) -> dict[str, tuple[float, float]] | None:
    """``{axis: (mm, resolution_mm)}`` from the first line of an M114 report that gives X, Y and
    Z, or None. Only the first value of each axis counts: Marlin goes on with ``Count X:…`` in
    steps, RRF with ``Machine …``. The resolution is half a unit of the last printed decimal
    (Marlin prints 2 decimals, RRF 3, Klipper 6)."""
    for line in lines:
        text = line.strip()
        if not _POSITION_LINE.match(text):
            continue
        found: dict[str, tuple[float, float]] = {}
        for match in _AXIS_WORD.finditer(text):
            decimals = len(match.group(3) or "")
            found.setdefault(match.group(1), (float(match.group(2)), 0.5 * 10.0 ** -decimals))
        if set(found) >= {"X", "Y", "Z"}:
            return {axis: found[axis] for axis in "XYZ"}
    return None


def reconcile(reported: Mapping[str, tuple[float, float]],
              commanded_mm: Mapping[str, float] | None) -> dict[str, float]:
    """The position to report, per axis, in mm. The commanded position when the printer's report
    agrees with it to the report's printed resolution (Marlin's two decimals are 10 µm, too
    coarse for a calibration ruler, though the firmware holds the exact target), otherwise the
    reported value: the printer is the authority when it disagrees."""
    out = {}
    for axis, (value, resolution) in reported.items():
        target = None if commanded_mm is None else commanded_mm.get(axis)
        agrees = target is not None and abs(value - target) <= resolution * 1.001 + 1e-9
        out[axis] = target if agrees else value
    return out

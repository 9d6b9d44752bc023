"""The pure protocol pieces: framing, checksums, reply classes, M114 parsing, clamping."""

import pytest

from dropwatch_plugins.gcode.protocol import (ReplyKind, checksum, classify, frame, parse_position,
                                              reconcile)
from dropwatch_plugins.gcode.templates import PRESETS, render


def test_checksums_match_published_and_hand_computed_values():
    # RepRap wiki's example line, and the handshake every OctoPrint log shows.
    assert frame("T0", 3) == b"N3 T0*57\n"
    assert frame("M110 N0", 0) == b"N0 M110 N0*125\n"
    # By hand: N 0x4E ^ 1 0x31 ^ ' ' 0x20 ^ G 0x47 ^ 9 0x39 ^ 0 0x30 = 0x11 = 17.
    assert checksum("N1 G90") == 17
    assert frame("G90", None) == b"G90\n"  # line numbers off: the bare command


@pytest.mark.parametrize("line, kind, number", [
    ("ok", ReplyKind.OK, None),
    ("ok N12 P15 B3", ReplyKind.OK, None),  # Marlin ADVANCED_OK
    ("ok T:25.00 /0.00 B:24.00 /0.00 @:0 B@:0", ReplyKind.OK, None),  # M105's answer
    ("Resend: 6", ReplyKind.RESEND, 6),
    ("rs 6", ReplyKind.RESEND, 6),  # RRF / Repetier style
    ("echo:busy: processing", ReplyKind.BUSY, None),
    ("echo:busy: paused for user", ReplyKind.PAUSED, None),
    ("echo:busy: paused for input", ReplyKind.PAUSED, None),
    ("Error:checksum mismatch, Last Line: 5", ReplyKind.LINE_ERROR, 5),
    ("Error:Line Number is not Last Line Number+1, Last Line: 5", ReplyKind.LINE_ERROR, 5),
    # OctoPrint's virtual printer and Repetier word them without "Last Line"
    ("Error: Checksum mismatch", ReplyKind.LINE_ERROR, None),
    ("Error: Missing checksum", ReplyKind.LINE_ERROR, None),
    ("Error: No Line Number with checksum, Last Line: 9", ReplyKind.LINE_ERROR, 9),
    ("Error:expected line 5 got 6", ReplyKind.LINE_ERROR, None),
    ("Error:Printer halted. kill() called!", ReplyKind.ERROR, None),
    ("Error: G10: tool 3 not found", ReplyKind.ERROR, None),
    ("!! Must home axis first: 10.000 0.000 0.000 [0.000]", ReplyKind.ERROR, None),  # Klipper
    ('echo:Unknown command: "M999"', ReplyKind.ERROR, None),
    ("echo:SD card ok", ReplyKind.INFO, None),  # holds "ok" but is not one
    (" T:25.00 /0.00 B:24.00 /0.00 @:0 B@:0", ReplyKind.INFO, None),  # auto-report
    ("// Klipper state: Ready", ReplyKind.INFO, None),
    ("start", ReplyKind.INFO, None),
])
def test_replies_are_classified(line, kind, number):
    reply = classify(line)
    assert (reply.kind, reply.line) == (kind, number)


@pytest.mark.parametrize("report, expected", [
    ("X:10.00 Y:20.00 Z:5.00 E:0.00 Count X:4000 Y:8000 Z:2000",  # Marlin
     {"X": (10.0, 0.005), "Y": (20.0, 0.005), "Z": (5.0, 0.005)}),
    ("X:10.000 Y:-20.000 Z:5.000 E:0.000 E0:-0.0 Count 800 1600 2000 Machine 10.000 -20.000 "
     "5.000 Bed comp 0.000", {"X": (10.0, 5e-4), "Y": (-20.0, 5e-4), "Z": (5.0, 5e-4)}),  # RRF
    ("X:10.000000 Y:20.000000 Z:5.000000 E:0.000000",  # Klipper
     {"X": (10.0, 5e-7), "Y": (20.0, 5e-7), "Z": (5.0, 5e-7)}),
])
def test_m114_takes_the_first_xyz_of_each_firmware(report, expected):
    got = parse_position(["echo:busy: processing", report, "ok"])
    assert got.keys() == expected.keys()
    for axis, (mm, res) in expected.items():
        assert got[axis] == pytest.approx((mm, res))


def test_m114_without_a_position_is_none():
    assert parse_position(["ok", "echo:SD card ok"]) is None


def test_reconcile_prefers_the_commanded_position_only_within_the_report_resolution():
    reported = {"X": (1.23, 0.005), "Y": (2.0, 0.005), "Z": (0.5, 0.005)}
    assert reconcile(reported, {"X": 1.2345, "Y": 2.0, "Z": 0.5}) == {"X": 1.2345, "Y": 2.0,
                                                                       "Z": 0.5}
    # Off by more than the printed resolution: the printer is believed.
    assert reconcile(reported, {"X": 1.3, "Y": 2.0, "Z": 0.5})["X"] == 1.23
    assert reconcile(reported, None) == {"X": 1.23, "Y": 2.0, "Z": 0.5}


def test_presets_render_exactly():
    values = {"cycle": 4, "tool": 1, "dx_mm": 0.003, "dy_mm": -0.002, "dz_mm": 0.0,
              "offset_x_mm": 0.0105, "offset_y_mm": -0.002, "offset_z_mm": 0.0}
    assert render(PRESETS["marlin"], values) == ["M206 X0.0105 Y-0.0020"]
    assert render(PRESETS["rrf"], values) == ["G10 P1 X0.0105 Y-0.0020"]
    # every preset is absolute, so a retry after a lost ok cannot step twice
    assert render(PRESETS["klipper"], values) == ["SET_GCODE_OFFSET X=0.0105 Y=-0.0020"]

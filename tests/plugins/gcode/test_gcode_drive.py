"""The drive-voltage part of corrections, against the Marlin emulator through a real pty and
through the core (clamped, counted and retried there). The emulated printer is a custom build
that knows M1001 (a drive-voltage command of its own)."""

import logging
import math

import pytest

from correction_harness import correction, through_core
from dropwatch.types import Event, EventKind

DRIVE = "M1001 D{d_drive_V:.3f} O{drive_offset_V:.3f}"
CLOSED_LOOP = {"corrections": True, "max_step_um": 5.0, "max_offset_um": 12.0,
               "min_interval_s": 0.0, "drive_template": DRIVE}


@pytest.fixture
def marlin(marlin):
    marlin.custom.add("M1001")
    return marlin


def sent(marlin):
    """What Marlin ran, without the link's own M110 and the core's M503 (the offset readback
    at first contact)."""
    return [c for c in marlin.executed if c not in ("M110 N0", "M503")]


def test_a_correction_sends_the_offset_line_then_exactly_the_rendered_drive_line(
        build, marlin, outbox):
    alarm = build("alarm", **CLOSED_LOOP)
    dispatcher, results, notices = through_core(outbox, alarm, [
        correction(1, dx_um=3.0, dy_um=-2.0, d_drive_V=0.25, drive_offset_V=9.0),
        correction(2, dx_um=1.0, d_drive_V=-0.125)])
    # drive_offset_V is the ledger's running sum, not the event's (9.0 above)
    assert sent(marlin) == ["M206 X0.0030 Y-0.0020", "M1001 D0.250 O0.250",
                            "M206 X0.0040 Y-0.0020", "M1001 D-0.125 O0.125"]
    assert notices == [] and [r.applied for r in results] == [True, True]
    assert dispatcher.ledger.load("printer").drive_V == pytest.approx(0.125)


def test_voltage_only_sends_no_offset_line_and_offset_only_no_drive_line(build, marlin, outbox):
    alarm = build("alarm", **CLOSED_LOOP)
    from_before_drive_steps = Event(EventKind.CORRECTION, 3, 3.0, "old", {"dy_um": 1.0})
    through_core(outbox, alarm, [correction(1, d_drive_V=0.5), correction(2, dx_um=2.0),
                                 from_before_drive_steps])
    assert sent(marlin) == ["M1001 D0.500 O0.500", "M206 X0.0020 Y0.0000",
                            "M206 X0.0020 Y0.0010"]


def test_drive_steps_and_the_running_change_are_clamped(build, marlin, outbox, caplog):
    alarm = build("alarm", **{**CLOSED_LOOP, "max_drive_step_V": 0.5, "max_drive_offset_V": 1.2})
    events = [correction(c, d_drive_V=2.0) for c in range(1, 5)]
    events.append(correction(5, d_drive_V=-2.0))  # back down is allowed, one step at a time
    dispatcher, results, _ = through_core(outbox, alarm, events)
    assert sent(marlin) == ["M1001 D0.500 O0.500", "M1001 D0.500 O1.000", "M1001 D0.200 O1.200",
                            "M1001 D-0.500 O0.700"]
    assert "max_drive_step_V 0.5" in caplog.text  # the cut is logged with its limits
    assert [r.applied for r in results] == [True, True, True, False, True]
    assert "not sent" in results[3].message and "max_drive_offset_V 1.2" in results[3].message
    assert dispatcher.ledger.load("printer").drive_V == pytest.approx(0.7)


def test_with_the_head_offset_at_its_limit_only_the_drive_line_goes(build, marlin, outbox):
    alarm = build("alarm", **CLOSED_LOOP)
    events = [correction(c, dx_um=5.0) for c in range(1, 4)]  # 5, 10, 12: at max_offset_um
    through_core(outbox, alarm, events + [correction(4, dx_um=5.0, d_drive_V=0.1)])
    assert sent(marlin)[-2:] == ["M206 X0.0120 Y0.0000", "M1001 D0.100 O0.100"]


def test_a_retry_is_resent_as_rendered_when_the_printer_skips_a_seen_seq(build, marlin, outbox,
                                                                        stall_line):
    # {seq} lets the printer's macro skip a number it has run, so a resend cannot step twice.
    alarm = build("alarm", timeout_s=0.3, **{**CLOSED_LOOP, "drive_template": DRIVE + " S{seq}"})
    stall_line("M1001 D0.300")  # its ok never comes: in doubt
    dispatcher, results, _ = through_core(outbox, alarm, [
        correction(1, dx_um=4.0, d_drive_V=0.3), correction(2, dx_um=1.0, d_drive_V=0.1)])
    assert sent(marlin) == ["M206 X0.0040 Y0.0000", "M206 X0.0040 Y0.0000",
                            "M1001 D0.300 O0.300 S1", "M206 X0.0050 Y0.0000",
                            "M1001 D0.100 O0.400 S2"]
    assert [r.applied for r in results] == [True, True]
    assert dispatcher.ledger.load("printer").drive_V == pytest.approx(0.4)


def test_a_drive_step_whose_answer_was_lost_is_parked_not_sent_twice(build, marlin, outbox,
                                                                     stall_line):
    # D{d_drive_V} adds a step: had the printer run it before its ok was lost, a resend would
    # add it twice, and this target cannot read the voltage back.
    alarm = build("alarm", timeout_s=0.3, **CLOSED_LOOP)
    stall_line("M1001 D0.300")
    dispatcher, results, notices = through_core(outbox, alarm, [
        correction(1, dx_um=4.0, d_drive_V=0.3), correction(2, dx_um=1.0, d_drive_V=0.1)])
    assert sum(b"M1001 D0.300" in r for r in marlin.received) == 1
    assert [r.applied for r in results] == [False, True]
    assert any("in doubt" in n.message for n in notices if n.kind is EventKind.PLUGIN_FAULT)
    assert dispatcher.ledger.load("printer").drive_V == pytest.approx(0.1)
    assert sent(marlin)[-1] == "M1001 D0.100 O0.100"


def test_without_drive_template_the_offset_still_goes_and_a_warning_says_so_once(
        build, marlin, outbox, caplog):
    alarm = build("alarm", **{**CLOSED_LOOP, "drive_template": None, "min_interval_s": 5.0})
    with caplog.at_level(logging.INFO):
        # nothing it can send in the first: not sent, so the second does not wait 5 s for it
        dispatcher, results, _ = through_core(outbox, alarm, [
            correction(1, d_drive_V=0.2), correction(2, dx_um=2.0, d_drive_V=0.2)])
    warnings = [r for r in caplog.records if "drive-voltage part" in r.getMessage()]
    assert len(warnings) == 1 and warnings[0].levelno == logging.WARNING
    assert sent(marlin) == ["M206 X0.0020 Y0.0000"]
    assert [r.applied for r in results] == [False, True]
    assert dispatcher.ledger.load("printer").drive_V == 0.0


def test_a_non_numeric_drive_step_is_refused_not_sent(build, marlin, outbox):
    alarm = build("alarm", **CLOSED_LOOP)
    dispatcher, results, notices = through_core(outbox, alarm, [
        correction(1, dx_um=2.0, d_drive_V="0.2"), correction(2, dx_um=2.0, d_drive_V=math.inf)])
    assert marlin.received == [] and [r.applied for r in results] == [False, False]
    assert "d_drive_V is '0.2'" in notices[0].message and "not finite" in notices[1].message
    assert len(dispatcher.outbox.parked("printer")) == 2

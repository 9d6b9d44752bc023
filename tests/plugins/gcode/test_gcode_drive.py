"""The drive-voltage part of corrections, against the Marlin emulator through a real pty. The
emulated printer is a custom build that knows M1001 (a drive-voltage command of its own)."""

import logging

import pytest

DRIVE = "M1001 D{d_drive_V:.3f} O{drive_offset_V:.3f}"
CLOSED_LOOP = {"corrections": True, "max_step_um": 5.0, "max_offset_um": 12.0,
               "min_interval_s": 10.0, "drive_template": DRIVE}


@pytest.fixture
def marlin(marlin):
    marlin.custom.add("M1001")
    return marlin


def sent(marlin):
    """What Marlin ran, without the link's own M110."""
    return [c for c in marlin.executed if c != "M110 N0"]


def test_a_correction_sends_the_offset_line_then_exactly_the_rendered_drive_line(
        build, marlin, ev, clock, caplog):
    alarm = build("alarm", clock=clock, **CLOSED_LOOP)
    alarm.deliver(ev("correction", dx_um=3.0, dy_um=-2.0, d_drive_V=0.25, drive_offset_V=9.0))
    clock.t += 10.0
    alarm.deliver(ev("correction", dx_um=1.0, d_drive_V=-0.125))
    # drive_offset_V is this target's own running sum, not the core's (9.0 above)
    assert sent(marlin) == ["M206 X0.0030 Y-0.0020", "M1001 D0.250 O0.250",
                            "M206 X0.0040 Y-0.0020", "M1001 D-0.125 O0.125"]
    assert "refused" not in caplog.text and "Unknown command" not in caplog.text


def test_voltage_only_sends_no_offset_line_and_offset_only_no_drive_line(build, marlin, ev,
                                                                          clock):
    alarm = build("alarm", clock=clock, **CLOSED_LOOP)
    alarm.deliver(ev("correction", dx_um=0.0, dy_um=0.0, dz_um=0.0, d_drive_V=0.5))
    clock.t += 10.0
    alarm.deliver(ev("correction", dx_um=2.0, dy_um=0.0, dz_um=0.0, d_drive_V=0.0))
    clock.t += 10.0
    alarm.deliver(ev("correction", dy_um=1.0))  # an event from before drive steps existed
    assert sent(marlin) == ["M1001 D0.500 O0.500", "M206 X0.0020 Y0.0000",
                            "M206 X0.0020 Y0.0010"]


def test_drive_steps_and_the_running_change_are_clamped(build, marlin, ev, clock, caplog):
    alarm = build("alarm", clock=clock, **{**CLOSED_LOOP, "min_interval_s": 0.0,
                                           "max_drive_step_V": 0.5, "max_drive_offset_V": 1.2})
    with caplog.at_level(logging.INFO):
        for _ in range(4):
            alarm.deliver(ev("correction", d_drive_V=2.0))
    assert "max_drive_step_V 0.5" in caplog.text  # the cut is logged with its limits
    assert "nothing left to send after clamping (max_drive_offset_V 1.2 reached)" in caplog.text
    alarm.deliver(ev("correction", d_drive_V=-2.0))  # back down is allowed, one step at a time
    assert sent(marlin) == ["M1001 D0.500 O0.500", "M1001 D0.500 O1.000", "M1001 D0.200 O1.200",
                            "M1001 D-0.500 O0.700"]
    assert alarm.governor.drive_offset_V == pytest.approx(0.7)


def test_with_the_head_offset_at_its_limit_only_the_drive_line_goes(build, marlin, ev, clock):
    alarm = build("alarm", clock=clock, **{**CLOSED_LOOP, "min_interval_s": 0.0})
    for _ in range(3):
        alarm.deliver(ev("correction", dx_um=5.0))  # 5, 10, 12: at max_offset_um
    alarm.deliver(ev("correction", dx_um=5.0, d_drive_V=0.1))
    assert sent(marlin)[-2:] == ["M206 X0.0120 Y0.0000", "M1001 D0.100 O0.100"]


def test_a_retried_correction_is_resent_as_rendered_and_not_counted_twice(build, marlin, ev,
                                                                          clock):
    alarm = build("alarm", clock=clock, timeout_s=0.3, **CLOSED_LOOP)
    run = marlin._execute

    def stall_after_m206(text):  # the ok of the drive line is lost on the way back
        out = run(text)
        if text.startswith("M206") and len(sent(marlin)) == 1:
            marlin.stall_next()
        return out

    marlin._execute = stall_after_m206
    event = ev("correction", dx_um=4.0, d_drive_V=0.3)
    with pytest.raises(TimeoutError, match="M1001 D0.300 O0.300"):
        alarm.deliver(event)
    clock.t += 9.0  # the core retries the same event: neither clamped nor counted again
    alarm.deliver(event)
    alarm.deliver(event)  # acknowledged now: a redelivery is not sent again
    clock.t += 10.0
    alarm.deliver(ev("correction", dx_um=1.0, d_drive_V=0.1))
    assert sent(marlin) == ["M206 X0.0040 Y0.0000", "M206 X0.0040 Y0.0000",
                            "M1001 D0.300 O0.300", "M206 X0.0050 Y0.0000", "M1001 D0.100 O0.400"]
    assert alarm.governor.drive_offset_V == pytest.approx(0.4)


def test_without_drive_template_the_offset_still_goes_and_a_warning_names_the_setting(
        build, marlin, ev, clock, caplog):
    alarm = build("alarm", clock=clock, **{**CLOSED_LOOP, "drive_template": None})
    with caplog.at_level(logging.INFO):
        alarm.deliver(ev("correction", d_drive_V=0.2))  # nothing it can send: not counted...
        clock.t += 1.0
        alarm.deliver(ev("correction", dx_um=2.0, d_drive_V=0.2))  # ...so this is not too soon
        clock.t += 10.0
        alarm.deliver(ev("correction", dx_um=1.0, d_drive_V=0.2))
    warnings = [r for r in caplog.records if "set drive_template" in r.getMessage()]
    assert len(warnings) == 1 and warnings[0].levelno == logging.WARNING
    assert sent(marlin) == ["M206 X0.0020 Y0.0000", "M206 X0.0030 Y0.0000"]
    assert alarm.governor.drive_offset_V == 0.0


def test_a_non_numeric_drive_step_drops_the_correction(build, marlin, ev, clock, caplog):
    alarm = build("alarm", clock=clock, **CLOSED_LOOP)
    alarm.deliver(ev("correction", dx_um=2.0, d_drive_V="0.2"))
    alarm.deliver(ev("correction", dx_um=2.0, d_drive_V=float("inf")))
    assert marlin.received == [] and "d_drive_V is '0.2'" in caplog.text

"""The gcode alarm and correction target against the Marlin emulator, through a real pty."""

import logging
import time

import pytest

from emulators.marlin import Marlin
from emulators.pty_peer import PtyPeer

PAUSE = {"on_event": {"out_of_tolerance": "M25"}}
OFFSETS = {"corrections": True, "max_step_um": 5.0, "max_offset_um": 12.0, "min_interval_s": 10.0}


def m206_x(marlin):
    """X of every M206 Marlin ran, µm."""
    return [round(float(c.split()[1][1:]) * 1000, 6) for c in marlin.executed
            if c.startswith("M206")]


def test_pause_template_is_sent_on_out_of_tolerance_and_other_kinds_are_ignored(build, marlin,
                                                                                 ev):
    alarm = build("alarm", **PAUSE)
    alarm.deliver(ev("missing_droplet"))  # not configured: not even a connection
    alarm.deliver(ev("correction", dx_um=3.0))  # corrections: false
    assert marlin.received == []
    alarm.deliver(ev("out_of_tolerance", cycle=7))
    assert marlin.executed == ["M110 N0", "M25"]  # no G90 or anything else: only the template


def test_only_numbers_reach_the_printer(build, marlin, ev):
    alarm = build("alarm", on_event={"detector_failure": "M117 cycle {cycle:d}\nM25"})
    alarm.deliver(ev("detector_failure", cycle=42, note="M84 ; G28 {cycle}"))
    assert marlin.executed == ["M110 N0", "M117 cycle 42", "M25"]


def test_marlin_offset_is_the_running_sum_clamped_and_rate_limited(build, marlin, ev, clock):
    alarm = build("alarm", clock=clock, **OFFSETS)
    sent_at = []
    for _ in range(41):  # a 50 µm correction proposed every second for 40 s
        n = len(marlin.executed)
        alarm.deliver(ev("correction", dx_um=50.0, dy_um=-1.0))
        if len(marlin.executed) > n:
            sent_at.append(clock.t)
        clock.t += 1.0
    assert sent_at == [1000.0, 1010.0, 1020.0, 1030.0, 1040.0]  # one per min_interval_s
    assert m206_x(marlin) == [5.0, 10.0, 12.0, 12.0, 12.0]  # max_step_um, then max_offset_um
    sent = [c for c in marlin.executed if c.startswith("M206")]
    assert sent[0] == "M206 X0.0050 Y-0.0010" and sent[-1] == "M206 X0.0120 Y-0.0050"
    assert marlin.home_offset == pytest.approx({"X": 0.012, "Y": -0.005, "Z": 0.0})
    clock.t += 10.0
    alarm.deliver(ev("correction", dx_um=50.0))  # X at its limit, nothing else: not sent
    assert len(m206_x(marlin)) == 5
    alarm.deliver(ev("correction", dx_um=-50.0))  # back down is allowed, one step at a time
    assert m206_x(marlin)[-1] == 7.0


def test_a_correction_arriving_too_soon_is_dropped_not_merged(build, marlin, ev, clock, caplog):
    alarm = build("alarm", clock=clock, **OFFSETS)
    alarm.deliver(ev("correction", dx_um=2.0))
    clock.t += 3.0
    with caplog.at_level(logging.INFO):
        alarm.deliver(ev("correction", dx_um=4.0))
    assert "not sent: 3.0 s after the previous one" in caplog.text
    clock.t += 7.0
    alarm.deliver(ev("correction", dx_um=1.0))
    assert m206_x(marlin) == [2.0, 3.0]  # the 4 µm one is gone, not added to the next


def test_a_retried_correction_is_resent_as_first_rendered_and_an_acked_one_never(build, marlin,
                                                                               ev, clock):
    alarm = build("alarm", clock=clock, timeout_s=0.3, **OFFSETS)
    first = ev("correction", dx_um=4.0)
    alarm.deliver(first)
    clock.t += 10.0
    second = ev("correction", dx_um=4.0)
    marlin.stall_next()
    with pytest.raises(TimeoutError, match="M206 X0.0080"):
        alarm.deliver(second)
    clock.t += 9.0  # the core's backoff: a retry of the same event is not a new correction
    alarm.deliver(second)
    clock.t += 10.0
    alarm.deliver(second)  # delivered twice by the core: acknowledged already, not sent again
    alarm.deliver(first)
    assert [c for c in marlin.executed if c.startswith("M206")] == ["M206 X0.0040 Y0.0000",
                                                                   "M206 X0.0080 Y0.0000"]
    assert alarm.governor.offset_um["X"] == pytest.approx(8.0)


def test_a_retry_counts_as_a_send_for_the_rate_limit(build, marlin, ev, clock):
    alarm = build("alarm", clock=clock, timeout_s=0.3, **OFFSETS)
    first = ev("correction", dx_um=4.0)
    marlin.stall_next()
    with pytest.raises(TimeoutError):
        alarm.deliver(first)
    clock.t += 9.0
    alarm.deliver(first)  # reaches the printer now
    clock.t += 2.0  # 11 s after the first attempt, but 2 s after the printer got it
    alarm.deliver(ev("correction", dx_um=4.0))
    assert m206_x(marlin) == [4.0]


def test_an_event_acknowledged_once_is_not_acted_on_again(build, marlin, ev):
    alarm = build("alarm", **PAUSE)
    event = ev("out_of_tolerance")
    alarm.deliver(event)
    alarm.deliver(event)  # the core redelivers (at least once)
    alarm.deliver(ev("out_of_tolerance"))  # a new event is
    assert marlin.executed.count("M25") == 2


def test_klipper_and_rrf_presets_are_sent_verbatim(build, marlin, ev, clock, caplog):
    klipper = build("alarm", clock=clock, flavor="klipper", **OFFSETS)
    klipper.deliver(ev("correction", dx_um=3.0, dy_um=-2.0))
    klipper.close()
    rrf = build("alarm", clock=clock, flavor="rrf", tool=1, **OFFSETS)
    rrf.deliver(ev("correction", dx_um=3.0, dy_um=-2.0))
    assert [c for c in marlin.executed if c != "M110 N0"] == [
        "SET_GCODE_OFFSET X_ADJUST=0.0030 Y_ADJUST=-0.0020", "G10 P1 X0.0030 Y-0.0020"]
    assert "refused" in caplog.text  # Marlin does not know them: logged, not retried forever


def test_busy_keepalives_extend_the_wait_for_ok(build, marlin, ev):
    alarm = build("alarm", timeout_s=0.3, on_event={"out_of_tolerance": "G4 P1000"})
    t0 = time.monotonic()
    alarm.deliver(ev("out_of_tolerance"))
    assert time.monotonic() - t0 >= 0.95 and marlin.busy_sent >= 5


def test_without_keepalives_a_long_command_times_out(build, marlin, ev):
    marlin.busy_interval_s = None
    alarm = build("alarm", timeout_s=0.3, on_event={"out_of_tolerance": "G4 P1000"})
    with pytest.raises(TimeoutError, match="G4 P1000"):
        alarm.deliver(ev("out_of_tolerance"))


def test_a_pause_for_the_user_is_sent_once_not_once_per_queued_event(build, marlin, ev, clock):
    alarm = build("alarm", clock=clock, corrections=True,
                  on_event={"missing_droplet": "M0 Droplets missing"})
    alarm.deliver(ev("missing_droplet"))  # returns on Marlin's "paused for user"
    assert marlin.paused
    alarm.deliver(ev("missing_droplet"))  # still paused: not stacked up behind the first
    with pytest.raises(TimeoutError, match="waits for the user"):
        alarm.deliver(ev("correction", dx_um=1.0))  # kept by the core until the user resumes
    marlin.resume()
    deadline = time.monotonic() + 2.0
    while alarm._link.paused_by() is not None and time.monotonic() < deadline:
        time.sleep(0.01)  # until M0's late ok has come in
    alarm.deliver(ev("missing_droplet"))
    assert [c for c in marlin.executed if c.startswith("M0")] == ["M0 Droplets missing"] * 2
    marlin.resume()


def test_hangup_raises_connection_error_and_the_next_deliver_reconnects(build, marlin, peer,
                                                                        ev):
    alarm = build("alarm", **PAUSE)
    alarm.deliver(ev("out_of_tolerance"))
    peer.hangup()
    with pytest.raises(ConnectionError):
        alarm.deliver(ev("out_of_tolerance"))
    with pytest.raises(ConnectionError):  # still unplugged: the port cannot be opened
        alarm.deliver(ev("out_of_tolerance"))
    peer.reopen()
    alarm.deliver(ev("out_of_tolerance"))
    assert marlin.executed == ["M110 N0", "M25", "M110 N0", "M25"]


def test_stage_and_alarm_on_one_port_share_the_link(build, marlin, ev):
    stage = build("stage")
    alarm = build("alarm", **PAUSE)
    stage.move_to(1000.0, 0.0, 0.0)
    alarm.deliver(ev("out_of_tolerance"))
    assert marlin.executed == ["M110 N0", "G90", "G1 X1.0000 Y0.0000 Z0.0000 F600", "M25"]
    with pytest.raises(ValueError, match="must agree"):
        build("alarm", baudrate=9600)


def test_a_corrupted_template_line_is_resent(build, marlin, ev):
    alarm = build("alarm", **PAUSE)
    alarm.deliver(ev("out_of_tolerance"))
    marlin.corrupt_next()
    alarm.deliver(ev("out_of_tolerance"))
    assert marlin.line_errors == ["checksum mismatch"] and marlin.executed.count("M25") == 2


def test_line_numbers_off_sends_bare_commands(tmp_path, registry, context, ev):
    marlin = Marlin()
    with PtyPeer(marlin, link=tmp_path / "ttyBARE") as peer:
        reg = registry.get("alarm", "gcode")
        alarm = reg.factory(reg.settings(port=peer.port, connect_delay_s=0, line_numbers=False,
                                         **PAUSE), context)
        alarm.deliver(ev("out_of_tolerance"))
        alarm.close()
    assert marlin.received == [b"M110 N0", b"M25"]


def test_the_process_event_kinds_send_their_templates(build, marlin, ev):
    alarm = build("alarm", on_event={"nozzle_fault": "M25", "process_drift": "M117 drift {cycle}"})
    alarm.deliver(ev("process_drift", cycle=12))
    alarm.deliver(ev("correction_limit"))  # not configured: ignored
    alarm.deliver(ev("nozzle_fault"))
    assert marlin.executed == ["M110 N0", "M117 drift 12", "M25"]

"""The gcode alarm and correction target against the Marlin emulator, through a real pty;
corrections go through the core (its outbox, ledger and delivery thread), as in a run."""

import threading
import time

import pytest

from correction_harness import correction, through_core
from dropwatch.types import Event, EventKind
from emulators.marlin import Marlin
from emulators.pty_peer import PtyPeer

PAUSE = {"on_event": {"out_of_tolerance": "M25"}}
OFFSETS = {"corrections": True, "max_step_um": 5.0, "max_offset_um": 12.0, "min_interval_s": 0.0}


def m206(marlin):
    """Every M206 Marlin ran."""
    return [c for c in marlin.executed if c.startswith("M206")]


def m206_times(marlin):
    """When Marlin got each M206 it ran (monotonic s)."""
    return [t for c, t in zip(marlin.executed, marlin.executed_at) if c.startswith("M206")]


def news(kind, cycle=1):
    return Event(kind, cycle, float(cycle), kind.value, {})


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


def test_marlin_offset_is_the_running_sum_clamped_by_the_core(build, marlin, outbox):
    alarm = build("alarm", **OFFSETS)
    events = [correction(c, dx_um=50.0, dy_um=-1.0) for c in range(1, 6)]
    events += [correction(6, dx_um=50.0), correction(7, dx_um=-50.0)]
    dispatcher, results, _ = through_core(outbox, alarm, events)
    # max_step_um, then max_offset_um; X at its limit and nothing else: not sent; back down
    # one step at a time
    assert m206(marlin) == ["M206 X0.0050 Y-0.0010", "M206 X0.0100 Y-0.0020",
                            "M206 X0.0120 Y-0.0030", "M206 X0.0120 Y-0.0040",
                            "M206 X0.0120 Y-0.0050", "M206 X0.0070 Y-0.0050"]
    assert [r.applied for r in results] == [True] * 5 + [False, True]
    assert marlin.home_offset == pytest.approx({"X": 0.007, "Y": -0.005, "Z": 0.0})
    assert dispatcher.ledger.load("printer").total_um == pytest.approx((7.0, -5.0, 0.0))


def test_a_correction_arriving_too_soon_waits_and_is_applied_whole(build, marlin, outbox):
    # It used to be dropped; the process now waits for its outcome, so it is held, not lost.
    alarm = build("alarm", **{**OFFSETS, "min_interval_s": 0.3})
    _, results, _ = through_core(outbox, alarm, [correction(1, dx_um=2.0),
                                                 correction(2, dx_um=4.0)])
    assert m206(marlin) == ["M206 X0.0020 Y0.0000", "M206 X0.0060 Y0.0000"]  # whole, not merged
    first, second = m206_times(marlin)
    assert second - first >= 0.3
    assert [r.applied for r in results] == [True, True]


def test_a_retried_correction_is_resent_unchanged_and_an_applied_one_never(build, marlin,
                                                                          outbox, stall_line):
    alarm = build("alarm", timeout_s=0.3, **OFFSETS)
    stall_line("M206 X0.0080")  # the second correction's ok never comes: in doubt
    dispatcher, results, notices = through_core(outbox, alarm, [correction(1, dx_um=4.0),
                                                                correction(2, dx_um=4.0)])
    # M206 is absolute, so the retry is the same line: harmless had the first one arrived
    wire = [r.split(b" ", 1)[1].split(b"*")[0] for r in marlin.received if b"M206" in r]
    assert wire == [b"M206 X0.0040 Y0.0000", b"M206 X0.0080 Y0.0000", b"M206 X0.0080 Y0.0000"]
    assert [r.applied for r in results] == [True, True]
    assert [n.kind for n in notices] == [EventKind.LINK_LOST]
    through_core(outbox, alarm, [])  # the next run: what was confirmed is never sent again
    assert len(m206(marlin)) == 2
    assert dispatcher.ledger.load("printer").total_um[0] == pytest.approx(8.0)


def test_a_retry_counts_as_a_send_for_the_rate_limit(build, marlin, outbox, stall_line):
    alarm = build("alarm", timeout_s=0.3, **{**OFFSETS, "min_interval_s": 0.3})
    stall_line("M206 X0.0040")  # the first attempt times out (0.3 s); the retry arrives
    through_core(outbox, alarm, [correction(1, dx_um=4.0), correction(2, dx_um=1.0)])
    assert m206(marlin) == ["M206 X0.0040 Y0.0000", "M206 X0.0050 Y0.0000"]
    retry, second = m206_times(marlin)
    assert second - retry >= 0.3  # the interval counts from the retry, not the first attempt


def test_after_a_restart_the_marlin_offset_goes_on_from_the_ledger(build, marlin, outbox):
    # M206 is absolute: starting again from base_offset_um would jump the head back 5 µm.
    first = build("alarm", **OFFSETS)
    through_core(outbox, first, [correction(1, dx_um=3.0), correction(2, dx_um=2.0)])
    first.close()
    second = build("alarm", **OFFSETS)  # dropwatch restarted; the printer kept its offset
    dispatcher, results, _ = through_core(outbox, second, [correction(3, dx_um=1.0)])
    assert m206(marlin) == ["M206 X0.0030 Y0.0000", "M206 X0.0050 Y0.0000",
                            "M206 X0.0060 Y0.0000"]
    assert marlin.home_offset["X"] == pytest.approx(0.006) and results[0].applied
    assert dispatcher.ledger.load("printer").total_um[0] == pytest.approx(6.0)


@pytest.mark.parametrize("answer", ["Error:Printer halted. kill() called!",
                                    'echo:Unknown command: "M206 X0.0030 Y0.0000"'])
def test_a_correction_the_printer_refuses_is_parked_and_not_counted(build, marlin, outbox,
                                                                    answer):
    alarm = build("alarm", **OFFSETS)
    marlin.errors["M206 X0.0030"] = answer
    dispatcher, results, notices = through_core(outbox, alarm, [correction(1, dx_um=3.0),
                                                                correction(2, dx_um=1.0)])
    # refused at once (not retried), and the next is planned from the unchanged total
    assert m206(marlin) == ["M206 X0.0030 Y0.0000", "M206 X0.0010 Y0.0000"]
    assert [r.applied for r in results] == [False, True]
    [fault] = notices
    assert fault.kind is EventKind.PLUGIN_FAULT
    assert "'M206 X0.0030 Y0.0000'" in fault.message and answer in fault.message
    assert dispatcher.ledger.load("printer").total_um == pytest.approx((1.0, 0.0, 0.0))
    [(_, reason)] = dispatcher.outbox.parked("printer")
    assert reason.startswith("refused")


def test_a_pause_the_printer_refuses_is_parked_not_counted_delivered(build, marlin, outbox):
    alarm = build("alarm", **PAUSE)
    marlin.errors["M25"] = "Error:Printer halted. kill() called!"  # then ok, as Marlin does
    dispatcher, _, notices = through_core(outbox, alarm, [news(EventKind.OUT_OF_TOLERANCE)])
    assert marlin.executed == ["M110 N0", "M25"]  # once: a refusal is not retried
    stats = dispatcher.workers[0].stats
    assert (stats.delivered, stats.parked) == (0, 1)
    [fault] = notices
    assert fault.kind is EventKind.PLUGIN_FAULT
    assert "'M25'" in fault.message and "Printer halted. kill() called!" in fault.message
    assert len(dispatcher.outbox.parked("printer")) == 1


def test_an_event_acknowledged_once_is_not_acted_on_again(build, marlin, ev):
    alarm = build("alarm", **PAUSE)
    event = ev("out_of_tolerance")
    alarm.deliver(event)
    alarm.deliver(event)  # the core redelivers (at least once)
    alarm.deliver(ev("out_of_tolerance"))  # a new event is
    assert marlin.executed.count("M25") == 2


def test_klipper_and_rrf_presets_are_sent_verbatim(build, marlin, outbox):
    klipper = build("alarm", flavor="klipper", **OFFSETS)
    _, k_results, k_notices = through_core(outbox, klipper, [correction(dx_um=3.0, dy_um=-2.0)],
                                           name="klipper")
    klipper.close()
    rrf = build("alarm", flavor="rrf", tool=1, **OFFSETS)
    _, r_results, r_notices = through_core(outbox, rrf, [correction(dx_um=3.0, dy_um=-2.0)],
                                           name="rrf")
    # RRF is asked for its tool offset first (G10 P1, the readback); Klipper over serial cannot
    # report it
    assert [c for c in marlin.executed if c != "M110 N0"] == [
        "SET_GCODE_OFFSET X=0.0030 Y=-0.0020", "G10 P1", "G10 P1 X0.0030 Y-0.0020"]
    # Marlin does not know them: refused at once (parked, said), not retried forever
    assert [r.applied for r in k_results + r_results] == [False, False]
    assert [n.kind for n in k_notices + r_notices] == [EventKind.PLUGIN_FAULT] * 2
    assert all("Unknown command" in n.message for n in k_notices + r_notices)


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


def test_a_pause_for_the_user_is_sent_once_not_once_per_queued_event(build, marlin, outbox):
    alarm = build("alarm", corrections=True, min_interval_s=0.0,
                  on_event={"missing_droplet": "M0 Droplets missing"})
    resumed = []

    def operator():  # presses the knob a while after the printer stopped
        deadline = time.monotonic() + 5.0
        while not marlin.paused and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
        resumed.append(time.monotonic())
        marlin.resume()

    knob = threading.Thread(target=operator, daemon=True)
    knob.start()
    missing = news(EventKind.MISSING_DROPLET)
    _, results, notices = through_core(outbox, alarm, [missing, missing,
                                                       correction(2, dx_um=1.0)])
    knob.join()
    # the second pause is not stacked behind the first; the correction waits for the user
    assert [c for c in marlin.executed if c.startswith("M0")] == ["M0 Droplets missing"]
    [m206_at] = m206_times(marlin)
    assert m206_at >= resumed[0] and results[0].applied
    assert EventKind.LINK_LOST in [n.kind for n in notices]
    through_core(outbox, alarm, [missing])  # resumed: a new pause is sent again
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

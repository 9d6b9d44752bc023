"""Corrections through the core: applied exactly once, counted only when confirmed, across link
errors, refusals and restarts (issue 14 cases 1–4). The printer here is an in-process double
whose answers the tests script; the real printers' targets have their own tests."""

import sqlite3
import threading
import time

import pytest

from correction_harness import FAST, correction, through_core
from dropwatch.monitor.alarm_delivery import Dispatcher
from dropwatch.types import CorrectionSpec, Event, EventKind, OffsetReading, TargetRefused


class Printer:
    """Applies commands to its offset. ``lose_answers``: that many applied commands time out
    afterwards (the answer lost on the way back); ``refuse``: seqs it refuses."""

    def __init__(self, mode="absolute", readback=True, lose_answers=0, refuse=(), offset=None,
                 **spec):
        self.correction_spec = CorrectionSpec(mode=mode, **{"max_step_um": 5.0, **spec})
        self.offset = list(offset or (0.0, 0.0, 0.0))
        self.lose_answers, self.refuse = lose_answers, set(refuse)
        self.sent, self.applied_at = [], []
        if not readback:
            self.read_offset = None

    def deliver(self, event):
        pass

    def apply_correction(self, command):
        self.sent.append(command)
        if command.seq in self.refuse:
            raise TargetRefused(f"Error: no offset {command.seq}")
        if self.correction_spec.mode == "absolute":
            self.offset = list(command.offset_um)
        else:
            self.offset = [o + d for o, d in zip(self.offset, command.step_um)]
        self.applied_at.append(time.monotonic())
        if self.lose_answers:
            self.lose_answers -= 1
            raise TimeoutError("no ok within 2 s")

    def read_offset(self):
        return OffsetReading(tuple(self.offset), 0.0)

    def close(self):
        pass


def steps(*dx_um):
    return [correction(i + 1, dx_um=dx) for i, dx in enumerate(dx_um)]


def test_absolute_corrections_add_up_and_a_restart_goes_on_from_the_total(tmp_path):
    """Case 1: after 3 + 2 µm, a restarted dropwatch's next 1 µm step sends 6 µm, not 1."""
    outbox = tmp_path / "o.sqlite"
    printer = Printer(readback=False)
    _, results, _ = through_core(outbox, printer, steps(3.0, 2.0))
    assert [r.applied for r in results] == [True, True] and printer.offset[0] == 5.0
    again = Printer(readback=False, offset=printer.offset)  # the same printer, a new run
    d, results, _ = through_core(outbox, again, steps(1.0))
    assert again.sent[0].offset_um[0] == pytest.approx(6.0) and again.sent[0].seq == 3
    assert results[0].total_um[0] == pytest.approx(6.0) and again.offset[0] == 6.0
    assert d.ledger.load("printer").last_seq == 3


def test_a_relative_step_whose_answer_was_lost_is_read_back_not_applied_twice(tmp_path):
    """Case 2: the printer executed the step but its answer was lost; the retry reads the
    offset back, finds the step applied and confirms it without sending it again."""
    printer = Printer(mode="relative", lose_answers=1)
    d, results, _ = through_core(tmp_path / "o.sqlite", printer, steps(2.0, 1.0))
    assert printer.offset[0] == pytest.approx(3.0)  # 2 + 1, never 2 + 2 + 1
    assert [c.seq for c in printer.sent] == [1, 2]
    assert [r.applied for r in results] == [True, True]
    assert d.workers[0].stats.failures == 1


def test_a_relative_step_in_doubt_without_readback_is_parked_never_sent_twice(tmp_path):
    printer = Printer(mode="relative", readback=False, lose_answers=1)
    d, results, notices = through_core(tmp_path / "o.sqlite", printer, steps(2.0, 1.0))
    assert len(printer.sent) == 2 and printer.sent[1].seq == 2  # the next one goes
    assert [r.applied for r in results] == [False, True]
    faults = [n.message for n in notices if n.kind is EventKind.PLUGIN_FAULT]
    assert any("in doubt" in m and "not sent again" in m for m in faults)
    # counted only what was confirmed: the ledger does not claim the step in doubt
    assert d.ledger.load("printer").total_um[0] == pytest.approx(1.0)


def test_an_absolute_step_whose_answer_was_lost_is_sent_again_unchanged(tmp_path):
    printer = Printer(mode="absolute", readback=False, lose_answers=1)
    _, results, _ = through_core(tmp_path / "o.sqlite", printer, steps(2.0))
    assert [c.offset_um[0] for c in printer.sent] == [2.0, 2.0]
    assert [c.seq for c in printer.sent] == [1, 1] and results[0].applied


def test_a_refused_correction_is_parked_not_counted_and_the_next_goes_on(tmp_path):
    """Case 3: the printer refused step 1: nothing counted, a plugin_fault names it, and the
    next correction starts from the unchanged total."""
    printer = Printer(refuse={1}, readback=False)
    d, results, notices = through_core(tmp_path / "o.sqlite", printer, steps(3.0, 1.0))
    assert [r.applied for r in results] == [False, True]
    assert results[0].total_um[0] == 0.0 and results[1].total_um[0] == pytest.approx(1.0)
    assert printer.sent[1].offset_um[0] == pytest.approx(1.0)  # not 4
    assert any("refused" in n.message and "no offset 1" in n.message for n in notices)
    assert [reason.split(":")[0] for _, reason in d.outbox.parked("printer")] == ["refused"]
    assert d.workers[0].stats.failures == 1  # refused once, not retried


def test_the_interval_makes_a_correction_wait_never_drops_it(tmp_path):
    """Case 3: a target's min_interval_s delays the second step; both are applied."""
    printer = Printer(readback=False, min_interval_s=0.3)
    _, results, _ = through_core(tmp_path / "o.sqlite", printer, steps(1.0, 1.0))
    assert [r.applied for r in results] == [True, True] and printer.offset[0] == 2.0
    assert printer.applied_at[1] - printer.applied_at[0] >= 0.3


def test_steps_are_clamped_by_the_target_limits_around_the_confirmed_total(tmp_path):
    printer = Printer(readback=False, max_step_um=2.0, max_offset_um=3.0)
    _, results, _ = through_core(tmp_path / "o.sqlite", printer, steps(5.0, 5.0, 5.0))
    assert [c.step_um[0] for c in printer.sent] == [2.0, 1.0]  # the third: nothing left
    assert [r.applied for r in results] == [True, True, False]
    assert results[-1].total_um[0] == 3.0 and "max_offset_um 3" in results[-1].message


def test_a_new_ledger_takes_the_printer_offset_as_its_base(tmp_path):
    printer = Printer(offset=(40.0, -7.0, 0.0))
    d, results, _ = through_core(tmp_path / "o.sqlite", printer, steps(1.0))
    assert printer.sent[0].offset_um == pytest.approx((41.0, -7.0, 0.0))
    assert d.ledger.load("printer").base_um == (40.0, -7.0, 0.0)
    assert results[0].total_um == pytest.approx((1.0, 0.0, 0.0))


def test_when_the_printer_disagrees_with_the_ledger_the_printer_wins_and_says_so(tmp_path):
    outbox = tmp_path / "o.sqlite"
    through_core(outbox, Printer(), steps(3.0))
    rebooted = Printer(offset=(0.0, 0.0, 0.0))  # the printer lost its offset meanwhile
    _, results, notices = through_core(outbox, rebooted, steps(1.0))
    assert rebooted.sent[0].offset_um[0] == pytest.approx(1.0)  # one step from what it holds
    assert results[0].total_um[0] == pytest.approx(1.0)
    assert any("is not the" in n.message for n in notices if n.kind is EventKind.PLUGIN_FAULT)


class Down:
    """An alarm-only target whose link is down for the whole test."""

    def __init__(self):
        self.attempts = 0

    def deliver(self, event):
        self.attempts += 1
        raise ConnectionError("PLC unreachable")

    def close(self):
        pass


def test_a_target_that_takes_no_corrections_never_holds_the_loop(tmp_path):
    """Case 4: an alarm-only PLC that is down does not count corrections in flight."""
    printer, plc = Printer(readback=False), Down()
    d = Dispatcher([("plc", plc), ("printer", printer)], tmp_path / "o.sqlite", FAST)
    d.submit(steps(1.0))
    deadline = time.monotonic() + 5
    while d.corrections_in_flight() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert d.corrections_in_flight() == 0 and printer.offset[0] == 1.0 and plc.attempts >= 1
    d.policy = FAST.__class__(drain_timeout_s=0.1)
    for w in d.workers:
        w.policy = d.policy
    d.close()


def _raw_row(outbox, text, target="printer"):
    db = sqlite3.connect(outbox)
    with db:
        db.execute("INSERT INTO outbox (target, event, queued_s) VALUES (?, ?, ?)",
                   (target, text, time.time()))
    db.close()


@pytest.mark.parametrize("raw, why", [
    ("{not json", "unreadable row"),
    ('{"kind": "from_a_newer_version", "cycle": 1, "t_s": 0, "message": "x"}',
     "from_a_newer_version")])
def test_a_row_this_version_cannot_read_is_parked_and_delivery_goes_on(tmp_path, raw, why):
    """Case 6: a row that is not JSON, or of an event kind this version does not know, is
    parked with a plugin_fault naming it; the events behind it are delivered."""
    outbox = tmp_path / "o.sqlite"
    through_core(outbox, Printer(), [])  # creates the outbox
    _raw_row(outbox, raw)
    got = []

    class Log(Printer):
        def deliver(self, event):
            got.append(event.message)

    ok = Event(EventKind.OUT_OF_TOLERANCE, 2, 2.0, "after the bad row")
    d, _, notices = through_core(outbox, Log(), [ok])
    assert got == ["after the bad row"]
    faults = [n.message for n in notices if n.kind is EventKind.PLUGIN_FAULT]
    assert len(faults) == 1 and why in faults[0] and "parked" in faults[0]
    assert d.outbox.pending("printer") == 0 and len(d.outbox.parked("printer")) == 1


def test_a_locked_outbox_costs_the_loop_milliseconds_and_alarms_go_from_memory(tmp_path):
    """Case 5: another program holds the outbox's write lock: submitting does not wait 30 s,
    a storage_fault says so, and the alarm is delivered from memory."""
    outbox = tmp_path / "o.sqlite"
    got = []

    class Log(Printer):
        def deliver(self, event):
            got.append(event.kind)

    d = Dispatcher([("log", Log())], outbox, FAST)
    blocker = sqlite3.connect(outbox, isolation_level=None)
    blocker.execute("BEGIN EXCLUSIVE")
    try:
        t0 = time.monotonic()
        extra = d.submit([Event(EventKind.OUT_OF_TOLERANCE, 1, 1.0, "off")])
        took_s = time.monotonic() - t0
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        blocker.execute("ROLLBACK")
        blocker.close()
    assert took_s < 0.2
    assert [e.kind for e in extra] == [EventKind.STORAGE_FAULT]
    assert "cannot be written" in extra[0].message and extra[0].details["store"] == "outbox"
    assert got == [EventKind.OUT_OF_TOLERANCE]
    # as the loop does: delivery's own news go out with the next batch, to every target
    back = d.submit(extra + [Event(EventKind.MISSING_DROPLET, 2, 2.0, "later")])
    assert [e.kind for e in back] == [EventKind.STORAGE_FAULT] and "again" in back[0].message
    d.close()
    assert got == [EventKind.OUT_OF_TOLERANCE, EventKind.STORAGE_FAULT, EventKind.MISSING_DROPLET]


def test_a_delivery_thread_survives_an_outbox_that_fails_under_it(tmp_path):
    outbox = tmp_path / "o.sqlite"
    got = []

    class Log(Printer):
        def deliver(self, event):
            got.append(event.message)

    d = Dispatcher([("log", Log())], outbox, FAST)
    blocker = sqlite3.connect(outbox, isolation_level=None, timeout=0)
    blocker.execute("BEGIN EXCLUSIVE")  # the delivery thread's reads fail for a while
    time.sleep(1.5)
    blocker.execute("ROLLBACK")
    blocker.close()
    d.submit([Event(EventKind.OUT_OF_TOLERANCE, 1, 1.0, "after")])
    d.close()
    assert got == ["after"] and all(w._thread.is_alive() is False for w in d.workers)


def test_the_worker_threads_are_not_the_loop(tmp_path):
    d = Dispatcher([("p", Printer())], tmp_path / "o.sqlite", FAST)
    assert all(w._thread is not threading.current_thread() for w in d.workers)
    d.close()

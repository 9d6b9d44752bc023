"""modbus_client against an independent Modbus TCP server (pyModbusTCP) standing in for a PLC."""

from __future__ import annotations

import socket
import struct
import time

import pytest
from pydantic import ValidationError
from pyModbusTCP.server import DataBank, ModbusServer

from dropwatch.types import CorrectionCommand, EventKind, TargetRefused
from dropwatch_plugins.modbus.client import ModbusClientAlarm, ModbusClientSettings
from correction_harness import through_core

MAP = {"sequence": 100, "kind": 101, "cycle": 102, "correction_dx_um": 104,
       "correction_dy_um": 106, "correction_dz_um": 108}
COILS = {"out_of_tolerance": 0, "missing_droplet": 1, "camera_fault": 1}


class Recording(DataBank):
    """A data bank that also records the order in which the client changed things."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.changes = []

    def on_coils_change(self, address, from_value, to_value, srv_info):
        self.changes.append(("coil", address, to_value))

    def on_holding_registers_change(self, address, from_value, to_value, srv_info):
        self.changes.append(("hr", address, to_value))


class Plc:
    """A pyModbusTCP server on loopback that the test can stop and restart on one port."""

    def __init__(self, port, **bank):
        self.port, self.bank_args, self.server = port, bank, None

    def start(self):
        self.bank = Recording(**self.bank_args)  # a restarted PLC has lost its state
        self.server = ModbusServer("127.0.0.1", self.port, no_block=True, data_bank=self.bank)
        self.server.start()

    def stop(self):
        self.server.stop()
        deadline = time.monotonic() + 5
        while self.server.is_run:  # its serving thread clears this once it has really ended
            assert time.monotonic() < deadline
            time.sleep(0.01)

    def regs(self, address, count):
        return self.bank.get_holding_registers(address, count)


@pytest.fixture
def plc(free_port):
    plc = Plc(free_port)
    plc.start()
    yield plc
    if plc.server.is_run:
        plc.server.stop()


@pytest.fixture
def alarm():
    made = []

    def make(port, **settings):
        a = ModbusClientAlarm(ModbusClientSettings(
            **{"host": "127.0.0.1", "port": port, "timeout_s": 0.5, **settings}))
        made.append(a)
        return a

    yield make
    for a in made:
        a.close()


def send(a, event):
    """As the core does: a correction to a PLC that takes them as a planned command (its id the
    event's, so a redelivery is the same command), anything else to deliver."""
    if event.kind is EventKind.CORRECTION and a.correction_spec is not None:
        d = event.details
        step = (d.get("dx_um", 0.0), d.get("dy_um", 0.0), d.get("dz_um", 0.0))
        seq = abs(hash(d.get("event_id"))) % 10_000
        a.apply_correction(CorrectionCommand(seq, "0", event.cycle, d.get("event_id"), step,
                                             step, d.get("d_drive_V", 0.0)))
    else:
        a.deliver(event)


def f32(words, word_order):
    hi, lo = words if word_order == "big" else words[::-1]
    return struct.unpack(">f", struct.pack(">HH", hi, lo))[0]


def u32(words, word_order):
    hi, lo = words if word_order == "big" else words[::-1]
    return hi << 16 | lo


@pytest.mark.parametrize("word_order", ["big", "little"])
def test_the_plc_sees_exactly_the_configured_coils_and_registers(plc, alarm, make_event,
                                                                  word_order):
    a = alarm(plc.port, coils=COILS, registers=MAP, word_order=word_order)
    a.deliver(make_event("out_of_tolerance", 70000, event_id="e1"))
    assert plc.bank.get_coils(0, 4) == [True, False, False, False]
    assert plc.regs(100, 4) == [1, 1] + ([1, 70000 - 65536] if word_order == "big"
                                         else [70000 - 65536, 1])
    send(a, make_event("correction", 70001, event_id="e2", dx_um=1.5, dy_um=-2.25,
                         dz_um=0.125))
    regs = plc.regs(100, 10)
    assert regs[0] == 2 and regs[1] == 8  # sequence, kind (correction is bit 7 → 8)
    assert u32(regs[2:4], word_order) == 70001
    assert [f32(regs[i:i + 2], word_order) for i in (4, 6, 8)] == [1.5, -2.25, 0.125]
    assert plc.bank.get_coils(0, 4) == [True, False, False, False]  # correction has no coil
    a.deliver(make_event("camera_fault", 3, event_id="e3"))
    assert plc.bank.get_coils(0, 4) == [True, True, False, False]
    assert plc.regs(100, 2) == [3, 4]
    # nothing outside the map was touched
    assert plc.regs(0, 100) == [0] * 100 and plc.regs(110, 100) == [0] * 100
    assert plc.bank.get_coils(2, 200) == [False] * 200


def test_sequence_is_written_last_and_corrections_in_one_request(plc, alarm, make_event):
    a = alarm(plc.port, coils=COILS, registers=MAP)
    send(a, make_event("correction", 9, event_id="c", dx_um=1.0, dy_um=2.0, dz_um=3.0))
    assert plc.bank.changes[-1] == ("hr", 100, 1)
    assert {c[1] for c in plc.bank.changes[:-1]} == {101, 103, 104, 106, 108}


def test_a_redelivered_event_keeps_its_sequence_number(plc, alarm, make_event):
    a = alarm(plc.port, registers=MAP)
    for _ in range(3):
        a.deliver(make_event("missing_droplet", event_id="same"))
    assert plc.regs(100, 2) == [1, 2]
    a.deliver(make_event("missing_droplet", event_id="next"))
    assert plc.regs(100, 1) == [2]


def test_the_count_resumes_from_what_the_plc_holds(plc, alarm, make_event):
    plc.bank.set_holding_registers(100, [41])  # left there by an earlier run of dropwatch
    alarm(plc.port, registers=MAP).deliver(make_event("out_of_tolerance", event_id="x"))
    assert plc.regs(100, 1) == [42]


def test_kinds_not_configured_are_ignored(plc, alarm, make_event):
    a = alarm(plc.port, coils=COILS, registers=MAP, events=["out_of_tolerance"])
    a.deliver(make_event("missing_droplet", event_id="m"))
    assert plc.bank.changes == []


def test_a_lost_plc_raises_connection_error_and_the_next_deliver_reconnects(plc, alarm,
                                                                          make_event):
    a = alarm(plc.port, coils=COILS, registers=MAP)
    a.deliver(make_event("out_of_tolerance", 1, event_id="e1"))
    plc.stop()
    lost = make_event("missing_droplet", 2, event_id="e2")
    t0 = time.monotonic()
    with pytest.raises(ConnectionError):
        a.deliver(lost)  # the old connection is dead
    with pytest.raises(ConnectionError, match="cannot connect"):
        a.deliver(lost)  # and nobody listens
    assert time.monotonic() - t0 < 3  # every wait is bounded by timeout_s
    plc.start()  # same port, empty memory
    a.deliver(lost)
    assert plc.bank.get_coils(0, 3) == [False, True, False]
    assert plc.regs(100, 4) == [2, 2, 0, 2]  # sequence 2: the PLC sees a new event
    assert plc.bank.changes[-1] == ("hr", 100, 2)


def test_an_unreachable_plc_fails_within_the_timeout(alarm, free_port, make_event):
    a = alarm(free_port)
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match="cannot connect"):
        a.deliver(make_event("out_of_tolerance"))
    assert time.monotonic() - t0 < 2


def test_a_plc_that_never_answers_fails_within_the_timeout(alarm, make_event):
    with socket.socket() as mute:  # accepts connections (the kernel does) but never replies
        mute.bind(("127.0.0.1", 0))
        mute.listen()
        a = alarm(mute.getsockname()[1], coils=COILS, timeout_s=0.3)
        t0 = time.monotonic()
        with pytest.raises(ConnectionError):
            a.deliver(make_event("out_of_tolerance"))
        assert time.monotonic() - t0 < 2


def test_a_refused_write_is_a_refusal_naming_it_not_a_link_error(free_port, alarm, make_event):
    plc = Plc(free_port, h_regs_size=50)  # the PLC has no register 100
    plc.start()
    try:
        with pytest.raises(TargetRefused, match="exception 2") as refused:
            alarm(plc.port, registers=MAP).deliver(make_event("out_of_tolerance"))
        assert not isinstance(refused.value, OSError)  # an OSError would be retried forever
    finally:
        plc.stop()


def test_through_the_core_an_exception_reply_is_parked_at_once_and_the_rest_delivered(
        free_port, alarm, make_event, tmp_path):
    """Issue 14 case 4: a wrong register address is the PLC's refusal, not a lost link: the
    event is parked with a plugin_fault after one try, and the next events still go."""
    plc = Plc(free_port, h_regs_size=50)
    plc.start()
    try:
        bad = alarm(plc.port, registers={"sequence": 100})  # beyond the PLC's 50 registers
        d, _, notices = through_core(tmp_path / "o.sqlite", bad,
                                     [make_event("out_of_tolerance", i) for i in range(3)],
                                     name="plc")
    finally:
        plc.stop()
    worker = d.workers[0]
    assert worker.stats.parked == 3 and worker.stats.failures == 3  # one try each
    assert worker.stats.link_up and d.outbox.pending("plc") == 0
    faults = [n for n in notices if n.kind is EventKind.PLUGIN_FAULT]
    assert len(faults) == 3 and "exception 2" in faults[0].message


@pytest.mark.parametrize("registers", [{"cycle": 10, "kind": 11}, {"correction_dx_um": 65535}])
def test_settings_reject_overlapping_registers(registers):
    with pytest.raises(ValidationError):
        ModbusClientSettings(host="plc", registers=registers)


def test_settings_reject_unknown_names_and_kinds():
    with pytest.raises(ValidationError):
        ModbusClientSettings(host="plc", registers={"speed": 3})
    with pytest.raises(ValidationError):
        ModbusClientSettings(host="plc", coils={"on_fire": 3})


def test_a_correction_writes_its_drive_step_and_the_new_kinds_their_numbers(plc, alarm,
                                                                           make_event):
    a = alarm(plc.port, registers={**MAP, "correction_d_drive_V": 110})
    send(a, make_event("correction", 3, event_id="c1", dx_um=1.0, d_drive_V=-0.25))
    regs = plc.regs(100, 12)
    assert regs[:2] == [1, 8] and f32(regs[10:12], "big") == -0.25
    assert [f32(regs[i:i + 2], "big") for i in (4, 6, 8)] == [1.0, 0.0, 0.0]
    assert plc.bank.changes[-1] == ("hr", 100, 1)  # sequence last, after the drive step
    send(a, make_event("correction", 4, event_id="c2", dx_um=1.0))  # no drive part: 0 V
    assert plc.regs(110, 2) == [0, 0]
    plc.bank.set_holding_registers(110, [0x1234, 0x5678])
    for i, kind in enumerate(("process_drift", "correction_limit", "nozzle_fault")):
        a.deliver(make_event(kind, 5 + i, event_id=kind))
        assert plc.regs(100, 2) == [3 + i, 9 + i]  # kind = alarm bit + 1: 9, 10, 11
    assert plc.regs(110, 2) == [0x1234, 0x5678]  # other kinds leave the correction alone

"""The simulated printer (alarm type `sim`) in a built sim rig: a correction applied through the
core moves the droplets the camera renders next and changes their fall speed, once per event;
and the strobe's unwanted drive step and clog start at the droplet number they are given."""

from __future__ import annotations

import numpy as np
import pytest

from dropwatch.config import ProcessSection
from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from dropwatch.process.nozzle_process import NozzleProcess
from correction_harness import correction, through_core
from dropwatch.types import CorrectionProposal, Droplet, DropletStatus, Event, EventKind, Velocity

EXACT_STAGE = {"backlash_um": (0.0, 0.0, 0.0), "position_error_um": 0.0}
DELAY_US, PULSE_US = 550.0, 1.0


@pytest.fixture
def printer_rig(make_rig, registry):
    """printer_rig(printer={...}, strobe={...}) → (stage, strobe, camera, printer), one world."""

    def make(printer=None, strobe=None):
        stage, strobe_, camera, context = make_rig(stage=EXACT_STAGE, strobe=strobe)
        reg = registry.get("alarm", "sim")
        assert reg is not None, "no sim alarm registered"
        return stage, strobe_, camera, reg.factory(reg.settings(**(printer or {})), context)

    return make


@pytest.fixture
def outbox(tmp_path):
    return tmp_path / "outbox.sqlite"


def truth(strobe, camera, shoot):
    t = shoot(strobe, camera, DELAY_US, PULSE_US).truth
    return np.array(t["droplet_um"]), np.array(t["velocity_m_s"]), t


def test_a_correction_moves_the_next_droplet_and_changes_its_fall_speed(printer_rig, shoot,
                                                                        outbox):
    _, strobe, camera, printer = printer_rig()
    p0, v0, _ = truth(strobe, camera, shoot)
    through_core(outbox, printer, [correction(dx_um=3.0, dy_um=-2.0)])
    p1, v1, t1 = truth(strobe, camera, shoot)
    assert p1 - p0 == pytest.approx([3.0, -2.0, 0.0], abs=1e-9)
    assert v1 == pytest.approx(v0)
    assert t1["stage_um"] == pytest.approx([3.0, -2.0, 0.0])  # the nozzle moved with the head
    through_core(outbox, printer, [correction(2, d_drive_V=0.4)])
    p2, v2, _ = truth(strobe, camera, shoot)
    k = strobe.settings.speed_per_volt_m_s
    dv = 0.4 * k  # faster by d_drive·speed_per_volt: vz is −fall speed
    assert v2 - v1 == pytest.approx([0.0, 0.0, -dv], abs=1e-12)
    # falling faster for the delay plus half the flash (µm/µs is m/s)
    assert p2 - p1 == pytest.approx([0.0, 0.0, -dv * (DELAY_US + PULSE_US / 2)], abs=1e-9)
    assert printer.corrections == 2


def test_a_correction_whose_answer_was_lost_is_read_back_and_applied_once(printer_rig, shoot,
                                                                          outbox):
    # The core delivers at least once: a retry after a lost answer must not step again.
    _, strobe, camera, printer = printer_rig()
    p0, v0, _ = truth(strobe, camera, shoot)
    apply = printer.apply_correction

    def apply_then_lose_the_answer(command):
        apply(command)
        if printer.corrections == 1:
            raise ConnectionError("the answer was lost")

    printer.apply_correction = apply_then_lose_the_answer
    _, results, _ = through_core(outbox, printer, [correction(dx_um=1.0, d_drive_V=0.2)])
    p1, v1, _ = truth(strobe, camera, shoot)
    assert p1[0] - p0[0] == pytest.approx(1.0)
    assert v1[2] - v0[2] == pytest.approx(-0.2 * strobe.settings.speed_per_volt_m_s)
    assert printer.corrections == 1 and "read back" in results[0].message
    through_core(outbox, printer, [correction(2, dx_um=1.0)])  # a new event, equal content
    p2, _, _ = truth(strobe, camera, shoot)
    assert p2[0] - p0[0] == pytest.approx(2.0)


def test_apply_corrections_false_ignores_them(printer_rig, shoot, outbox):
    _, strobe, camera, printer = printer_rig(printer={"apply_corrections": False})
    p0, v0, _ = truth(strobe, camera, shoot)
    through_core(outbox, printer, [correction(dx_um=5.0, dy_um=5.0, d_drive_V=1.0)])
    p1, v1, _ = truth(strobe, camera, shoot)
    assert p1 == pytest.approx(p0) and v1 == pytest.approx(v0)
    assert printer.corrections == 0


def test_other_events_are_taken_and_change_nothing(printer_rig, shoot):
    _, strobe, camera, printer = printer_rig()
    p0, _, _ = truth(strobe, camera, shoot)
    for kind in (EventKind.OUT_OF_TOLERANCE, EventKind.PROCESS_DRIFT, EventKind.NOZZLE_FAULT,
                 EventKind.CORRECTION_LIMIT):
        printer.deliver(Event(kind, 1, 0.0, "news", {"dx_um": 9.0, "event_id": kind.value}))
    p1, _, _ = truth(strobe, camera, shoot)
    assert p1 == pytest.approx(p0) and printer.corrections == 0


def test_a_non_finite_correction_is_refused(printer_rig, shoot, outbox):
    _, strobe, camera, printer = printer_rig()
    p0, _, _ = truth(strobe, camera, shoot)
    dispatcher, results, notices = through_core(outbox, printer,
                                                [correction(dx_um=float("nan"))])
    p1, _, _ = truth(strobe, camera, shoot)
    assert p1 == pytest.approx(p0) and printer.corrections == 0
    assert not results[0].applied and "not finite" in notices[0].message
    assert len(dispatcher.outbox.parked("printer")) == 1  # parked, never taken as applied


def test_through_the_core_the_head_offset_is_the_ledgers(printer_rig, outbox):
    _, _, _, printer = printer_rig()
    printer.world.head_offset_um = np.array([4.0, 0.0, -1.0])  # the head was offset already
    steps = [correction(c, dx_um=0.5 * c, dy_um=-0.25, dz_um=0.125) for c in range(1, 4)]
    through_core(outbox, printer, steps[:2])
    dispatcher, _, _ = through_core(outbox, printer, steps[2:])  # across a restart
    state = dispatcher.ledger.load("printer")
    assert state.base_um == pytest.approx((4.0, 0.0, -1.0))  # read back at first contact
    assert state.total_um == pytest.approx((3.0, -0.75, 0.375))
    assert printer.world.head_offset_um == pytest.approx(state.offset_um)


def test_the_process_correction_reaches_the_printer_through_delivery(printer_rig, shoot,
                                                                     tmp_path):
    """A correction event as the process makes it, tagged and delivered by the dispatcher."""
    _, strobe, camera, printer = printer_rig()

    class Once:
        def propose(self, state):
            return CorrectionProposal(dx_um=-1.25, dy_um=0.5, d_drive_V=0.3)

    process = NozzleProcess(ProcessSection(subgroup_cycles=2, baseline_subgroups=2), Once())
    rng, events = np.random.default_rng(0), []
    for c in range(6):
        p1 = np.array([rng.normal(0, 0.3), rng.normal(0, 0.3), -400.0])
        droplets = [Droplet(c, 0, 0.0, 400.0, DropletStatus.OK, *p1),
                    Droplet(c, 1, 0.0, 700.0, DropletStatus.OK, *(p1 - [0, 0, 300]))]
        events += process.observe(droplets, Velocity(0.0, 0.0, -1.0), c, float(c))[1]
    corrections = [e for e in events if e.kind is EventKind.CORRECTION]
    assert len(corrections) == 1
    p0, v0, _ = truth(strobe, camera, shoot)
    dispatcher = Dispatcher([("printer", printer)], tmp_path / "outbox.sqlite",
                            DeliveryPolicy(backoff_initial_s=0.01, drain_timeout_s=5.0))
    try:
        dispatcher.submit(corrections)
    finally:
        dispatcher.close()  # drains the queue
    assert printer.corrections == 1
    p1, v1, _ = truth(strobe, camera, shoot)
    k = strobe.settings.speed_per_volt_m_s
    assert p1[:2] - p0[:2] == pytest.approx([-1.25, 0.5], abs=1e-9)
    assert v1[2] - v0[2] == pytest.approx(-0.3 * k)


def test_the_drive_step_starts_at_its_droplet(printer_rig, shoot):
    _, strobe, camera, _ = printer_rig(strobe={"drive_step_V": -1.0, "drive_step_at_droplet": 4})
    k = strobe.settings.speed_per_volt_m_s
    seen = [truth(strobe, camera, shoot)[2] for _ in range(6)]
    assert [t["droplet_number"] for t in seen] == [1, 2, 3, 4, 5, 6]  # counted from 1
    falls = np.array([-t["velocity_m_s"][2] for t in seen])
    assert falls[:3] == pytest.approx([falls[0]] * 3)
    assert falls[3:] == pytest.approx([falls[0] - 1.0 * k] * 3)  # 1 V less: slower


def test_a_correction_can_undo_the_drive_step(printer_rig, shoot, outbox):
    _, strobe, camera, printer = printer_rig(strobe={"drive_step_V": -1.0,
                                                     "drive_step_at_droplet": 2})
    before = truth(strobe, camera, shoot)[1]
    assert truth(strobe, camera, shoot)[1][2] > before[2]  # stepped: falls slower
    through_core(outbox, printer, [correction(d_drive_V=1.0)])
    assert truth(strobe, camera, shoot)[1] == pytest.approx(before)


def test_a_clog_makes_every_droplet_absent_from_its_droplet_on(printer_rig, shoot):
    _, strobe, camera, _ = printer_rig(strobe={"clog_at_droplet": 3})
    present = [truth(strobe, camera, shoot)[2]["present"] for _ in range(8)]
    assert present == [True, True] + [False] * 6

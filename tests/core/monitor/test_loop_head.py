"""The loop on a head of many nozzles: a droplet per monitored nozzle and delay, each nozzle's
velocity, statistics, health and events, and what the record holds of them."""

import sqlite3

import numpy as np
import pytest

from dropwatch.monitor.loop_head import CROWDED_WHY, crowded
from dropwatch.monitor.loop_head_watch import check_strobe, status_word
from dropwatch.monitor.rig import RigError
from dropwatch.types import DetectStatus, Droplet, DropletStatus, EventKind, ViewResult

from scripted_head import (LAYOUT, SPEEDS_M_S, HeadStrobe, make_head_monitor, process_section,
                           watch)
from scripted_loop import Strobe

IDS = ("A1", "A2", "A3", "A4")


def events_of(records, kind):
    return [e for r in records for e in r.events if e.kind is kind]


def run(monitor, cycles, on_cycle=None):
    records = []
    monitor.run(cycles, on_cycle=lambda r, s: (records.append(r), on_cycle and on_cycle(r)))
    return records


def test_a_head_cycle_has_a_droplet_per_nozzle_and_delay_and_each_nozzle_its_velocity(tmp_path):
    monitor, recorder, camera, _ = make_head_monitor(tmp_path)
    assert camera.strobe.selected == list(IDS)  # told at start which nozzles fire
    (record,) = run(monitor, 1)
    recorder.close()
    assert [c.nozzle for c in record.nozzles] == list(IDS)
    assert [(d.nozzle, d.delay_us) for d in record.droplets] == \
        [(n, t) for n in IDS for t in (400.0, 700.0)]
    assert all(d.status is DropletStatus.OK for d in record.droplets)
    for c in record.nozzles:
        assert c.velocity.vz_m_s == pytest.approx(-SPEEDS_M_S[c.nozzle], abs=0.01)
        assert c.jetting
    # the head's velocity: its nozzles' mean
    assert record.velocity.vz_m_s == pytest.approx(-np.mean(list(SPEEDS_M_S.values())),
                                                   abs=0.01)
    assert status_word(record.nozzles) == "4 nozzles: 4 ok"


def test_a_dead_monitored_nozzle_raises_nozzle_fault_naming_it_and_no_other(tmp_path):
    monitor, recorder, _, alarm = make_head_monitor(tmp_path, dead={"A3"},
                                                    process=process_section())
    records = run(monitor, 5)
    recorder.close()
    faults = events_of(records, EventKind.NOZZLE_FAULT)
    assert [(e.cycle, e.details["nozzle"], e.details["fault"]) for e in faults] == \
        [(2, "A3", "clogged")]  # clog_cycles 3: the third cycle without a droplet
    assert faults[0].message.startswith("nozzle A3: clogged")
    missing = events_of(records, EventKind.MISSING_DROPLET)
    assert {e.details["nozzle"] for e in missing} == {"A3"}
    assert len(missing) == 2 * 5  # both delays, every cycle
    last = records[-1]
    assert [c.fault for c in last.nozzles] == ["", "", "clogged", ""]
    assert status_word(last.nozzles) == "4 nozzles: 3 ok, A3 clogged"
    assert status_word(records[0].nozzles) == "4 nozzles: 3 ok, A3 missing"  # before the fault
    assert "nozzle_fault" in {e.kind.value for e in alarm.events}  # delivered


def test_a_head_without_a_process_section_still_watches_its_nozzles_health(tmp_path):
    monitor, recorder, _, _ = make_head_monitor(tmp_path, dead={"A2"})
    records = run(monitor, 3)
    recorder.close()
    faults = events_of(records, EventKind.NOZZLE_FAULT)
    assert [e.details["nozzle"] for e in faults] == ["A2"]
    assert records[-1].process is None and all(c.process is None for c in records[-1].nozzles)


def test_statistics_and_drift_are_per_nozzle_and_name_it(tmp_path):
    monitor, recorder, camera, _ = make_head_monitor(tmp_path, process=process_section())
    baseline = 4 * 3  # subgroup_cycles × baseline_subgroups

    def slow_a2(record):
        if record.cycle == baseline:
            camera.speeds["A2"] = SPEEDS_M_S["A2"] - 0.03  # ~20 σ of a subgroup's mean
    records = run(monitor, baseline + 12, on_cycle=slow_a2)
    recorder.close()
    drifts = events_of(records, EventKind.PROCESS_DRIFT)
    by_nozzle = {e.details["nozzle"] for e in drifts}
    # A2 drifted, and so did the head's mean speed by a quarter of it; no other nozzle
    assert "A2" in by_nozzle and by_nozzle <= {"A2", "head"}
    assert {e.details["quantity"] for e in drifts if e.details["nozzle"] == "A2"} == {"speed"}
    assert all(e.message.startswith(f"nozzle {e.details['nozzle']}: ") for e in drifts
               if e.details["nozzle"] != "head")
    processes = monitor.process.processes
    for n in ("A1", "A3", "A4"):
        assert processes[n].summary()["speed_m_s"]["mean"] == \
            pytest.approx(SPEEDS_M_S[n], abs=0.002)
    samples = records[-1].nozzles
    assert [s.process.nozzle for s in samples] == list(IDS)
    assert records[-1].process.nozzle == "head"


def test_the_tolerance_box_is_each_nozzles_own_at_its_place_in_the_field(tmp_path):
    # the box around the field's centre, where a rig of one nozzle has its nozzle: every
    # nozzle of the row is inside it, though they stand 100 µm apart
    w = watch()
    centre = np.mean(LAYOUT.positions_um(w.reference_um, w.ids), axis=0)
    assert np.ptp(LAYOUT.positions_um(w.reference_um, w.ids)[:, 0]) > 200
    box = {"x": (centre[0] - 5, centre[0] + 5), "y": (centre[1] - 5, centre[1] + 5)}
    monitor, recorder, camera, _ = make_head_monitor(
        tmp_path, tolerance={"box_um": box, "speed_m_s": (1.02, 1.3)})
    (record,) = run(monitor, 1)
    recorder.close()
    out = events_of([record], EventKind.OUT_OF_TOLERANCE)
    assert [(e.details["nozzle"], "speed_m_s" in e.details) for e in out] == [("A1", True)]
    assert out[0].message.startswith("nozzle A1: speed 1.0")


def test_the_record_holds_each_droplets_nozzle_and_each_nozzles_cycle(tmp_path):
    monitor, recorder, _, _ = make_head_monitor(tmp_path, dead={"A4"},
                                                process=process_section())
    run(monitor, 3)
    recorder.close()
    db = sqlite3.connect(recorder.path)
    rows = db.execute("SELECT cycle, nozzle, delay_us, status FROM droplets WHERE cycle = 2 "
                      "ORDER BY rowid").fetchall()
    assert rows == [(2, n, t, "missing" if n == "A4" else "ok") for n in IDS
                    for t in (400.0, 700.0)]
    per_nozzle = db.execute("SELECT cycle, nozzle, speed_m_s, fault FROM nozzle_cycles "
                            "ORDER BY rowid").fetchall()
    assert [(c, n) for c, n, _, _ in per_nozzle] == [(c, n) for c in range(3) for n in IDS]
    for c, n, speed, fault in per_nozzle:
        if n == "A4":
            assert speed is None and fault == ("clogged" if c == 2 else None)
        else:
            assert speed == pytest.approx(SPEEDS_M_S[n], abs=0.01) and fault is None
    assert db.execute("SELECT DISTINCT nozzle FROM cycles").fetchall() == [("head",)]


def test_a_strobe_that_cannot_choose_nozzles_is_a_one_line_error_on_a_head(tmp_path):
    with pytest.raises(RigError) as err:
        check_strobe(Strobe(), watch())
    assert "no select_nozzles" in str(err.value) and "head:" in str(err.value)
    assert "\n" not in str(err.value)
    check_strobe(HeadStrobe(), watch())
    check_strobe(Strobe(), None)  # a rig of one nozzle needs none
    with pytest.raises(RigError):
        make_head_monitor(tmp_path, strobe=Strobe())


def _view(name, u, v):
    return ViewResult(name, DetectStatus.OK, u, v, 10.0)


def test_a_droplet_with_another_in_its_sizing_window_is_crowded_in_either_view():
    own = Droplet(cycle=0, frame_index=0, t_s=0.0, delay_us=400.0, status=DropletStatus.OK,
                  views=(_view("real", 100.0, 100.0), _view("mirror", 400.0, 100.0)))
    alone = [[own.views[0], _view("real", 200.0, 100.0)],
             [own.views[1], _view("mirror", 400.0, 300.0)]]
    assert not crowded(own, alone, 48.0)
    near_in_mirror = [alone[0], [own.views[1], _view("mirror", 430.0, 120.0)]]
    assert crowded(own, near_in_mirror, 48.0)
    near_in_real = [[own.views[0], _view("real", 60.0, 140.0)], alone[1]]
    assert crowded(own, near_in_real, 48.0)
    assert CROWDED_WHY.startswith("size: ")


def test_the_status_line_and_summary_say_how_many_nozzles_are_watched_and_which_are_faulty(
        tmp_path):
    import io

    from rich.console import Console

    from dropwatch.cli.console import print_summary, status_text

    monitor, recorder, _, _ = make_head_monitor(tmp_path, dead={"A3"},
                                                process=process_section())
    stats = monitor.run(4)
    recorder.close()
    line = status_text(stats)
    assert "head 4 nozzles: 3 ok, A3 clogged" in line
    assert "located 24/32" in line
    out = io.StringIO()
    print_summary(Console(file=out, width=200), stats, recorder.path, None, monitor.process)
    text = out.getvalue()
    assert "nozzles watched" in text and "4 nozzles: 3 ok, A3 clogged" in text
    assert "nozzle A3" in text and "clogged" in text


class FakeSizer:
    """Sizes any droplet at 10 pL; its window ``window_px`` wide."""

    def __init__(self, window_px):
        self.window_px, self.sized = window_px, []

    def size(self, image, views, results, position_um):
        from dropwatch.sizing.fitted_size import DropletSize

        self.sized.append(results)
        return DropletSize("", diameter_um=26.7, volume_pl=10.0, volume_se_pl=0.1)


@pytest.mark.parametrize("window_px, crowd", [(20, False), (96, True)])
def test_a_droplet_is_sized_unless_another_is_in_its_window(tmp_path, window_px, crowd):
    from dropwatch.config import SizeSection
    from dropwatch.monitor.loop_size import LoopSizer

    # the row's nozzles are 28 px apart in each view: inside a 96 px window, outside a 20 px one
    fake = FakeSizer(window_px)
    monitor, recorder, _, _ = make_head_monitor(tmp_path, sizer=LoopSizer(SizeSection(), fake))
    (record,) = run(monitor, 1)
    recorder.close()
    if crowd:
        assert fake.sized == []
        assert {d.size_why for d in record.droplets} == {CROWDED_WHY}
    else:
        assert len(fake.sized) == 8  # each nozzle's two droplets, with their own two views
        assert all(d.volume_pl == 10.0 and d.size_why == "" for d in record.droplets)
        assert [c.volume_pl for c in record.nozzles] == [10.0] * 4


def test_the_run_watches_the_heads_first_field_unless_told_and_parks_at_its_reference():
    from types import SimpleNamespace

    from dropwatch.config import CalibrationSection, ConfigError, HeadSection
    from dropwatch.head.fields import plan_fields
    from dropwatch.monitor.loop_head_watch import head_watch

    rows = [{"name": "A", "count": 8, "pitch_um": 100.0}, {"name": "B", "count": 8,
                                                          "pitch_um": 100.0,
                                                          "offset_um": (0, 300, 0)}]
    core = SimpleNamespace(head=HeadSection(rows=rows, field_span_um=300.0),
                           calibration=CalibrationSection())
    fields = plan_fields(core.head.layout(), span_um=300.0,
                         centre_um=core.calibration.centre_um)
    w = head_watch(core)
    assert w.ids == fields[0].nozzles == ("A1", "A2", "A3", "A4")
    assert w.reference_um == fields[0].reference_um
    assert w.shifts_um[1] - w.shifts_um[0] == pytest.approx((100.0, 0.0, 0.0))
    assert np.mean(w.shifts_um, axis=0) == pytest.approx((0.0, 0.0, 0.0))  # about its centre
    core.head = HeadSection(rows=rows, field_span_um=300.0, monitor_nozzles=["B6", "B7"])
    w = head_watch(core)
    assert w.ids == ("B6", "B7") and w.field.nozzles == ("B5", "B6", "B7", "B8")
    core.head = HeadSection(rows=rows, field_span_um=300.0, monitor_nozzles=["A4", "A5"])
    with pytest.raises(ConfigError) as err:
        head_watch(core, "rig.yaml")
    assert str(err.value).startswith("rig.yaml: head.monitor_nozzles: nozzles A4, A5 are not "
                                     "all in one field of view")
    assert head_watch(SimpleNamespace(head=None)) is None


def test_with_firing_patterns_the_cycles_fire_them_in_turn_and_each_nozzle_is_watched(tmp_path):
    from dropwatch.cli.console import status_text

    monitor, recorder, camera, _ = make_head_monitor(tmp_path, dead={"A3"}, fire_every=2,
                                                    process=process_section())
    records = []
    stats = monitor.run(6, on_cycle=lambda r, s: records.append(r))
    recorder.close()
    odd, even = ["A1", "A3"], ["A2", "A4"]
    # the first pattern at start, then one a cycle: neighbours never jet side by side
    assert camera.strobe.patterns == [odd] + [odd, even] * 3
    assert [[c.nozzle for c in r.nozzles] for r in records] == [odd, even] * 3
    assert all({d.nozzle for d in r.droplets} == {c.nozzle for c in r.nozzles} for r in records)
    faults = events_of(records, EventKind.NOZZLE_FAULT)
    # A3's third cycle without a droplet is the run's fifth (cycles 0, 2, 4)
    assert [(e.cycle, e.details["nozzle"]) for e in faults] == [(4, "A3")]
    assert "head 4 nozzles: 3 ok, A3 clogged" in status_text(stats)
    assert list(stats.latest) == list(IDS)


def test_a_process_that_raises_costs_its_statistics_not_the_cycle(tmp_path):
    monitor, recorder, _, _ = make_head_monitor(tmp_path, process=process_section())

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug")
    monitor.process.observe = broken
    records = run(monitor, 2)
    recorder.close()
    assert [len(r.nozzles) for r in records] == [4, 4]
    faults = events_of(records, EventKind.PLUGIN_FAULT)
    assert [e.details["role"] for e in faults] == ["policy", "policy"]
    assert "ZeroDivisionError: a bug" in faults[0].message
    assert all(c.velocity is not None for r in records for c in r.nozzles)

"""The loop: faults in a frame, a detector or an alarm become events; every cycle is recorded."""

import sqlite3
import time

import numpy as np

from dropwatch.types import EventKind

from scripted_loop import make_monitor


def test_cycles_locate_measure_velocity_and_record(tmp_path):
    monitor, recorder, alarm = make_monitor(tmp_path)
    stats = monitor.run(5)
    monitor.dispatcher.close()
    recorder.close()
    assert stats.located == 10 and not alarm.events
    db = sqlite3.connect(tmp_path / "run.sqlite")
    rows = db.execute("SELECT x_um, y_um, z_um FROM droplets WHERE delay_us = 700").fetchall()
    assert len(rows) == 5 and np.allclose(rows, [[1, -2, -300]] * 5, atol=1e-6)
    v = db.execute("SELECT vx_m_s, vy_m_s, vz_m_s, speed_m_s FROM cycles").fetchall()
    assert np.allclose(v, [[0, 0, -1, 1]] * 5, atol=1e-6)


def test_faults_become_events_and_the_loop_goes_on(tmp_path):
    # grab 3 times out, the detector crashes on frame 6; the first alarm target always fails.
    monitor, recorder, alarm = make_monitor(tmp_path, failures={3}, broken={6},
                                            box={"x": (-0.5, 0.5)})
    monitor.run(4)
    # The failing target's first attempt runs on its own thread: on a loaded machine it may come
    # after the run's last cycle, and a link_lost raised once the workers stop is recorded but
    # reaches no other target (see the issue 15 note). Wait for it, then pass it on.
    failing = monitor.dispatcher.workers[0]
    deadline = time.monotonic() + 10.0
    while failing.stats.failures < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    monitor.flush()
    monitor.dispatcher.close()
    monitor.flush()
    recorder.close()
    kinds = [e.kind for e in alarm.events if e.kind is not EventKind.LINK_LOST]
    assert kinds.count(EventKind.CAMERA_FAULT) == 1
    assert kinds.count(EventKind.DETECTOR_FAILURE) == 1
    # x = 1 µm is outside [-0.5, 0.5] for every first-delay droplet that was located.
    assert kinds.count(EventKind.OUT_OF_TOLERANCE) == 3
    # The failing target's link loss is news for the other target, and recorded.
    assert [e.details["target"] for e in alarm.events if e.kind is EventKind.LINK_LOST] == ["bad"]
    assert failing.stats.failures >= 1 and failing.stats.delivered == 0
    assert failing.outbox.pending("bad") == 5  # kept for when the link is back
    db = sqlite3.connect(tmp_path / "run.sqlite")
    assert db.execute("SELECT count(*) FROM events").fetchone()[0] == len(alarm.events)
    statuses = [r[0] for r in db.execute("SELECT status FROM droplets ORDER BY rowid")]
    assert statuses == ["ok", "ok", "no_frame", "ok", "ok", "undetected", "ok", "ok"]
    messages = [r[0] for r in db.execute("SELECT message FROM events WHERE kind='detector_failure'")]
    assert "detector crashed" in messages[0]


def test_a_camera_that_cannot_know_the_delay_gets_the_commanded_one(tmp_path):
    monitor, recorder, alarm = make_monitor(tmp_path, knows_delay=False)
    stats = monitor.run(3)
    monitor.dispatcher.close()
    recorder.close()
    assert stats.last.velocity is not None and abs(stats.last.velocity.vz_m_s + 1.0) < 1e-6
    assert [d.delay_us for d in stats.last.droplets] == [400.0, 700.0]
    assert not alarm.events  # the speed is measured, so it is in its band


def test_end_of_a_recorded_stream_ends_the_run_without_a_fault(tmp_path):
    monitor, recorder, alarm = make_monitor(tmp_path, frames=5)
    stats = monitor.run(10)
    monitor.dispatcher.close()
    recorder.close()
    assert stats.cycles == 3 and stats.located == 5  # the third cycle got one frame
    assert not [e for e in alarm.events if e.kind is EventKind.CAMERA_FAULT]
    db = sqlite3.connect(tmp_path / "run.sqlite")
    assert db.execute("SELECT count(*) FROM droplets").fetchone()[0] == 6


def test_batch_tolerance_checks_agree_with_the_per_droplet_events():
    from dropwatch.config import ToleranceSection
    from dropwatch.monitor.tolerance import droplet_events, outside_box, speed_outside
    from dropwatch.types import Droplet, DropletStatus

    tol = ToleranceSection(box_um={"x": (-10, 10), "z": (-5, 5)}, speed_m_s=(0.8, 1.2))
    rng = np.random.default_rng(0)
    pos = rng.uniform(-15, 15, (1000, 3))
    pos[3] = np.nan
    mask = outside_box(pos, tol)
    single = [bool(droplet_events(Droplet(0, 0, 0.0, 400.0, DropletStatus.OK, *p), tol,
                                  check_box=True)) for p in pos]
    # (A located droplet is never NaN; the batch says a NaN row is not outside.)
    assert mask.tolist()[:3] == single[:3] and mask.tolist()[4:] == single[4:] and not mask[3]
    assert 0 < mask.sum() < 1000
    assert speed_outside([0.7, 1.0, 1.3, np.nan], tol).tolist() == [True, False, True, False]
    assert not speed_outside([5.0], ToleranceSection()).any()


# -- the process and its correction policy in the loop -----------------------------------------


class BrokenPolicy:
    """A correction policy that fails every time it is asked."""

    def __init__(self):
        self.calls = 0

    def propose(self, state):
        self.calls += 1
        raise ZeroDivisionError(f"policy bug #{self.calls}")


def with_process(tmp_path, policy, **options):
    """make_monitor's rig with a nozzle process: the scripted droplets fall straight at 1 m/s
    from a nozzle 400 µm above the first delay's droplet."""
    from dropwatch.config import ProcessSection
    from dropwatch.process.nozzle_process import NozzleProcess

    monitor, recorder, alarm = make_monitor(tmp_path)
    section = ProcessSection(**{"subgroup_cycles": 2, "baseline_subgroups": 2,
                                "landing_tolerance_um": None, **options})
    monitor.process = NozzleProcess(section, policy)
    return monitor, recorder, alarm


def test_a_failing_policy_is_a_plugin_fault_and_every_cycle_is_recorded(tmp_path):
    policy = BrokenPolicy()
    monitor, recorder, alarm = with_process(tmp_path, policy)
    records = []
    stats = monitor.run(12, on_cycle=lambda record, _: records.append(record))
    monitor.dispatcher.close()
    monitor.flush()
    recorder.close()
    assert stats.cycles == 12 and stats.located == 24
    # baseline: subgroups of 2 cycles, 2 of them (cycles 0–3); the policy is asked at the end of
    # every later subgroup, and fails every time
    faults = [e for r in records for e in r.events if e.kind is EventKind.PLUGIN_FAULT]
    assert [e.cycle for e in faults] == [5, 7, 9, 11] and policy.calls == 4
    assert all(e.details["role"] == "policy" for e in faults)
    assert "ZeroDivisionError" in faults[0].message and "policy bug #1" in faults[0].message
    delivered = [e for e in alarm.events if e.kind is EventKind.PLUGIN_FAULT]
    assert [(e.cycle, e.message) for e in delivered] == [(e.cycle, e.message) for e in faults]
    # the loop went on: every cycle recorded, each landed where it fell (straight down), the
    # cycles whose policy failed too
    db = sqlite3.connect(tmp_path / "run.sqlite")
    assert db.execute("SELECT count(*) FROM cycles").fetchone()[0] == 12
    assert db.execute("SELECT count(*) FROM droplets").fetchone()[0] == 24
    assert db.execute("SELECT count(*) FROM events WHERE kind = 'plugin_fault'").fetchone()[0] == 4
    landed = db.execute("SELECT cycle, landing_x_um, landing_y_um FROM cycles "
                        "WHERE landing_x_um IS NOT NULL ORDER BY cycle").fetchall()
    assert [c for c, *_ in landed] == list(range(12))
    assert np.allclose([xy for _, *xy in landed], [[1.0, -2.0]] * len(landed), atol=1e-6)


def test_a_failing_policy_costs_no_other_process_event(tmp_path):
    # (it used to cost the whole cycle: its sample and every process event raised in it)
    # every droplet lands 2.2 µm from a target 1 µm wide: out of tolerance every cycle
    monitor, recorder, alarm = with_process(tmp_path, BrokenPolicy(), target_um=(0.0, 0.0),
                                            landing_tolerance_um=1.0)
    records = []
    monitor.run(8, on_cycle=lambda record, _: records.append(record))
    monitor.dispatcher.close()
    recorder.close()
    assert any(e.kind is EventKind.PLUGIN_FAULT for r in records for e in r.events)
    assert all(r.process is not None for r in records)
    assert all(any(e.kind is EventKind.OUT_OF_TOLERANCE for e in r.events) for r in records)


def test_a_run_whose_every_frame_failed_says_so_and_one_good_frame_does_not(tmp_path):
    monitor, recorder, _ = make_monitor(tmp_path / "a", failures=set(range(1, 7)))
    stats = monitor.run(3)
    monitor.dispatcher.close()
    recorder.close()
    assert stats.every_frame_failed and stats.no_frame == 6
    assert "no trigger" in stats.last_fault
    monitor, recorder, _ = make_monitor(tmp_path / "b", failures={1, 2, 3, 4, 6})
    stats = monitor.run(3)
    monitor.dispatcher.close()
    recorder.close()
    assert not stats.every_frame_failed and stats.no_frame == 5 and stats.located == 1

"""Volume in the loop on the simulated rig: each located droplet sized and recorded, the status
line, the Modbus registers, ``tolerance.volume_pl``, the volume chart's ``process_drift``, and a
droplet whose size fails (recorded with a NULL volume and the reason; the loop goes on)."""

import dataclasses
import math
import re
import sqlite3

import numpy as np
import pytest
from pymodbus.client import ModbusTcpClient
from rich.console import Console

from dropwatch.cli.console import print_summary, status_text
from dropwatch.config import ConfigError, SizeSection, load_config, parse_config
from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from dropwatch.monitor.calibration_procedure import calibrate_rig, visit
from dropwatch.monitor.loop import Monitor
from dropwatch.monitor.loop_size import LoopSizer
from dropwatch.monitor.rig import build_rig
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.process import run_report
from dropwatch.process.nozzle_process import for_config
from dropwatch.storage.recorder import Recorder
from dropwatch.types import EventKind

from scripted_loop import make_monitor


def sphere_pl(diameter_um: float) -> float:
    return math.pi / 6.0 * diameter_um ** 3 / 1e3  # 1 pL = 1000 µm³


@pytest.fixture(scope="module")
def sim():
    """The embedded sim rig's registry, config and calibration (calibrated once: ~15 s)."""
    registry = build_registry(make_plugin_manager())
    base = load_config(None, registry)
    rig = build_rig(base, registry)
    try:
        cal = calibrate_rig(rig, base)
    finally:
        rig.close()
    return registry, base, cal


def run(sim, tmp_path, cycles, *, monitor=None, process=None, alarms=None, between=None,
        during=None):
    """Monitor the sim rig for ``cycles`` cycles with the config's sections changed by
    ``monitor`` / ``process`` / ``alarms``, recording to tmp_path/run.sqlite; ``between(cycle,
    rig)`` runs before each cycle, ``during(rig, stats)`` after the run with the rig still up.
    Returns the run's stats and the cycle records."""
    registry, base, cal = sim
    raw = dict(base.raw)
    if monitor is not None:
        raw["monitor"] = {**base.raw["monitor"], **monitor}
    if process is not None:
        raw["process"] = {**base.raw["process"], **process}
    if alarms is not None:
        raw["alarms"] = alarms
    config = parse_config(raw, registry, "size.yaml")
    rig = build_rig(config, registry)
    records = []
    try:
        visit(rig, config.core.calibration.centre_um, 20.0, 1.0)
        recorder = Recorder(tmp_path / "run.sqlite")
        dispatcher = Dispatcher(rig.alarms, tmp_path / "outbox.sqlite",
                                DeliveryPolicy(backoff_initial_s=0.02, drain_timeout_s=2))
        monitor_ = Monitor(rig, cal, config.core.monitor, recorder, dispatcher,
                           process=for_config(config.core))

        def on_cycle(record, stats):
            records.append(record)
            if between is not None:
                between(stats.cycles, rig)

        if between is not None:
            between(0, rig)
        stats = monitor_.run(cycles, on_cycle=on_cycle)
        if during is not None:
            during(rig, stats)
        dispatcher.close()
        recorder.close()
    finally:
        rig.close()
    return stats, records


def set_diameter(rig, diameter_um):
    """The sim's droplets from the next jet on are ``diameter_um`` across."""
    world = rig.strobe.world
    world.flight = dataclasses.replace(world.flight, droplet_diameter_um=diameter_um)


def rows(tmp_path, sql):
    db = sqlite3.connect(tmp_path / "run.sqlite")
    try:
        return db.execute(sql).fetchall()
    finally:
        db.close()


def test_a_run_records_each_droplets_volume_near_the_sims_truth(sim, tmp_path):
    stats, _ = run(sim, tmp_path, 4)
    truth_pl = sphere_pl(60.0)  # the sim's droplet: 60 µm, 113.1 pL
    got = rows(tmp_path, "SELECT volume_pl, diameter_um, volume_se_pl, size_why, status "
                         "FROM droplets ORDER BY rowid")
    assert len(got) == 8 and all(r[4] == "ok" and r[3] is None for r in got)
    volume = np.array([r[0] for r in got])
    diameter = np.array([r[1] for r in got])
    # the targets: ≤ 1.5 % mean volume error for a sphere, repeatability ≤ 0.5 % (1 σ)
    assert abs(volume.mean() / truth_pl - 1.0) <= 0.015
    assert np.all(np.abs(volume / truth_pl - 1.0) <= 0.02)
    assert volume.std(ddof=1) / volume.mean() <= 0.005
    assert np.all(np.abs(diameter / 60.0 - 1.0) <= 0.007)
    assert all(0.0 < r[2] < 0.05 * truth_pl for r in got)  # a standard error, and a small one
    cycles = rows(tmp_path, "SELECT volume_pl, size_s FROM cycles ORDER BY rowid")
    assert [c[0] for c in cycles] == pytest.approx(volume.reshape(4, 2).mean(axis=1).tolist())
    assert all(c[1] > 0.0 for c in cycles)  # the sizing's time, beside detect and locate
    # the status line shows the last cycle's mean volume
    assert stats.volume_pl == pytest.approx(cycles[-1][0])
    assert f"vol {cycles[-1][0]:.1f} pL" in status_text(stats)
    console = Console(record=True, width=200)
    print_summary(console, stats, tmp_path / "run.sqlite")
    assert re.search(rf"droplet volume +│ {cycles[-1][0]:.2f} pL", console.export_text())


def test_with_size_off_nothing_is_sized_and_the_status_line_says_no_volume(sim, tmp_path):
    stats, _ = run(sim, tmp_path, 2, monitor={"size": {"enabled": False}})
    got = rows(tmp_path, "SELECT volume_pl, size_why, status FROM droplets")
    assert got == [(None, None, "ok")] * 4
    assert math.isnan(stats.volume_pl) and " vol " not in status_text(stats)
    console = Console(record=True, width=200)
    print_summary(console, stats, tmp_path / "run.sqlite")
    assert "droplet volume" not in console.export_text()
    assert rows(tmp_path, "SELECT size_s FROM cycles") == [(0.0,), (0.0,)]


def test_the_modbus_registers_carry_the_loops_volume(sim, tmp_path):
    read = {}

    def poll(rig, stats):
        server = dict(rig.alarms)["modbus_server"]
        client = ModbusTcpClient("127.0.0.1", port=server.port, timeout=2, retries=0)
        assert client.connect()
        try:
            reply = client.read_holding_registers(0, count=77, device_id=1)
            assert not reply.isError(), reply
            regs = reply.registers
        finally:
            client.close()
        f32 = ModbusTcpClient.DATATYPE.FLOAT32
        read.update(status=regs[0],
                    volume=ModbusTcpClient.convert_from_registers(regs[73:75], f32),
                    diameter=ModbusTcpClient.convert_from_registers(regs[75:77], f32))

    _, records = run(sim, tmp_path, 2, alarms=[{"type": "modbus_server", "port": 0}],
                     during=poll)
    last = records[-1]
    assert read["volume"] == pytest.approx(last.volume_pl, rel=1e-6)  # float32
    assert read["diameter"] == pytest.approx(last.diameter_um, rel=1e-6)
    assert abs(read["volume"] / sphere_pl(60.0) - 1.0) <= 0.02
    assert read["status"] & (1 << 7)  # size current


def test_tolerance_volume_pl_raises_out_of_tolerance_when_the_volume_steps(sim, tmp_path):
    def step(cycle, rig):
        if cycle == 3:
            set_diameter(rig, 66.0)  # 150.5 pL: outside [100, 127]

    tolerance = {**sim[1].raw["monitor"]["tolerance"], "volume_pl": [100.0, 127.0]}
    _, records = run(sim, tmp_path, 5, monitor={"tolerance": tolerance}, between=step)
    volume_events = [[e for e in r.events if e.kind is EventKind.OUT_OF_TOLERANCE
                      and "volume_pl" in e.details] for r in records]
    assert [len(v) for v in volume_events] == [0, 0, 0, 1, 1]
    event = volume_events[3][0]
    assert event.details["volume_pl"] == pytest.approx(sphere_pl(66.0), rel=0.02)
    assert "outside [100, 127] pL" in event.message
    recorded = rows(tmp_path, "SELECT cycle FROM events WHERE kind = 'out_of_tolerance' "
                              "AND message LIKE 'volume%'")
    assert recorded == [(3,), (4,)]


def test_a_volume_drift_raises_process_drift_and_the_report_shows_volume(sim, tmp_path):
    def step(cycle, rig):
        if cycle == 8:
            set_diameter(rig, 63.0)  # +16 % volume, at an unchanged speed

    process = {"subgroup_cycles": 2, "baseline_subgroups": 3}
    _, records = run(sim, tmp_path, 14, process=process, between=step)
    drifts = [(r.cycle, e.details["quantity"]) for r in records for e in r.events
              if e.kind is EventKind.PROCESS_DRIFT]
    volume = [c for c, q in drifts if q == "volume"]
    # baseline: cycles 0–5; the subgroups of cycles 6–7 in control, of 8–9 the step's first
    assert volume == [9]
    drift = next(e for r in records for e in r.events if e.kind is EventKind.PROCESS_DRIFT
                 and e.details["quantity"] == "volume")
    assert drift.details["mean"] == pytest.approx(sphere_pl(63.0), rel=0.02)
    assert "volume drifts" in drift.message and "pL" in drift.message
    run_ = run_report.load_run(tmp_path / "run.sqlite")
    section = run_report.report_section(run_, 10.0)
    f = section.figures
    assert f["sized_cycles"] == 14 and f["first_drift_cycle"]["volume"] == 9
    assert f["volume_mean_pl"] == pytest.approx(np.mean([r.volume_pl for r in records]))
    assert "volume" in section.plots and any("Droplet volume" in n for n in section.notes)


def test_a_droplet_whose_size_fails_is_recorded_with_the_reason_and_the_loop_goes_on(tmp_path):
    # The scripted rig's frames are blank: every located droplet's real silhouette fit fails.
    monitor, recorder, alarm = make_monitor(tmp_path)
    real = monitor.sizer.sizer

    class Buggy:
        calls = 0

        def size(self, image, views, results, position_um):
            Buggy.calls += 1
            if Buggy.calls == 3:
                raise RuntimeError("sizer bug")
            return real.size(image, views, results, position_um)

    monitor.sizer = LoopSizer(SizeSection(every_n=2), Buggy())
    stats = monitor.run(4)
    monitor.dispatcher.close()
    recorder.close()
    assert stats.cycles == 4 and stats.located == 8 and not alarm.events
    got = rows(tmp_path, "SELECT cycle, status, x_um IS NOT NULL, volume_pl, size_why "
                         "FROM droplets ORDER BY rowid")
    assert [r[:4] for r in got] == [(c, "ok", 1, None) for c in (0, 0, 1, 1, 2, 2, 3, 3)]
    why = [r[4] for r in got]
    # every 2nd cycle sized; the blank frame's reason names the view and the silhouette's verdict
    assert why[2:4] == [None, None] and why[6:8] == [None, None]
    assert why[0].startswith("size: real silhouette") and why[1] == why[0]
    assert why[4] == "size: RuntimeError: sizer bug" and why[5] == why[0]
    assert math.isnan(stats.volume_pl)


def test_a_volume_tolerance_with_size_off_is_refused_in_one_line():
    registry = build_registry(make_plugin_manager())
    base = load_config(None, registry)
    monitor = {**base.raw["monitor"], "size": {"enabled": False},
               "tolerance": {"volume_pl": [100.0, 127.0]}}
    with pytest.raises(ConfigError) as info:
        parse_config(dict(base.raw, monitor=monitor), registry, "rig.yaml")
    message = str(info.value)
    assert "\n" not in message and message.startswith("rig.yaml: monitor.size: ")
    assert "tolerance.volume_pl" in message and "enabled: true" in message
    monitor["size"] = {"enabled": True}  # sized: accepted
    assert parse_config(dict(base.raw, monitor=monitor), registry, "rig.yaml")

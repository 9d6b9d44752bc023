"""Corrupt frames from a real camera plugin: each raises a camera fault, the loop goes on, and
every alarm reaches the target exactly as raised and recorded."""

import json
import sqlite3

import pytest
import yaml

from dropwatch import Registration, Settings, hookimpl
from dropwatch.cli.main import main
from dropwatch.config import parse_config
from dropwatch.geometry.calibration import load_calibration
from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from dropwatch.monitor.loop import Monitor
from dropwatch.monitor.rig import build_rig
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.storage.recorder import Recorder
from dropwatch.types import EventKind


class Collector:
    """An alarm target that keeps what it is given (stands in for a PLC, in-process)."""

    instances: list = []

    def __init__(self, settings, context):
        self.got = []
        Collector.instances.append(self)

    def deliver(self, event):
        self.got.append(event)

    def close(self): ...


class CollectorPlugin:
    @hookimpl
    def dropwatch_alarms(self):
        yield Registration("collect", Collector, Settings, "Keeps events, for tests.")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("faults")
    cube, ds = root / "cube", root / "ds"
    assert main(["simulate", "--out", str(cube), "--calibration-cube"]) == 0
    assert main(["calibrate", "--dataset", str(cube), "--out", str(root / "cal.yaml")]) == 0
    # Six cycles' worth of frames at the monitoring position: six at 400 µs, six at 700 µs.
    assert main(["simulate", "--out", str(ds), "--frames", "6", "--seed", "5"]) == 0
    rows = [r.split(",") for r in (ds / "manifest.csv").read_text().splitlines()[1:]]
    corrupt = [next(r[0] for r in rows if float(r[4]) == 400.0),
               [r[0] for r in rows if float(r[4]) == 700.0][3]]
    for name in corrupt:  # cut short, as a flaky camera link delivers them
        data = (ds / name).read_bytes()
        (ds / name).write_bytes(data[: len(data) // 3])
    return root, ds, corrupt


def test_corrupt_frames_become_camera_faults_and_every_alarm_arrives(dataset):
    root, ds, corrupt = dataset
    spec = yaml.safe_load((ds / "dataset.yaml").read_text())
    config = parse_config({
        "rig": {"name": "replayed"},
        "scene": {"polarity": spec["polarity"], "views": spec["views"]},
        "stage": {"type": "replay", "dataset": str(ds)},
        "strobe": {"type": "replay", "dataset": str(ds)},
        "camera": {"type": "replay", "dataset": str(ds)},
        "detector": {"type": "paper"},
        "alarms": [{"type": "collect"}],
        "monitor": {"tolerance": {"box_um": {"x": [500.0, 501.0]}}},  # every droplet out of box
    }, build_registry(make_plugin_manager([CollectorPlugin()])), "replayed.yaml")
    Collector.instances.clear()
    rig = build_rig(config, build_registry(make_plugin_manager([CollectorPlugin()])))
    rig.stage.move_to(0.0, 0.0, 0.0)
    recorder = Recorder(root / "run.sqlite")
    dispatcher = Dispatcher(rig.alarms, root / "outbox.sqlite", DeliveryPolicy(drain_timeout_s=5))
    monitor = Monitor(rig, load_calibration(root / "cal.yaml"), config.core.monitor, recorder,
                      dispatcher)
    stats = monitor.run(6)
    dispatcher.close()
    recorder.close()
    rig.close()
    assert stats.cycles == 6
    got = Collector.instances[-1].got
    faults = [e for e in got if e.kind is EventKind.CAMERA_FAULT]
    assert len(faults) == 2 and all(any(c in e.message for c in corrupt) for e in faults)
    db = sqlite3.connect(root / "run.sqlite")
    recorded = db.execute("SELECT kind, message, details FROM events ORDER BY rowid").fetchall()
    assert [(e.kind.value, e.message) for e in got] == [(k, m) for k, m, _ in recorded]
    for e, (_, _, details) in zip(got, recorded):
        sent = {k: v for k, v in e.details.items() if k != "event_id"}
        assert sent == json.loads(details)
    statuses = [r[0] for r in db.execute("SELECT status FROM droplets ORDER BY rowid")]
    assert len(statuses) == 12 and statuses.count("no_frame") == 2
    assert statuses.count("ok") == 10

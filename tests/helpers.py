"""A minimal plugin for host and config tests, added per test (datasette's pattern)."""

from typing import Literal

import numpy as np
from pydantic import Field

from dropwatch import Registration, Settings, hookimpl


class ToySettings(Settings):
    speed_um_s: float = Field(100.0, description="How fast it pretends to move.")
    mode: Literal["a", "b"] = Field("a", description="A choice.")


class Toy:
    def __init__(self, settings, context):
        self.settings = settings

    def move_to(self, x_um, y_um, z_um): ...
    def wait_settled(self, timeout_s): ...
    def position_um(self): return (0.0, 0.0, 0.0)
    def set_timing(self, delay_us, pulse_width_us): ...
    def arm(self): ...
    def fire(self): ...
    def grab(self, timeout_s): raise TimeoutError("toy")
    def detect(self, image, views, polarity): return []
    def deliver(self, event): ...
    def close(self): ...


class ToyPlugin:
    @hookimpl
    def dropwatch_stages(self):
        yield Registration("toy", Toy, ToySettings, "A toy stage.")

    @hookimpl
    def dropwatch_strobes(self):
        yield Registration("toy", Toy, ToySettings, "A toy strobe.")

    @hookimpl
    def dropwatch_cameras(self):
        yield Registration("toy", Toy, ToySettings, "A toy camera.")

    @hookimpl
    def dropwatch_detectors(self):
        yield Registration("toy", Toy, ToySettings, "A toy detector.")

    @hookimpl
    def dropwatch_alarms(self):
        yield Registration("toy", Toy, ToySettings, "A toy alarm.")


def toy_config() -> dict:
    return {
        "rig": {"name": "toy"},
        "scene": {"polarity": "dark",
                  "views": {"real": [0, 0, 32, 48], "mirror": [32, 0, 32, 48]}},
        "stage": {"type": "toy"},
        "strobe": {"type": "toy"},
        "camera": {"type": "toy", "speed_um_s": 5},
        "detector": {"type": "toy"},
        "alarms": [{"type": "toy"}],
    }


def sim_rig_config() -> dict:
    """A minimal config of the simulated rig, views side by side, the ``paper`` detector: what
    the sim plugin's settings tests build on (a fresh dict each call)."""
    return {
        "rig": {"name": "sim"},
        "scene": {"polarity": "dark", "views": {"real": [0, 0, 320, 480],
                                                "mirror": [320, 0, 320, 480]}},
        "stage": {"type": "sim"}, "strobe": {"type": "sim"}, "camera": {"type": "sim"},
        "detector": {"type": "paper"},
    }


def monitor_rig(data: dict, tmp_path, cycles: int, on_cycle=None, delivery=None):
    """Calibrate the rig of config ``data`` (a parsed YAML mapping) and monitor it for
    ``cycles`` cycles, recording to ``tmp_path/run.sqlite`` and delivering through an outbox
    there, with the config's process section and policy; returns the dispatcher, closed."""
    from dropwatch.config import parse_config
    from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
    from dropwatch.monitor.calibration_procedure import calibrate_rig, visit
    from dropwatch.monitor.loop import Monitor
    from dropwatch.monitor.rig import build_rig
    from dropwatch.plugin_host import build_registry, make_plugin_manager
    from dropwatch.process.nozzle_process import for_config
    from dropwatch.storage.recorder import Recorder

    registry = build_registry(make_plugin_manager())
    config = parse_config(data, registry, "rig.yaml")
    rig = build_rig(config, registry)
    try:
        cal = calibrate_rig(rig, config)
        visit(rig, config.core.calibration.centre_um, 20.0, 1.0)
        recorder = Recorder(tmp_path / "run.sqlite")
        dispatcher = Dispatcher(rig.alarms, tmp_path / "outbox.sqlite",
                                delivery or DeliveryPolicy(backoff_initial_s=0.02,
                                                           backoff_max_s=0.1, drain_timeout_s=15))
        monitor = Monitor(rig, cal, config.core.monitor, recorder, dispatcher,
                          process=for_config(config.core, rig.policy))
        monitor.run(cycles, on_cycle=on_cycle)
        dispatcher.close()
        monitor.flush()
        recorder.close()
    finally:
        rig.close()
    return dispatcher


def look_at_camera(centre_um, target_um, f_px=20000.0, pp=(320.0, 240.0), up=(0, 0, 1)):
    """A pinhole P = K R [I | -C] looking from ``centre_um`` at ``target_um``."""
    c = np.asarray(centre_um, float)
    z = np.asarray(target_um, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[f_px, 0, pp[0]], [0, f_px, pp[1]], [0, 0, 1]])
    return K @ R @ np.hstack([np.eye(3), -c[:, None]])

"""What every benchmark shares: the simulated rig, its calibration, frames rendered once and
kept in memory, and the detector plugins under test.

The rig is the embedded simulated one (``configs/sim.yaml``; another sim config may be given),
calibrated the way ``dropwatch run`` does it
(:func:`dropwatch.monitor.calibration_procedure.calibrate_rig`), then
parked at the monitoring position; the frames are cycles of the monitor's two strobe delays,
each with the exact image centres the simulator drew (``frame.truth["centres_px"]``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from dropwatch.config import Config, load_config
from dropwatch.geometry.calibration import Calibration
from dropwatch.monitor.calibration_procedure import calibrate_rig, visit
from dropwatch.monitor.rig import Rig, build_rig
from dropwatch.plugin_host import Registry, build_registry, make_plugin_manager
from dropwatch.types import Frame

FAST = "fast"  # the detector type under test; ``paper`` stands in until it is installed
WINDOW_PX = 48  # tracking window edge


@dataclass
class Bench:
    config: Config
    registry: Registry
    rig: Rig
    calibration: Calibration
    frames: list[Frame]  # cycles of (delays_us[0], delays_us[1]), in that order
    calibrate_s: float
    render_ms_per_frame: float

    @property
    def views(self):
        return self.rig.views

    @property
    def delays_us(self) -> tuple[float, float]:
        return tuple(self.config.core.monitor.delays_us)

    def close(self) -> None:
        self.rig.close()


def fast_installed(registry: Registry) -> bool:
    return registry.get("detector", FAST) is not None


def make_detector(registry: Registry, rig: Rig, name: str) -> Any:
    """A fresh detector plugin of type ``name`` with its default settings."""
    reg = registry.get("detector", name)
    return reg.factory(reg.settings(), rig.context)


def fast_or_paper(registry: Registry, rig: Rig) -> tuple[Any, str, str]:
    """The ``fast`` detector, or ``paper`` while ``fast`` is not installed: (detector, type used,
    label suffix)."""
    if fast_installed(registry):
        return make_detector(registry, rig, FAST), FAST, ""
    return make_detector(registry, rig, "paper"), "paper", " (fast not installed: paper)"


def setup(config_path: str | None = None, n_cycles: int = 32) -> Bench:
    """Build and calibrate the rig, park it, render ``n_cycles`` cycles (2 frames each)."""
    registry = build_registry(make_plugin_manager())
    config = load_config(config_path, registry)
    for role in ("strobe", "camera"):  # exact centres to check against; flashes to replay
        if config.plugins[role].type != "sim":
            raise SystemExit(f"benchmarks: needs the simulated strobe and camera; "
                             f"{config.source} has {role}.type {config.plugins[role].type!r}")
    rig = build_rig(config, registry)
    core = config.core
    t0 = time.perf_counter()
    calibration = calibrate_rig(rig, config)
    calibrate_s = time.perf_counter() - t0
    visit(rig, core.monitor.stage_um or core.calibration.centre_um,
          core.calibration.approach_um, core.calibration.settle_timeout_s)
    m = core.monitor
    frames = []
    t0 = time.perf_counter()
    for _ in range(n_cycles):
        for delay_us in m.delays_us:
            rig.strobe.set_timing(delay_us, m.pulse_width_us)
            getattr(rig.strobe, m.trigger)()
            frames.append(rig.camera.grab(m.grab_timeout_s))
    render_ms = 1e3 * (time.perf_counter() - t0) / max(len(frames), 1)
    return Bench(config, registry, rig, calibration, frames, calibrate_s, render_ms)

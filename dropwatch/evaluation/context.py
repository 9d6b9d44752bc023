"""What a report section gets (the rig, its calibration, the mode) and what it gives back."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Callable

from dropwatch.config import Config, parse_config
from dropwatch.evaluation import rig_variants
from dropwatch.geometry.calibration import Calibration
from dropwatch.monitor.calibration_procedure import calibrate_rig, visit
from dropwatch.monitor.rig import Rig, build_rig
from dropwatch.plugin_host import Registry
from dropwatch.simulation import ErrorSource


def deep_merge(base: dict, changes: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


@dataclass
class EvalContext:
    """The config under evaluation and the means to build rigs from it.

    ``quick`` asks sections for fewer points and repeats (tests, previews); ``progress(label,
    done, total)`` reports long steps. ``dataset`` is set when the report is made from a
    recorded dataset instead of a rig (a :class:`.dataset.DatasetSource`): rigs are then
    replay rigs over it and the calibration is made from its rows.
    """

    config: Config
    registry: Registry
    quick: bool = False
    progress: Callable[[str, int, int], None] = lambda label, done, total: None
    _calibration: Calibration | None = None
    dataset: Any = None  # a dataset.DatasetSource, or None for a live/simulated rig

    def variant(self, changes: dict) -> Config:
        """The config with ``changes`` merged into its raw YAML (e.g. ``{"camera":
        {"ambient_light": 0.3}}``), validated again."""
        return parse_config(deep_merge(self.config.raw, changes), self.registry,
                            f"{self.config.source} (variant)")

    def at_rest(self, config: Config | None = None) -> Config:
        """``config`` (default ctx's) with the droplet at rest, where the strobe can be told so
        (a simulated strobe's droplet jitter, :data:`ErrorSource.DROPLET_JITTER`, off):
        repeatability is of a droplet that does not move, as in the R&R study; a real strobe's
        droplets are as steady as they are, so its config is returned as it is."""
        config = config or self.config
        try:
            changes = rig_variants.switch_off(config, self.registry, ErrorSource.DROPLET_JITTER)
        except rig_variants.NotSimulated:
            return config
        return parse_config(deep_merge(config.raw, changes), self.registry,
                            f"{config.source} (droplet at rest)")

    def park_frames(self, rig: Rig, n: int) -> list:
        """``n`` frames of the droplet with the stage parked where monitoring parks it."""
        c = self.config.core
        visit(rig, c.monitor.stage_um or c.calibration.centre_um, c.calibration.approach_um,
              c.calibration.settle_timeout_s)
        rig.strobe.set_timing(c.calibration.delay_us, c.monitor.pulse_width_us)
        frames = []
        for i in range(n):
            getattr(rig.strobe, c.monitor.trigger)()
            frames.append(rig.camera.grab(c.monitor.grab_timeout_s))
            self.progress("frames at rest", i + 1, n)
        return frames

    def rig(self, config: Config | None = None) -> Rig:
        """A freshly built rig (the caller closes it)."""
        if self.dataset is not None and config is None:  # the recorded frames are the rig
            return self.dataset.rig(self)
        return build_rig(config or self.config, self.registry)

    def calibrate(self, rig: Rig, config: Config | None = None) -> Calibration:
        return calibrate_rig(rig, config or self.config)

    def calibration(self) -> Calibration:
        """The calibration of the config's own rig, made once per report."""
        if self._calibration is None and self.dataset is not None:
            self._calibration = self.dataset.calibrate(self)  # from the dataset's own rows
        if self._calibration is None:
            rig = self.rig()
            try:
                self._calibration = self.calibrate(rig)
            finally:
                rig.close()
        return self._calibration

    def n(self, full: int, quick: int) -> int:
        """A count of points or repeats: ``full`` normally, ``quick`` in quick mode."""
        return quick if self.quick else full

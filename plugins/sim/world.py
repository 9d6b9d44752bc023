"""The simulated world one run's sim stage, strobe and camera share.

Whichever sim plugin is built first creates it in ``context.shared["sim.world"]``; the others
find it there. It holds the stage mechanics, the strobe's timing and queued flashes, the jetting
physics (on a head, each nozzle's: :mod:`.head`), the droplet counter, the rig geometry (once
the camera is built) and the random streams, all seeded from ``context.seed``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from dropwatch.api import RigContext

from .flight import FlightModel
from .head import SimHead
from .optics import CatadioptricRig

WORLD_KEY = "sim.world"
MAX_QUEUED_FLASHES = 8  # like a camera's frame buffer: older unread exposures are dropped


class StageMechanics:
    """A stepper stage without encoders: it reports the commanded position, while the carriage
    lags by a dead band (backlash) after a reversal and lands with a random error.

    Dead-band model per axis: the carriage stays put until the command is more than half the
    backlash away, then follows at that distance. Approaching a point from below leaves it
    backlash/2 short, from above backlash/2 beyond: the two differ by the full backlash, while
    repeated approaches from one side repeat.
    """

    def __init__(self, start_um=(0.0, 0.0, 0.0)) -> None:
        self.backlash_um = np.zeros(3)
        self.error_sigma_um = 0.0
        self.travel_um = math.inf
        self.settle_time_s = 0.0
        self.commanded_um = np.asarray(start_um, dtype=float).copy()
        self._carriage_um = self.commanded_um.copy()  # the mechanics, before the random error
        self._error_um = np.zeros(3)
        self.move_started_s = -math.inf

    def configure(self, *, backlash_um, error_sigma_um: float, travel_um: float,
                  settle_time_s: float, start_um) -> None:
        self.backlash_um = np.asarray(backlash_um, dtype=float)
        self.error_sigma_um = float(error_sigma_um)
        self.travel_um = float(travel_um)
        self.settle_time_s = float(settle_time_s)
        self.commanded_um = np.asarray(start_um, dtype=float).copy()
        self._carriage_um = self.commanded_um.copy()
        self._error_um = np.zeros(3)

    @property
    def actual_um(self) -> np.ndarray:
        """Where the nozzle tip really is."""
        return self._carriage_um + self._error_um

    def move(self, target_um, rng: np.random.Generator) -> None:
        target = np.asarray(target_um, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(f"stage target must be three finite numbers, got {target_um!r}")
        if np.any(np.abs(target) > self.travel_um):
            where = ", ".join(f"{v:g}" for v in target)
            raise ValueError(f"sim stage: target ({where}) µm is outside the travel "
                             f"±{self.travel_um:g} µm")
        half = self.backlash_um / 2.0
        gap = target - self._carriage_um
        self._carriage_um = np.where(gap > half, target - half,
                                     np.where(gap < -half, target + half, self._carriage_um))
        self._error_um = rng.standard_normal(3) * self.error_sigma_um
        self.commanded_um = target.copy()
        self.move_started_s = time.monotonic()


@dataclass(frozen=True)
class Flash:
    """One jet and its flash, queued for the camera."""

    delay_us: float
    pulse_width_us: float
    droplet_number: int
    nozzles: tuple[int, ...] = ()  # on a head: the layout indices of the nozzles that jet


class SimWorld:
    def __init__(self, seed: int | None = None) -> None:
        # Independent streams, so e.g. an extra stage move does not change the image noise.
        # The fourth, the head's nozzle traits, leaves the first three as they were before it.
        stage_seq, flight_seq, noise_seq, self.head_seed = np.random.SeedSequence(seed).spawn(4)
        self.rng_stage = np.random.default_rng(stage_seq)
        self.rng_flight = np.random.default_rng(flight_seq)
        self.rng_noise = np.random.default_rng(noise_seq)
        self.stage = StageMechanics()
        self.flight = FlightModel()
        self.rig: CatadioptricRig | None = None  # set by the sim camera
        self.timing: tuple[float, float] | None = None  # (delay_us, pulse_width_us) for next jet
        self.droplets_jetted = 0
        # The print head's offset the printer applied for corrections (its work offset): the
        # nozzle sits here relative to where the stage puts it.
        self.head_offset_um = np.zeros(3)
        self.head: SimHead | None = None  # a head of many nozzles (set by the sim strobe)
        self._flashes: deque[Flash] = deque(maxlen=MAX_QUEUED_FLASHES)

    def jet(self) -> Flash:
        """Jet one droplet with the current timing and queue its flash for the camera."""
        if self.timing is None:
            raise RuntimeError("sim strobe: call set_timing(delay_us, pulse_width_us) before "
                               "arm() or fire()")
        self.droplets_jetted += 1
        pattern = self.head.pattern if self.head is not None else ()
        flash = Flash(self.timing[0], self.timing[1], self.droplets_jetted, pattern)
        self._flashes.append(flash)
        return flash

    def next_flash(self) -> Flash | None:
        return self._flashes.popleft() if self._flashes else None


def world_for(context: RigContext) -> SimWorld:
    """The run's shared world, created on first use from the context's seed."""
    shared = context.shared if context.shared is not None else {}
    world = shared.get(WORLD_KEY)
    if world is None:
        world = SimWorld(context.seed)
        shared[WORLD_KEY] = world
        context.shared = shared
    return world

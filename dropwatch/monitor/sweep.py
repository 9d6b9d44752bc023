"""The drop-formation sweep behind ``dropwatch sweep``: on a calibrated rig, step the strobe delay
from the jetting pulse to the landing, then a setting a plugin exposes (the drive voltage), and
measure the droplet at every step.

First a reference: ``frames`` cycles at the monitor's two delays give the velocity (the loop's
two-delay method, :func:`dropwatch.geometry.stereo.velocity_m_s`), the nozzle tip (each cycle's
first position traced back along it, as the process traces it) and the landing (the flight from
the tip to the substrate ``standoff_um`` below, :func:`dropwatch.process.landing.land_one`),
which is where the delay sweep ends by default.

Delay steps: per step, ``frames`` frames at one delay; per frame the droplet located by the
rig's detector (or, where it cannot be told from the nozzle, the reference flight's prediction,
projected into the views), its size (:func:`size_beside_satellites`) and formation
(:func:`analyse_formation`); per step the medians, the speed between this step's mean position
and the next one's, and over the steps the break-off (:func:`detect_break_off`).

Setting steps: per step, ``frames`` cycles at the monitor's two delays: speed, size, formation,
and how many satellites merge before landing (:func:`predict_merges`). The setting is put back
as it was when the sweep ends, whatever ends it.

No step stops the sweep: a frame that is lost or a droplet not found is counted, and a step
with nothing measured says why in its ``message``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from dropwatch.geometry.stereo import velocity_m_s
from dropwatch.hookspecs import SweepSetting
from dropwatch.sizing.formation import Formation, analyse_formation
from dropwatch.process.formation_timing import detect_break_off, predict_merges
from dropwatch.sizing.formation_size import size_beside_satellites
from dropwatch.monitor.locate import detect_views, locate
from dropwatch.process.landing import land_one
from dropwatch.reasons import error_text
from dropwatch.types import DetectStatus, DropletStatus, ViewResult
from dropwatch.units import m_s_to_um_per_us

log = logging.getLogger(__name__)

COLUMNS = ("sweep", "step", "delay_us", "drive_voltage_V", "frames", "located", "predicted",
           "x_um", "y_um", "z_um", "speed_m_s", "diameter_um", "volume_pl",
           "attached_fraction", "ligament_length_um", "break_off_us", "satellites",
           "satellite_volume_pl", "satellite_volume_fraction", "satellites_merging", "message")
_NAN = math.nan


class SweepError(Exception):
    """The sweep cannot start (no reference droplet, no setting to step): one line."""


@dataclass(frozen=True)
class SweepPlan:
    """What to step: ``delays_us`` (empty: no delay sweep), ``drive_V`` (empty: no drive
    sweep), ``frames`` per step, the flash width, the monitor's two delays for speed, the
    trigger (``fire`` or ``arm``), the grab timeout and the substrate's stand-off."""

    delays_us: tuple[float, ...]
    drive_V: tuple[float, ...]
    frames: int
    pulse_width_us: float
    pair_delays_us: tuple[float, float]
    trigger: str = "fire"
    grab_timeout_s: float = 2.0
    standoff_um: float = 1000.0


@dataclass(frozen=True)
class Reference:
    """The reference flight: velocity (m/s), nozzle tip (stage µm, traced), the substrate's
    height (µm) and the flight from the tip to it (µs: the landing delay)."""

    velocity_m_s: np.ndarray
    tip_um: np.ndarray
    substrate_z_um: float
    landing_us: float

    def position_at(self, delay_us: float) -> np.ndarray:
        return self.tip_um + float(m_s_to_um_per_us(1.0)) * self.velocity_m_s * delay_us


@dataclass
class Shot:
    """One frame's measurement (``frame`` None: lost, ``why`` says so)."""

    frame: object = None
    why: str = ""
    results: list | None = None
    position_um: np.ndarray | None = None
    predicted: bool = False
    size: object = None
    formation: Formation | None = None


@dataclass
class SweepResult:
    reference: Reference
    rows: list[dict] = field(default_factory=list)
    strips: list[tuple[float, object]] = field(default_factory=list)  # (delay_us, Frame)
    break_off: object = None


def sweep_settings(pm, objects: dict) -> dict[str, SweepSetting]:
    """The settings every plugin exposes for the built ``objects`` (role → object), by name."""
    found: dict[str, SweepSetting] = {}
    for role, obj in objects.items():
        for answer in pm.hook.dropwatch_sweep_settings(role=role, obj=obj):
            for setting in answer or ():
                if setting.name in found:
                    raise SweepError(f"two plugins expose the sweep setting {setting.name!r}")
                found[setting.name] = setting
    return found


class Sweeper:
    """Runs a :class:`SweepPlan` on a built ``rig`` with its calibration ``cal``."""

    def __init__(self, rig, cal, plan: SweepPlan,
                 progress: Callable[[int, int], None] | None = None) -> None:
        self.rig, self.cal, self.plan, self.pair = rig, cal, plan, cal.pair()
        self.progress = progress
        self._done, self._total = 0, 0

    # --- frames --------------------------------------------------------------------------

    def shoot(self, delay_us: float) -> Shot:
        p = self.plan
        try:
            frame = self.rig.flash(delay_us, p.pulse_width_us, p.trigger, p.grab_timeout_s)
        except Exception as exc:  # a lost frame is this frame's, not the sweep's end
            return Shot(why=f"no frame at {delay_us:g} µs: {error_text(exc)}")
        shot = Shot(frame)
        results = detect_views(self.rig.detector, frame.image, self.rig.views, self.rig.polarity)
        d = locate(results, self.pair, cycle=0, frame=frame)
        if d.status is DropletStatus.OK:
            shot.position_um, shot.results = np.asarray(d.position_um, float), results
        else:
            shot.why, shot.results = f"not located ({d.status.value})", results
        return shot

    def analyse(self, shot: Shot, tip_um, *, sized: bool = True) -> None:
        if shot.position_um is None:
            return
        rig = self.rig
        if sized:
            shot.size = size_beside_satellites(shot.frame.image, rig.views, shot.results,
                                               rig.polarity, self.cal, shot.position_um)
        shot.formation = analyse_formation(shot.frame.image, rig.views, shot.results,
                                           rig.polarity, self.cal, shot.position_um, tip_um,
                                           size=shot.size)

    def predicted(self, shot: Shot, ref: Reference, delay_us: float) -> None:
        """A frame whose droplet the detector could not tell (on the nozzle, say): the reference
        flight's position at mid-flash, projected into the views, stands in for it."""
        if shot.frame is None or shot.position_um is not None:
            return
        X = ref.position_at(delay_us + self.plan.pulse_width_us / 2.0)
        shot.results = [ViewResult(v.name, DetectStatus.OK, *map(float, self.cal.project(
            v.name, X))) for v in self.rig.views]
        shot.position_um, shot.predicted = X, True

    def _tick(self) -> None:
        self._done += 1
        if self.progress:
            self.progress(self._done, self._total)

    # --- the sweep -----------------------------------------------------------------------

    def reference(self) -> Reference:
        d1, d2 = self.plan.pair_delays_us
        velocities, tips = [], []
        for _ in range(self.plan.frames):
            a, b = self.shoot(d1), self.shoot(d2)
            if a.position_um is None or b.position_um is None:
                continue
            v = velocity_m_s(a.position_um, b.position_um, d1, d2)
            velocities.append(v)
            tips.append(a.position_um - float(m_s_to_um_per_us(1.0)) * v * d1)
        if not velocities:
            raise SweepError(f"no droplet was located at both monitor delays ({d1:g}, {d2:g} "
                             f"µs) in {self.plan.frames} cycles: nothing to sweep from")
        v, tip = np.mean(velocities, axis=0), np.mean(tips, axis=0)
        substrate = float(tip[2]) - self.plan.standoff_um
        landed = land_one(tip, v, substrate)
        if landed is None:
            raise SweepError(f"the droplets (velocity {np.round(v, 3).tolist()} m/s) never "
                             f"reach the substrate {self.plan.standoff_um:g} µm below the tip")
        return Reference(v, tip, substrate, landed[2])

    def run(self, ref: Reference, setting: SweepSetting | None = None) -> SweepResult:
        """The plan's delay steps, then its drive steps through ``setting``, from the
        reference flight ``ref`` (:meth:`reference`)."""
        p = self.plan
        self._total = p.frames * (len(p.delays_us) + 2 * len(p.drive_V))
        self._done = 0
        result = SweepResult(ref)
        if p.delays_us:
            self._delay_sweep(ref, result)
        if p.drive_V:
            if setting is None:
                raise SweepError("no plugin exposes drive_voltage_V for the rig's strobe")
            self._drive_sweep(ref, setting, result)
        return result

    def _delay_sweep(self, ref: Reference, result: SweepResult) -> None:
        steps = []
        for i, delay in enumerate(self.plan.delays_us):
            shots = []
            for _ in range(self.plan.frames):
                shot = self.shoot(delay)
                self.predicted(shot, ref, delay)
                self.analyse(shot, ref.tip_um, sized=not shot.predicted)
                shots.append(shot)
                self._tick()
            first = next((s.frame for s in shots if s.frame is not None), None)
            if first is not None:
                result.strips.append((delay, first))
            steps.append((delay, shots))
        rows = [step_row("delay", i, shots, delay_us=delay) for i, (delay, shots)
                in enumerate(steps)]
        _speeds_between_steps(rows)
        attached = [_majority(r["attached_fraction"]) for r in rows]
        result.break_off = detect_break_off([r["delay_us"] for r in rows], attached)
        for r in rows:
            r["break_off_us"] = result.break_off.break_off_us
        result.rows += rows

    def _drive_sweep(self, ref: Reference, setting: SweepSetting, result: SweepResult) -> None:
        d1, d2 = self.plan.pair_delays_us
        before = setting.get()
        try:
            for i, volts in enumerate(self.plan.drive_V):
                try:
                    setting.set(volts)
                except ValueError as exc:
                    result.rows.append({"sweep": "drive", "step": i, "drive_voltage_V": volts,
                                        "frames": 0, "message": f"{setting.name} {volts:g}: "
                                        f"{error_text(exc, typed=False)}"})
                    self._done += 2 * self.plan.frames
                    continue
                shots, speeds, merging = [], [], []
                for _ in range(self.plan.frames):
                    a, b = self.shoot(d1), self.shoot(d2)
                    self._tick()
                    self._tick()
                    if a.position_um is not None and b.position_um is not None:
                        v = velocity_m_s(a.position_um, b.position_um, d1, d2)
                        tip = a.position_um - float(m_s_to_um_per_us(1.0)) * v * d1
                        speeds.append(float(np.linalg.norm(v)))
                        self.analyse(a, tip)
                        self.analyse(b, tip, sized=False)
                        if a.formation.ok and b.formation.ok:
                            merges = predict_merges(
                                a.formation, b.formation, d1, d2, a.position_um,
                                b.position_um, float(tip[2]) - self.plan.standoff_um,
                                main_diameter_um=getattr(a.size, "diameter_um", 0.0))
                            merging.append(sum(m.merges_before_landing for m in merges))
                    shots.append(a)
                row = step_row("drive", i, shots, drive_voltage_V=volts, delay_us=d1)
                row["speed_m_s"] = _median(speeds)
                row["satellites_merging"] = _median(merging)
                result.rows.append(row)
        finally:
            setting.set(before)


def _median(values) -> float:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.median(vals)) if vals else _NAN


def _majority(fraction: float) -> bool | None:
    return None if not math.isfinite(fraction) else fraction >= 0.5


def step_row(sweep: str, step: int, shots: Sequence[Shot], **keys) -> dict:
    """One CSV row of a step's shots: medians over the frames that measured each figure."""
    located = [s for s in shots if s.position_um is not None]
    forms = [s.formation for s in located if s.formation is not None and s.formation.ok]
    sizes = [s.size for s in located if s.size is not None and s.size.ok]
    row = {"sweep": sweep, "step": step, **keys, "frames": len(shots),
           "located": sum(not s.predicted for s in located),
           "predicted": sum(s.predicted for s in located)}
    measured = [s.position_um for s in located if not s.predicted]
    if measured:  # a predicted position is the reference flight's, not a measurement
        mean = np.mean(measured, axis=0)
        row.update(x_um=mean[0], y_um=mean[1], z_um=mean[2])
    row.update(diameter_um=_median(s.diameter_um for s in sizes),
               volume_pl=_median(s.volume_pl for s in sizes),
               attached_fraction=(float(np.mean([f.attached for f in forms]))
                                  if forms and all(f.attached is not None for f in forms)
                                  else _NAN),
               ligament_length_um=_median(f.ligament_length_um for f in forms),
               satellites=_median(f.count for f in forms),
               satellite_volume_pl=_median(f.satellite_volume_pl for f in forms),
               satellite_volume_fraction=_median(f.satellite_volume_fraction for f in forms))
    why = sorted({s.why for s in shots if s.why} | {s.size.why for s in located
                                                     if s.size is not None and not s.size.ok}
                 | {s.formation.why for s in located
                    if s.formation is not None and not s.formation.ok})
    row["message"] = "; ".join(why)
    return row


def _speeds_between_steps(rows: list[dict]) -> None:
    """Each delay step's speed: from its mean position to the next step's (the last step's
    from the one before), by the two-delay method."""
    pos = [(r["delay_us"], np.array([r.get("x_um", _NAN), r.get("y_um", _NAN),
                                     r.get("z_um", _NAN)], float)) for r in rows]
    for i, r in enumerate(rows):
        j, k = (i, i + 1) if i + 1 < len(rows) else (i - 1, i)
        if j < 0:
            r["speed_m_s"] = _NAN
            continue
        (t1, p1), (t2, p2) = pos[j], pos[k]
        r["speed_m_s"] = float(np.linalg.norm(velocity_m_s(p1, p2, t1, t2)))

"""Droplets of chosen size on the simulated rig, each frame sized by every method against the
frame's truth: the measurements behind the ``size`` section (:mod:`.size`).

A *shot* is one frame of one droplet: the stage at a point of the calibrated cube, the droplet of
a nominal diameter (the equivalent sphere's) and aspect (vertical ÷ horizontal axis, volume
kept), in one polarity, detected, triangulated and then sized by

- ``full``: :func:`dropwatch.sizing.fitted_size.droplet_size`, the blur-aware fit that
  ``dropwatch measure`` runs;
- ``sizer``: :class:`dropwatch.sizing.droplet_sizer.DropletSizer`, the loop's, one per rig,
  warmed up on a droplet at the first point (:func:`warm_up`) as the loop's is by its run's
  first, then sizing the droplets at every point from that one fit (its hot path: a nozzle
  that moves, or several nozzles, across the field);
- ``sizer_parked``: a fresh ``DropletSizer`` warmed up at each point, as the loop's with the
  stage parked there;
- ``naive``: the 50 %-contour extents of the same silhouettes (no blur correction), at the same
  local scales, as the ellipsoid spanned by the two views: π/6 · w_real · w_mirror · h, with h
  the mean of the two views' heights.

The droplet's size is set through the strobe's simulated conditions (the droplet's diameter
and, for spheroids, its aspect; :func:`strobe_changes` says why not when the rig's strobe
cannot set them). The truth is the frame's ``volume_pl`` when the
simulator reports one, else the sphere of the nominal diameter (the aspect keeps the volume).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from dropwatch.config import Config
from dropwatch.evaluation import rig_variants
from dropwatch.evaluation.context import EvalContext
from dropwatch.geometry.droplet_size import UM3_PER_PL, calibration_scales
from dropwatch.monitor.calibration_procedure import visit
from dropwatch.sizing.droplet_sizer import DropletSizer
from dropwatch.sizing.fitted_size import VIEWS, droplet_size, view_silhouette
from dropwatch.monitor.locate import detect_views, locate
from dropwatch.simulation import Condition, ErrorSource
from dropwatch.types import DropletStatus

METHODS = ("full", "sizer", "sizer_parked", "naive")
PRODUCT = METHODS[:3]  # the methods the targets are for; the naive one is shown beside them
# The detector's size gate (every detector's min_diameter_um) is set below the smallest droplet
# measured, at this fraction of it: the default gate (30 µm) calls a 20 µm droplet a satellite.
DETECTOR_GATE_FRACTION = 0.75


@dataclass
class Shot:
    """One droplet's frame: what was rendered (nominal diameter, aspect, polarity, stage point,
    the truth's volume and each view's blur σ) and each method's volume (NaN with ``why``
    where it could not), with its seconds."""

    diameter_um: float
    aspect: float
    polarity: str
    point_um: tuple[float, float, float]
    true_volume_pl: float
    true_blur_px: dict[str, float]
    volume_pl: dict[str, float] = field(default_factory=dict)
    why: dict[str, str] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    fitted_blur_px: dict[str, float] = field(default_factory=dict)

    def error_pct(self, method: str) -> float:
        """The method's volume error against the truth, % (NaN where it did not measure)."""
        return 100.0 * (self.volume_pl.get(method, math.nan) / self.true_volume_pl - 1.0)


def sphere_volume_pl(diameter_um: float) -> float:
    return math.pi / 6.0 * diameter_um**3 / UM3_PER_PL


# The strobe's conditions the section sets: a droplet's size and, for spheroids, its shape.
SHAPE = (Condition.DROPLET_DIAMETER_UM, Condition.DROPLET_VOLUME_PL, Condition.DROPLET_ASPECT,
         Condition.ASPECT_AMPLITUDE)


def strobe_changes(config: Config, registry, diameter_um: float,
                   aspect: float = 1.0) -> dict | str:
    """The config changes that make ``config``'s strobe jet droplets of ``diameter_um`` (and
    ``aspect``, when not 1, at rest: no oscillation), or the reason it cannot (a sentence)."""
    values = {Condition.DROPLET_DIAMETER_UM: float(diameter_um),
              Condition.DROPLET_VOLUME_PL: None}  # a configured volume would override it
    if aspect != 1.0:
        values.update({Condition.DROPLET_ASPECT: float(aspect),
                       Condition.ASPECT_AMPLITUDE: 0.0})
    try:
        return rig_variants.set_conditions(config, registry, values)
    except rig_variants.NotSimulated as exc:
        return str(exc)


def detector_changes(config: Config, smallest_um: float) -> dict:
    """The detector's size gate below ``smallest_um`` (when it has one and it is above)."""
    detector = config.plugins["detector"]
    gate = getattr(detector.settings, "min_diameter_um", None)
    if gate is None or gate < DETECTOR_GATE_FRACTION * smallest_um:
        return {}
    return {"detector": {"min_diameter_um": DETECTOR_GATE_FRACTION * smallest_um}}


def without_distortion(ctx: EvalContext) -> Config | str:
    """ctx's config with the lens distortion switched off, or why it cannot be."""
    try:
        changes = rig_variants.switch_off(ctx.config, ctx.registry, ErrorSource.LENS_DISTORTION)
    except rig_variants.NotSimulated as exc:
        return str(exc)
    return ctx.variant(changes)


def naive_volume_pl(sils: dict, cal, position_um) -> float:
    """The 50 %-contour method: see the module's docstring. NaN when a silhouette is missing."""
    if not all(name in sils and sils[name].ok for name in VIEWS):
        return math.nan
    scales = calibration_scales(cal, position_um)
    w = [sils[v].naive_width_px * scales[v].u_um_per_px for v in VIEWS]
    h = [sils[v].naive_height_px * scales[v].v_um_per_px for v in VIEWS]
    return math.pi / 6.0 * w[0] * w[1] * float(np.mean(h)) / UM3_PER_PL


def _timed(results: dict, seconds: dict, key: str, fn):
    t0 = time.perf_counter()
    results[key] = fn()
    seconds[key] = time.perf_counter() - t0
    return results[key]


def measure_frame(rig, frame, cal, pair, sizers: dict[str, DropletSizer], shot: Shot) -> Shot:
    """Detect, locate and size ``frame``'s droplet by every method into ``shot``."""
    results = detect_views(rig.detector, frame.image, rig.views, rig.polarity)
    droplet = locate(results, pair, cycle=0, frame=frame)
    if droplet.status is not DropletStatus.OK:
        problems = "; ".join(f"{r.view}: {r.status.value} ({r.message})" for r in results
                             if not r.ok) or droplet.status.value
        for method in METHODS:
            shot.volume_pl[method], shot.why[method] = math.nan, f"not located: {problems}"
        return shot
    position = droplet.position_um
    out: dict = {}
    full = _timed(out, shot.seconds, "full", lambda: droplet_size(
        frame.image, rig.views, results, rig.polarity, cal, position))
    shot.volume_pl["full"], shot.why["full"] = full.volume_pl, full.why
    for method, sizer in sizers.items():
        size = _timed(out, shot.seconds, method, lambda: sizer.size(
            frame.image, rig.views, results, position))
        shot.volume_pl[method], shot.why[method] = size.volume_pl, size.why
    sils = full.silhouettes or {}
    if not all(v in sils for v in VIEWS):  # the full fit stopped before them: measure them
        by_view = {r.view: r for r in results}
        rects = {v.name: v for v in rig.views}
        sils = {v: view_silhouette(frame.image, rects[v], by_view[v], rig.polarity)
                for v in VIEWS}
    naive = _timed(out, shot.seconds, "naive", lambda: naive_volume_pl(sils, cal, position))
    shot.volume_pl["naive"] = naive
    shot.why["naive"] = "" if math.isfinite(naive) else "no silhouette in a view"
    shot.fitted_blur_px = {v: full.blur_px(v) for v in VIEWS}
    return shot


def _true_volume_pl(truth: dict | None, diameter_um: float) -> float:
    value = (truth or {}).get("volume_pl")
    return float(value) if value is not None else sphere_volume_pl(diameter_um)


def _true_blur(truth: dict | None) -> dict[str, float]:
    blur = (truth or {}).get("blur_sigma_px") or {}
    return {v: float(blur.get(v, math.nan)) for v in VIEWS}


def _grab(rig, config: Config):
    c = config.core
    getattr(rig.strobe, c.monitor.trigger)()
    return rig.camera.grab(c.monitor.grab_timeout_s)


def warm_up(rig, frame, pair, *sizers: DropletSizer) -> None:
    """Each of ``sizers`` sizes ``frame``'s droplet, as the loop's does its run's first (the
    sizer fits it in full and then sizes from its moments): the answer is not a shot."""
    results = detect_views(rig.detector, frame.image, rig.views, rig.polarity)
    droplet = locate(results, pair, cycle=0, frame=frame)
    if droplet.status is DropletStatus.OK:
        for sizer in sizers:
            sizer.size(frame.image, rig.views, results, droplet.position_um)


def shoot(ctx: EvalContext, config: Config, cal, points_um, *, diameter_um: float,
          aspect: float, repeats: int = 1) -> list[Shot]:
    """Frames of ``config``'s rig (built fresh, closed after) with the stage at each of
    ``points_um``, ``repeats`` frames at each (the droplet fired again, the stage still), each
    measured by every method with ``cal``."""
    c = config.core
    rig = ctx.rig(config)
    try:
        rig.strobe.set_timing(c.calibration.delay_us, c.monitor.pulse_width_us)
        pair = cal.pair()
        sizers = {"sizer": DropletSizer(rig.polarity, cal)}
        shots = []
        for k, point in enumerate(np.asarray(points_um, dtype=float)):
            visit(rig, point, c.calibration.approach_um, c.calibration.settle_timeout_s)
            # The loop's sizer fits its first droplet: the shots are the ones after it.
            sizers["sizer_parked"] = DropletSizer(rig.polarity, cal)
            warm_up(rig, _grab(rig, config), pair,
                    *sizers.values() if k == 0 else [sizers["sizer_parked"]])
            for _ in range(repeats):
                frame = _grab(rig, config)
                shot = Shot(float(diameter_um), float(aspect), rig.polarity.value,
                            tuple(float(v) for v in point),
                            _true_volume_pl(frame.truth, diameter_um), _true_blur(frame.truth))
                shots.append(measure_frame(rig, frame, cal, pair, sizers, shot))
        return shots
    finally:
        rig.close()

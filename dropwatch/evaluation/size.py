"""Droplet size (issue 16): volume error against the simulated truth for droplets of 20–70 µm at
points across the calibrated cube (so across the field of view and the depth, and the mirror
view defocused to different degrees), both polarities, spheres and spheroids; the repeatability
of a droplet at rest; and the naive 50 %-contour method beside the product's two.

The shots and the methods are :mod:`.size_shots`'s; the targets are :mod:`.targets`'s. The lens
distortion's share is measured by the same grid on the rig with its distortion switched off (and
calibrated again): the simulator draws a droplet's disk without the distortion's change of size,
while the calibration's lens term scales it, so that share is the simulator's, not the method's.
"""

from __future__ import annotations

import math

import numpy as np

from dropwatch.config import Config, parse_config
from dropwatch.evaluation import size_report, targets
from dropwatch.evaluation.context import EvalContext, deep_merge
from dropwatch.evaluation.size_shots import (METHODS, PRODUCT, Shot, detector_changes, shoot,
                                             strobe_changes, without_distortion)
from dropwatch.geometry.calibration import grid_points_um
from dropwatch.storage.report_files import Section

TITLE = "Droplet size and volume against the truth (issue 16)"
DIAMETERS_UM = (20.0, 30.0, 40.0, 50.0, 60.0, 70.0)
QUICK_DIAMETERS_UM = (20.0, 70.0)
POLARITIES = ("dark", "bright")
ASPECTS = (1.0 / 1.3, 1.15, 1.3)  # vertical ÷ horizontal axis: oblate and prolate, up to 1.3
SPHEROID_DIAMETERS_UM = (30.0, 50.0, 70.0)
QUICK_SPHEROID_DIAMETERS_UM = (40.0,)
REPEAT_DIAMETERS_UM = (20.0, 40.0, 70.0)
QUICK_REPEAT_DIAMETERS_UM = (20.0, 70.0)


def grid(ctx: EvalContext) -> np.ndarray:
    """Points across the calibrated cube: 3×3×3 (quick: two opposite corners, the mirror view's
    most and least defocused)."""
    c = ctx.config.core.calibration
    if ctx.quick:
        return grid_points_um(c.centre_um, c.cube_um, 2)[[0, 7]]
    return grid_points_um(c.centre_um, c.cube_um, 3)


def _variant(ctx: EvalContext, base: Config, *changes: dict) -> Config:
    raw = base.raw
    for change in changes:
        raw = deep_merge(raw, change)
    return parse_config(raw, ctx.registry, f"{base.source} (size variant)")


def grid_shots(ctx: EvalContext, base: Config, cal, points, diameters, aspects=(1.0,),
               label: str = "size") -> list[Shot]:
    """Every diameter × aspect × polarity at every point, on rigs of ``base`` measured with
    ``cal`` (the optics are the same whatever the droplet and the polarity)."""
    shots: list[Shot] = []
    gate = detector_changes(base, min(diameters))
    runs = [(d, a, p) for d in diameters for a in aspects for p in POLARITIES]
    for i, (d, a, p) in enumerate(runs):
        config = _variant(ctx, base, strobe_changes(base, ctx.registry, d, a), gate,
                          {"scene": {"polarity": p}})
        shots += shoot(ctx, config, cal, points, diameter_um=d, aspect=a)
        ctx.progress(label, i + 1, len(runs))
    return shots


def error_stats(shots: list[Shot], method: str) -> dict:
    """Over ``shots``: how many the method measured, mean |error| %, max |error| % (and the shot
    it was), mean signed error % (the bias)."""
    errs = np.array([s.error_pct(method) for s in shots])
    ok = np.isfinite(errs)
    out = {"shots": len(shots), "measured": int(ok.sum()),
           "unmeasured": sorted({s.why[method] for s, good in zip(shots, ok) if not good})}
    if not ok.any():
        return out
    e = errs[ok]
    worst = [s for s, good in zip(shots, ok) if good][int(np.argmax(np.abs(e)))]
    out.update(mean_abs_pct=float(np.mean(np.abs(e))), max_abs_pct=float(np.max(np.abs(e))),
               bias_pct=float(np.mean(e)), sd_pct=float(np.std(e, ddof=1)) if e.size > 1 else 0.0,
               worst={"diameter_um": worst.diameter_um, "aspect": worst.aspect,
                      "polarity": worst.polarity, "point_um": list(worst.point_um),
                      "error_pct": worst.error_pct(method)})
    return out


def breakdown(shots: list[Shot], method: str, key) -> dict:
    """Mean |error| % and bias % of ``method`` per value of ``key(shot)``."""
    out = {}
    for value in sorted({key(s) for s in shots}):
        e = np.array([s.error_pct(method) for s in shots if key(s) == value])
        e = e[np.isfinite(e)]
        out[value] = ({"mean_abs_pct": float(np.mean(np.abs(e))), "bias_pct": float(np.mean(e)),
                       "measured": int(e.size)} if e.size else {"measured": 0})
    return out


def summary(shots: list[Shot]) -> dict:
    """Every method's statistics, by diameter, by polarity (and by aspect)."""
    return {m: {"all": error_stats(shots, m),
                "by_diameter_um": breakdown(shots, m, lambda s: s.diameter_um),
                "by_polarity": breakdown(shots, m, lambda s: s.polarity),
                "by_diameter_and_polarity": breakdown(
                    shots, m, lambda s: f"{s.diameter_um:g} µm {s.polarity}"),
                "by_aspect": breakdown(shots, m, lambda s: round(s.aspect, 3))}
            for m in METHODS}


def blur_range(shots: list[Shot]) -> dict:
    """The range of each view's true blur σ (px) the shots covered, and of the fitted one."""
    out = {}
    for view in ("real", "mirror"):
        for kind in ("true", "fitted"):
            v = np.array([getattr(s, f"{kind}_blur_px").get(view, math.nan) for s in shots],
                         dtype=float)
            v = v[np.isfinite(v)]
            out[f"{view}_{kind}_px"] = [float(v.min()), float(v.max())] if v.size else None
    return out


def repeatability(ctx: EvalContext, cal, n: int) -> dict:
    """1 σ of each method's volume (% of its mean) over ``n`` frames of a droplet at rest at the
    cube's centre, per diameter: the frames differ by the sensor noise alone."""
    c = ctx.config.core.calibration
    out: dict = {"frames": n, "point_um": list(map(float, c.centre_um)), "by_diameter_um": {}}
    for d in QUICK_REPEAT_DIAMETERS_UM if ctx.quick else REPEAT_DIAMETERS_UM:
        config = ctx.at_rest(_variant(ctx, ctx.config, strobe_changes(ctx.config, ctx.registry, d),
                                      detector_changes(ctx.config, d)))
        shots = shoot(ctx, config, cal, [c.centre_um], diameter_um=d, aspect=1.0, repeats=n)
        row = {}
        for m in METHODS:
            v = np.array([s.volume_pl.get(m, math.nan) for s in shots])
            v = v[np.isfinite(v)]
            row[m] = (float(100.0 * np.std(v, ddof=1) / np.mean(v)) if v.size > 1 else None)
        out["by_diameter_um"][d] = row
    for m in METHODS:
        values = [r[m] for r in out["by_diameter_um"].values()]
        out[f"worst_{m}_pct"] = (max(values) if all(v is not None for v in values) else None)
    return out


def spheroids(ctx: EvalContext, cal, points) -> tuple[list[Shot], str]:
    """The spheroid grid, or no shots and the reason the rig cannot jet spheroids."""
    why = strobe_changes(ctx.config, ctx.registry, SPHEROID_DIAMETERS_UM[0],
                         max(ASPECTS))
    if isinstance(why, str):
        return [], f"spheroids: not available in this sim ({why})"
    diameters = QUICK_SPHEROID_DIAMETERS_UM if ctx.quick else SPHEROID_DIAMETERS_UM
    return grid_shots(ctx, ctx.config, cal, points, diameters, ASPECTS, "size: spheroids"), ""


def run(ctx: EvalContext) -> Section:
    section = Section("size", TITLE)
    why = strobe_changes(ctx.config, ctx.registry, DIAMETERS_UM[0])
    if isinstance(why, str):
        section.unavailable = f"needs droplets of chosen sizes and their true volumes: {why}"
        return section
    cal = ctx.calibration()
    points = grid(ctx)
    diameters = QUICK_DIAMETERS_UM if ctx.quick else DIAMETERS_UM
    spheres = grid_shots(ctx, ctx.config, cal, points, diameters, label="size: spheres")
    f = section.figures
    f.update(points=len(points), diameters_um=list(diameters), polarities=list(POLARITIES),
             pulse_width_us=ctx.config.core.monitor.pulse_width_us,
             blur_px=blur_range(spheres), spheres=summary(spheres),
             ms_per_droplet={m: float(1e3 * np.median([s.seconds[m] for s in spheres
                                                       if m in s.seconds] or [math.nan]))
                             for m in METHODS})
    plain = without_distortion(ctx)
    if isinstance(plain, str):
        f["no_distortion"] = None
        section.notes.append(f"The lens distortion's share is not measured: {plain}.")
        plain_shots = []
    else:
        plain_cal = _calibrate(ctx, plain)
        plain_shots = grid_shots(ctx, plain, plain_cal, points, diameters,
                                 label="size: no distortion")
        f["no_distortion"] = summary(plain_shots)
    spheroid_shots, spheroid_why = spheroids(ctx, cal, points)
    f["spheroids"] = summary(spheroid_shots) if spheroid_shots else None
    f["spheroid_aspects"] = [round(a, 3) for a in ASPECTS]
    if spheroid_why:
        f["spheroids_unavailable"] = spheroid_why
    f["repeatability"] = repeatability(ctx, cal, ctx.n(30, 8))
    f["targets"] = {"sphere_mean_abs_pct": targets.SIZE_SPHERE_MEAN_ABS_PCT,
                    "spheroid_mean_abs_pct": targets.SIZE_SPHEROID_MEAN_ABS_PCT,
                    "spheroid_max_aspect": targets.SIZE_SPHEROID_MAX_ASPECT,
                    "repeatability_pct": targets.SIZE_REPEATABILITY_PCT}
    f["anchors"] = {"one_camera_cv_pct": targets.SIZE_ANCHOR_ONE_CAMERA_CV_PCT,
                    "two_views_pct": targets.SIZE_ANCHOR_TWO_VIEWS_PCT}
    f["met"] = met(f)
    size_report.tables(section, spheres, plain_shots, spheroid_shots)
    section.plots["volume_error"] = size_report.plot(spheres, spheroid_shots)
    size_report.notes(section, spheroid_why)
    return section


def _calibrate(ctx: EvalContext, config: Config):
    """A calibration of ``config``'s rig (quick: one frame per cube point, a third of the
    time)."""
    if ctx.quick:
        config = _variant(ctx, config, {"calibration": {"frames_per_point": 1}})
    rig = ctx.rig(config)
    try:
        return ctx.calibrate(rig, config)
    finally:
        rig.close()


def _within(stats: dict, limit: float) -> bool:
    return bool(stats["measured"] == stats["shots"] and stats["mean_abs_pct"] <= limit)


def met(f: dict) -> dict:
    """Each target for each product method: met (every shot measured, within the target) or
    not; None where it was not measured (spheroids on a sim without them)."""
    out = {}
    for m in PRODUCT:
        rep = f["repeatability"][f"worst_{m}_pct"]
        out[m] = {"spheres": _within(f["spheres"][m]["all"], targets.SIZE_SPHERE_MEAN_ABS_PCT),
                  "spheroids": (None if f["spheroids"] is None else _within(
                      f["spheroids"][m]["all"], targets.SIZE_SPHEROID_MEAN_ABS_PCT)),
                  "repeatability": rep is not None and rep <= targets.SIZE_REPEATABILITY_PCT}
    return out

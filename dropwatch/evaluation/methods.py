"""A measuring method (detector + calibration model + view weighting) measured on a rig the way
the targets and the error budget need it: accuracy against the droplets' true positions with its
oracle floor, and repeatability against the Cramér–Rao bound.

Every measurement builds fresh rigs from the same seeded config, so two methods — and a method
and its oracle — see the same droplets and the same noise: the comparison is on the same frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dropwatch.config import Config, parse_config
from dropwatch.evaluation.accuracy import (GridResult, error_stats, grid_um, measure_grid,
                                           oracle_floor)
from dropwatch.evaluation.context import EvalContext, deep_merge
from dropwatch.monitor.calibration_procedure import calibrate_rig
from dropwatch.monitor.locate import detect_views
from dropwatch.types import TruthKey

VIEWS = ("real", "mirror")


@dataclass(frozen=True)
class Method:
    key: str
    label: str
    detector: str  # detector plugin type
    calibration: dict  # the calibration options it sets (model, radial_terms, weight_views)


PAPER = Method("paper", "the paper's method: thresholded centroid, two DLTs, Eq. 10", "paper",
               {"model": "dlt", "radial_terms": 0, "weight_views": False})
DROPWATCH = Method("dropwatch", "dropwatch: maximum-likelihood disk fit, mirror-constrained "
                   "calibration with a radial lens term, views weighted by their precision",
                   "fit", {"model": "mirror", "radial_terms": 1, "weight_views": True})


def budget_grid(ctx: EvalContext) -> np.ndarray:
    """5×5×5 points across the calibrated cube (quick: 3×3×3), for comparisons that calibrate
    and measure many times: their differences are between runs on the same droplets, so fewer
    points than the paper's 1000 suffice."""
    c = ctx.config.core.calibration
    n = ctx.n(5, 3)
    return grid_um(c.centre_um, n, c.cube_um / n, end_um=c.cube_um / 2.0)


def method_config(ctx: EvalContext, method: Method, changes: dict | None = None) -> Config:
    """ctx's config measured with ``method`` (and ``changes`` merged into it). The config's
    detector settings are kept when it already uses the method's detector type; another type's
    settings would not fit, so the method's detector then takes its defaults."""
    raw = deep_merge(ctx.config.raw, {"calibration": method.calibration, **(changes or {})})
    if (raw.get("detector") or {}).get("type") != method.detector:
        raw["detector"] = {"type": method.detector}
    return parse_config(raw, ctx.registry, f"{ctx.config.source} ({method.key})")


@dataclass(frozen=True)
class Accuracy:
    grid: GridResult
    floor: GridResult | None  # the exact image centres through the same procedure

    def stats(self, which: str = "droplet") -> dict | None:
        """Error statistics of the method (``which="droplet"``) or of its oracle floor
        (``"floor"``) against the droplets' true positions, or None without truth."""
        res = self.grid if which == "droplet" else self.floor
        if res is None or res.droplet_error_um is None or len(res.measured_um) < 2:
            return None
        return error_stats(res.droplet_error_um)


def measure_accuracy(ctx: EvalContext, config: Config, points_um: np.ndarray,
                     floor: bool = True) -> Accuracy:
    """Calibrate a fresh rig of ``config`` and measure ``points_um`` with it; with ``floor``,
    the same again with the exact image centres."""
    rig = ctx.rig(config)
    try:
        cal = calibrate_rig(rig, config)
    finally:
        rig.close()
    grid = measure_grid(ctx, points_um, config=config, calibration=cal)
    return Accuracy(grid, oracle_floor(ctx, points_um, config) if floor else None)


def measure_repeatability(ctx: EvalContext, config: Config, n_frames: int) -> dict | None:
    """σ per axis (µm) of the method's position of a droplet at rest, frames differing by noise
    alone, and as a multiple of the Cramér–Rao bound; None when the camera knows no exact
    centres (then jitter cannot be told from noise).

    Each frame's position is compared with the exact centres of the same frame through the same
    calibration, so droplet jitter (real motion) is taken out and only the detector's noise
    remains."""
    rig = ctx.rig(config)
    try:
        cal = calibrate_rig(rig, config)
        frames = ctx.park_frames(rig, n_frames)
        if not all(f.truth and TruthKey.CENTRES_PX in f.truth for f in frames):
            return None
        uv = np.full((len(frames), 2, 2), np.nan)
        for i, frame in enumerate(frames):
            for r in detect_views(rig.detector, frame.image, rig.views, rig.polarity):
                if r.ok and r.view in VIEWS:
                    uv[i, VIEWS.index(r.view)] = (r.u_px, r.v_px)
        exact = np.array([[f.truth[TruthKey.CENTRES_PX][v] for v in VIEWS] for f in frames],
                         float)
        pair = cal.pair()
        X, _ = pair.triangulate(uv[:, 0], uv[:, 1])
        X_exact, _ = pair.triangulate(exact[:, 0], exact[:, 1])
        crlb = None
        if hasattr(rig.camera, "position_crlb"):
            c = config.core
            droplet = np.mean([f.truth[TruthKey.DROPLET_UM] for f in frames], axis=0)
            crlb = rig.camera.position_crlb(droplet, delay_us=c.calibration.delay_us,
                                            pulse_width_us=c.monitor.pulse_width_us)
    finally:
        rig.close()
    located = np.isfinite(X).all(axis=1)
    if located.sum() < 3:
        return {"frames": len(frames), "located": int(located.sum())}
    d = X[located] - X_exact[located]
    out = {"frames": len(frames), "located": int(located.sum()),
           "sigma_um": d.std(axis=0, ddof=1).tolist(),
           "bias_um": d.mean(axis=0).tolist(),
           "view_sigma_px": cal.view_sigma_px}
    if crlb is not None:
        out["crlb_sigma_um"] = list(map(float, crlb["sigma_um"]))
        out["sigma_over_crlb"] = (np.asarray(out["sigma_um"])
                                  / np.asarray(out["crlb_sigma_um"])).tolist()
    return out

"""The stage-driven calibration procedure, written against roles (live rig or replayed dataset)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from dropwatch.config import CalibrationSection, Config
from dropwatch.geometry.calibration import (Calibration, CalibrationError, cube_points_um,
                                            fit_calibration)
from dropwatch.monitor.locate import detect_views, locate
from dropwatch.monitor.rig import Rig, RigError
from dropwatch.reasons import error_text
from dropwatch.types import DetectStatus, Droplet

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Targets:
    """Averaged image centroids per calibration point; NaN where a view saw nothing usable."""

    world_um: np.ndarray  # N×3, the stage positions reported after each move
    uv_real_px: np.ndarray  # N×2
    uv_mirror_px: np.ndarray  # N×2
    frames_used: np.ndarray  # N, frames whose both views were ok
    last_status: dict[str, str]  # the last non-ok status per view, for the error message
    # Per view: the median standard error the detector reported for its centroids (NaN when it
    # reports none), and the pooled scatter of the frames about each point's mean, px.
    detector_sigma_px: dict[str, float] = field(default_factory=dict)
    scatter_sigma_px: dict[str, float] = field(default_factory=dict)
    frame_centre_px: tuple[float, float] | None = None  # centre of the views' bounding box

    def view_sigma(self) -> tuple[dict[str, float] | None, dict]:
        """The centroid precision per view to weight the views by, and what it came from.

        The detector's own estimate is preferred: the frames' scatter at a point also holds
        droplet-to-droplet jitter, which moves both views alike and so pulls the weights toward
        equal (harmless, but it wastes the better view)."""
        for source, sigma in (("detector", self.detector_sigma_px),
                              ("scatter", self.scatter_sigma_px)):
            values = [sigma.get(v, np.nan) for v in ("real", "mirror")]
            if all(np.isfinite(values)) and min(values) > 0:
                return dict(zip(("real", "mirror"), map(float, values))), {
                    "source": source, **dict(zip(("real", "mirror"), map(float, values)))}
        return None, {"source": "none"}


def calibration_points(section: CalibrationSection) -> np.ndarray:
    if section.points_um is not None:
        return np.asarray(section.points_um, dtype=float)
    return cube_points_um(section.centre_um, section.cube_um)


def visit(rig: Rig, point_um: np.ndarray, approach_um: float, settle_timeout_s: float) -> None:
    """Move to a point from ``approach_um`` below it on every axis, so that backlash is always
    taken up in the same direction. A target the stage refuses (ValueError: outside its
    travel) is a :class:`RigError` naming the point and the settings that put it there."""
    point_um = np.asarray(point_um, dtype=float)
    targets = ([point_um - approach_um] if approach_um else []) + [point_um]
    for target in targets:
        try:
            rig.stage.move_to(*target)
        except ValueError as exc:
            where = ", ".join(f"{v:g}" for v in point_um)
            below = f" (approached from {approach_um:g} µm below)" if approach_um else ""
            raise RigError(f"the stage refuses to go to ({where}) µm{below}: "
                           f"{error_text(exc, typed=False)}; that point comes from "
                           "monitor.stage_um, calibration.centre_um, cube_um or points_um"
                           ) from None
        rig.stage.wait_settled(settle_timeout_s)


def collect_targets(rig: Rig, points_um: np.ndarray, *, frames_per_point: int, approach_um: float,
                    delay_us: float, pulse_width_us: float, settle_timeout_s: float,
                    grab_timeout_s: float, trigger: str = "fire",
                    progress: Callable[[int, int], None] | None = None) -> Targets:
    """Visit every point (see :func:`visit`), grab ``frames_per_point`` frames and average the
    centroids of the frames in which both views found the droplet."""
    views = rig.views
    n = len(points_um)
    world = np.full((n, 3), np.nan)
    uv = {v.name: np.full((n, 2), np.nan) for v in views}
    used = np.zeros(n, dtype=int)
    last_status: dict[str, str] = {}
    reported = {v.name: [] for v in views}  # the detector's own σ, per accepted frame
    deviations = {v.name: [] for v in views}  # frame minus its point's mean, px
    rig.strobe.set_timing(delay_us, pulse_width_us)
    for i, point in enumerate(points_um):
        visit(rig, point, approach_um, settle_timeout_s)
        world[i] = rig.stage.position_um()
        sums = {v.name: [] for v in views}
        for _ in range(frames_per_point):
            getattr(rig.strobe, trigger)()
            try:
                frame = rig.camera.grab(grab_timeout_s)
            except Exception as exc:  # one bad frame costs one sample, not the calibration
                log.warning("calibration point %d: no frame: %s", i, exc)
                continue
            results = detect_views(rig.detector, frame.image, views, rig.polarity)
            for r in results:
                if r.status is not DetectStatus.OK:
                    last_status[r.view] = r.status.value
            if all(r.ok for r in results):
                for r in results:
                    sums[r.view].append((r.u_px, r.v_px))
                    reported[r.view].append(r.sigma_px)
        if sums[views[0].name]:
            used[i] = len(sums[views[0].name])
            for name, samples in sums.items():
                uv[name][i] = np.mean(samples, axis=0)
                if len(samples) > 1:
                    deviations[name].append((np.asarray(samples) - uv[name][i],
                                             len(samples) - 1))
        if progress:
            progress(i + 1, n)
    return Targets(world, uv["real"], uv["mirror"], used, last_status,
                   frame_centre_px=frame_centre_px(views),
                   detector_sigma_px={k: _median(v) for k, v in reported.items()},
                   scatter_sigma_px={k: _pooled_sigma(v) for k, v in deviations.items()})


def frame_centre_px(views) -> tuple[float, float]:
    """The centre of the views' bounding box, in pixel-centre coordinates: where the lens axis
    meets a frame that the views tile."""
    x0 = min(v.x_px for v in views)
    y0 = min(v.y_px for v in views)
    x1 = max(v.x_px + v.w_px for v in views)
    y1 = max(v.y_px + v.h_px for v in views)
    return ((x0 + x1 - 1) / 2.0, (y0 + y1 - 1) / 2.0)


def merge_targets(parts: list[Targets]) -> Targets:
    """One set of targets from several collected separately (e.g. one point at a time)."""
    last_status: dict[str, str] = {}
    for part in parts:
        last_status.update(part.last_status)
    dof = np.array([max(int(p.frames_used.sum()) - len(p.frames_used), 0) for p in parts])
    views = ("real", "mirror")
    scatter = {}
    for v in views:
        s = np.array([p.scatter_sigma_px.get(v, np.nan) for p in parts])
        has = (dof > 0) & np.isfinite(s)
        scatter[v] = (float(np.sqrt(np.sum(s[has] ** 2 * dof[has]) / dof[has].sum()))
                      if has.any() else np.nan)
    return Targets(
        world_um=np.concatenate([p.world_um for p in parts]),
        uv_real_px=np.concatenate([p.uv_real_px for p in parts]),
        uv_mirror_px=np.concatenate([p.uv_mirror_px for p in parts]),
        frames_used=np.concatenate([p.frames_used for p in parts]), last_status=last_status,
        detector_sigma_px={v: _median([p.detector_sigma_px.get(v, np.nan) for p in parts
                                       if p.frames_used.sum()]) for v in views},
        scatter_sigma_px=scatter, frame_centre_px=parts[0].frame_centre_px if parts else None)


def _median(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.median(values)) if values.size and np.isfinite(values).all() else np.nan


def _pooled_sigma(deviations) -> float:
    """Pooled within-point σ per coordinate: Σ squared deviations over Σ degrees of freedom,
    u and v together."""
    dof = 2 * sum(d for _, d in deviations)
    if not dof:
        return np.nan
    return float(np.sqrt(sum(float(np.sum(dev**2)) for dev, _ in deviations) / dof))


def fit_targets(targets: Targets, section: CalibrationSection | None = None,
                **meta) -> Calibration:
    """Fit P and Q from the points at which both views were detected, with the model, lens and
    view weighting of ``section`` (default: the section's defaults); a point without a
    detection is dropped with a warning, and a view never detected is an error."""
    section = section or CalibrationSection()
    ok = targets.frames_used > 0
    if not ok.any():
        statuses = ", ".join(f"{k}: {v}" for k, v in sorted(targets.last_status.items()))
        raise CalibrationError(
            "no calibration point was detected in both views (last statuses "
            f"{statuses or 'n/a'}); "
            "check the views, polarity and that the droplet is in the field")
    if not ok.all():
        log.warning("calibration: %d of %d points had no frame with the droplet in both views "
                    "and are left out: %s", (~ok).sum(), len(ok), np.flatnonzero(~ok).tolist())
    sigma, measured = targets.view_sigma()
    return fit_calibration(targets.world_um[ok], targets.uv_real_px[ok],
                           targets.uv_mirror_px[ok], model=section.model,
                           radial_terms=section.radial_terms,
                           view_sigma_px=sigma if section.weight_views else None,
                           measured_sigma_px=measured,
                           distortion_centre_px=targets.frame_centre_px, **meta)


def calibrate_rig(rig: Rig, config: Config, progress=None) -> Calibration:
    """Run the configured stage calibration on a live (or simulated) rig."""
    section = config.core.calibration
    targets = collect_targets(
        rig, calibration_points(section), frames_per_point=section.frames_per_point,
        approach_um=section.approach_um, delay_us=section.delay_us,
        pulse_width_us=config.core.monitor.pulse_width_us,
        settle_timeout_s=section.settle_timeout_s,
        grab_timeout_s=config.core.monitor.grab_timeout_s,
        trigger=config.core.monitor.trigger, progress=progress)
    return fit_targets(targets, section, rig_name=config.core.rig.name,
                       rig_fingerprint=config.rig_fingerprint(), delay_us=section.delay_us,
                       config=config.raw)


@dataclass(frozen=True)
class PointMeasurement:
    stage_um: np.ndarray  # the stage's reported position
    droplet: Droplet
    truth: dict | None  # the frame's truth, where a simulator knows it


def measure_at_points(rig: Rig, calibration: Calibration, points_um: np.ndarray, *,
                      delay_us: float, pulse_width_us: float, approach_um: float,
                      settle_timeout_s: float, grab_timeout_s: float, trigger: str = "fire",
                      progress: Callable[[int, int], None] | None = None
                      ) -> list[PointMeasurement]:
    """Move to each point (approached as in calibration), grab one frame and locate the droplet:
    the paper's accuracy test (§4.2) when the points are a grid inside the calibrated cube."""
    rig.strobe.set_timing(delay_us, pulse_width_us)
    pair = calibration.pair()
    out = []
    for i, point in enumerate(np.asarray(points_um, dtype=float)):
        visit(rig, point, approach_um, settle_timeout_s)
        stage_um = np.asarray(rig.stage.position_um(), dtype=float)
        getattr(rig.strobe, trigger)()
        frame = rig.camera.grab(grab_timeout_s)
        results = detect_views(rig.detector, frame.image, rig.views, rig.polarity)
        droplet = locate(results, pair, cycle=i, frame=frame)
        out.append(PointMeasurement(stage_um, droplet, dict(frame.truth) if frame.truth else None))
        if progress:
            progress(i + 1, len(points_um))
    return out

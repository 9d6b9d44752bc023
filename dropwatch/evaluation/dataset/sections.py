"""Each report section measured from the dataset's rows, through the live sections' own
builders, or unavailable with the reason."""

from __future__ import annotations

import importlib
import time
from typing import Callable, Sequence

import numpy as np

from dropwatch.evaluation import accuracy, calibration_quality, detectors, resolution, timing
from dropwatch.evaluation.context import EvalContext
from dropwatch.evaluation.dataset.plan import MIN_REPEATS, steady_rows
from dropwatch.evaluation.dataset.source import (FrameResult, locate_rows, read_rows,
                                                 unreadable_note)
from dropwatch.evaluation.section_index import SECTIONS
from dropwatch.offline import measure_dataset
from dropwatch.offline.record_dataset import TRUTH
from dropwatch.storage.datasets import Row
from dropwatch.storage.report_files import Section
from dropwatch.types import DropletStatus, Frame, TruthKey

# The sections a recording cannot give, and why.
UNAVAILABLE = {
    "velocity": "needs the droplet jetted at several piezo drive voltages; a recorded dataset "
                "holds no drive voltages",
    "gauge_rr": "needs several calibrations, each on a freshly built rig, crossed with repeated "
                "measurements; a recorded dataset holds one recording",
    "mirror": "needs the rig rebuilt and calibrated at several mirror angles, which only the "
              "simulator can do",
    "illumination": "needs the same frames with and without ambient light, which only the "
                    "simulator can switch",
    "models": "refits the calibration with each model and measures a held-out grid by driving "
              "the rig; not yet done from a recording",
    "targets": "needs the Cramér–Rao bound and the oracle floor, which need the simulated "
               "camera live",
    "size": "needs droplets jetted at chosen sizes with their true volumes, which only the "
            "simulator can give",
    "budget": "switches the simulator's error sources off one after another, which a recording "
              "cannot",
}
# A section added later that this module does not know drives the rig, as all others do.
DEFAULT_UNAVAILABLE = "drives the rig itself; it cannot be measured from a recorded dataset"


def unavailable(key: str, reason: str) -> Section:
    title = importlib.import_module(f"..{SECTIONS[key]}", __package__).TITLE
    return Section(key, title, unavailable=reason)


def _note_unreadable(section: Section, problems: list[str]) -> Section:
    if problems:
        section.figures["unreadable_frames"] = problems
        section.notes += unreadable_note(problems)
    return section


def run_calibration(ctx: EvalContext) -> Section:
    section = calibration_quality.run(ctx)
    src = ctx.dataset
    section.figures["source"] = src.plan.how["calibration"]
    section.notes.append(f"Calibration from {src.plan.how['calibration']}.")
    bad = src.unreadable.get("calibration", [])
    if bad:
        section.figures["unreadable_frames"] = list(bad)
        section.notes.append(f"{len(bad)} calibration frame(s) could not be read; their points "
                             "were averaged over the others: " + "; ".join(bad))
    return section


def run_resolution(ctx: EvalContext) -> Section:
    """As the live section, over the cube the calibration points span (the config's
    ``calibration.cube_um`` describes the live rig, not this recording)."""
    cal = ctx.calibration()
    lo, hi = cal.world_um.min(axis=0), cal.world_um.max(axis=0)
    centre_um = (lo + hi) / 2.0
    edge_um = float((hi - lo).min())  # a cube inside the calibrated box on every axis
    n = ctx.n(5, 3)
    points, res = resolution.resolution_grid(cal, centre_um, edge_um, n)
    section = resolution.build_section(points, res, n)
    section.figures["cube_centre_um"] = centre_um.tolist()
    section.figures["cube_edge_um"] = edge_um
    section.notes.append(f"The cube is that of the calibration points: centre "
                         f"({', '.join(f'{c:g}' for c in centre_um)}) µm, edge {edge_um:g} µm.")
    return section


def grid_result(results: Sequence[FrameResult], truth_of: Callable) -> accuracy.GridResult:
    """The accuracy section's raw measurement from a dataset's grid frames: every frame a test
    point at the stage position its row records; the truth where every located frame has it
    (``truth_of(row)``: the row's truth, see :meth:`.DatasetSource.truth_of`)."""
    points = np.array([r.row.stage_um for r in results], dtype=float).reshape(-1, 3)
    ok = [r for r in results if r.droplet is not None and r.droplet.status is DropletStatus.OK]
    measured = np.array([r.droplet.position_um for r in ok]).reshape(-1, 3)
    stage = np.array([r.row.stage_um for r in ok], dtype=float).reshape(-1, 3)
    true_stage = None
    if ok and all(TruthKey.STAGE_UM in truth_of(r.row) for r in ok):
        true_stage = np.array([truth_of(r.row)[TruthKey.STAGE_UM] for r in ok], dtype=float)
    return accuracy.GridResult(points, measured, stage, true_stage, len(results))


def run_accuracy(ctx: EvalContext) -> Section:
    src = ctx.dataset
    if src.plan.no_accuracy:
        return unavailable("accuracy", src.plan.no_accuracy)
    cal = ctx.calibration()
    rows = [r for r in src.plan.grid if measure_dataset.same_delay(r.delay_us, cal.delay_us)]
    if not rows:
        return unavailable("accuracy", f"none of {src.plan.how['accuracy']} is at the "
                                       f"calibration's delay ({cal.delay_us:g} µs), where the "
                                       "droplet is at the stage position")
    results = locate_rows(ctx, rows, "accuracy grid")
    res = grid_result(results, src.truth_of)
    # Not the live n×n×n grid, one frame per point, its first point per axis dropped for
    # backlash: what this recording holds.
    per_axis = [len(np.unique(res.points_um[:, i])) for i in range(3)]
    positions = len(np.unique(res.points_um, axis=0))
    section = accuracy.build_section(res, grid_note=(
        f"{positions} stage positions, {'×'.join(map(str, per_axis))}, "
        f"{len(rows) / positions:g} frame(s) each, from {src.plan.how['accuracy']}; the stage "
        "position is the one the manifest records"))
    f = section.figures
    f["points_per_axis"] = per_axis[0] if len(set(per_axis)) == 1 else per_axis
    f["positions"] = positions
    f["frames_per_position"] = len(rows) / positions
    if len(rows) < len(src.plan.grid):
        section.notes.append(f"{len(src.plan.grid) - len(rows)} grid frame(s) at another delay "
                             f"than the calibration's ({cal.delay_us:g} µs) were left out.")
    if src.truth is None:
        section.notes.append(f"The dataset has no {TRUTH}, so there is no comparison with the "
                             "true stage position.")
    section.notes.append("No oracle floor: it needs the simulated rig live, not its frames.")
    return _note_unreadable(section, [r.problem for r in results if r.droplet is None])


def _detector_pass(ctx: EvalContext, rows: Sequence[Row]
                   ) -> tuple[dict[str, detectors.DetectorRun], list[str]]:
    """Every installed detector (default settings) on the same frames, and the frames that
    could not be read (their centroids NaN)."""
    names = ctx.registry.names("detector")
    uv = {name: np.full((len(rows), len(detectors.VIEWS), 2), np.nan) for name in names}
    spent_s = dict.fromkeys(names, 0.0)
    built: dict = {}
    problems: list[str] = []
    index = {row.line: i for i, row in enumerate(rows)}

    def each(rig, row: Row, frame: Frame | None, why: str, read_s: float) -> None:
        if frame is None:
            problems.append(why)
            return
        if not built:  # on the rig's context, as the live section builds them
            built.update(detectors.installed_detectors(ctx.registry, rig.context))
            for detector in built.values():  # one untimed call: see detectors._measure
                detectors.centroids_px(detector, frame.image, rig.views, rig.polarity)
        for name, detector in built.items():
            t0 = time.perf_counter()
            uv[name][index[row.line]] = detectors.centroids_px(detector, frame.image, rig.views,
                                                               rig.polarity)
            spent_s[name] += time.perf_counter() - t0

    read_rows(ctx, rows, "detectors", each)
    read = max(1, len(rows) - len(problems))
    return {name: detectors.DetectorRun(uv[name], 1e3 * spent_s[name] / read)
            for name in names}, problems


def run_detectors(ctx: EvalContext) -> Section:
    src = ctx.dataset
    if not src.plan.repeated:
        return unavailable("detectors", f"no position has {MIN_REPEATS} or more frames at one "
                                        "delay (record monitoring frames: rows of kind "
                                        "'monitor', e.g. dropwatch simulate --frames N)")
    cal = ctx.calibration()
    rows = steady_rows(src.plan.repeated, cal.delay_us)
    measured, bad = _detector_pass(ctx, rows)
    truth = [src.truth_of(r).get(TruthKey.CENTRES_PX) for r in rows]
    true_uv = (np.array([[t[v] for v in detectors.VIEWS] for t in truth], dtype=float)
               if all(truth) else None)
    section = detectors.build_section(measured, cal, true_uv_px=true_uv,
                                      frames_are="recorded frames")
    section.notes.append(
        f"Every installed detector, default settings, on the same {len(rows)} recorded frames "
        f"(from {src.plan.how['repeated']}; those at one position and delay). "
        + (f"The scatter is about the exact image centres of {TRUTH}, frame by frame."
           if true_uv is not None else
           "On a real rig the scatter holds the droplet's own jitter as well as detection "
           f"noise. No bias either: it needs the exact image centres of {TRUTH}."))
    return _note_unreadable(section, bad)


def run_timing(ctx: EvalContext) -> Section:
    src = ctx.dataset
    if not src.plan.repeated:
        return unavailable("timing", f"no position has {MIN_REPEATS} or more frames at one "
                                     "delay (rows of kind 'monitor')")
    frames = locate_rows(ctx, src.plan.repeated, "timing")
    read = [r for r in frames if r.droplet is not None]
    section = Section("timing", timing.TITLE)
    f = section.figures
    f["frames"] = len(read)
    f["capture_source"] = "reading the frame file"
    if not read:
        section.unavailable = "no frame of the repeated rows could be read"
        return section
    ms = {"capture": np.array([r.read_s for r in read]) * 1e3,
          "detection": np.array([r.detect_s for r in read]) * 1e3,
          "location": np.array([r.locate_s for r in read]) * 1e3}
    ms["total"] = ms["capture"] + ms["detection"] + ms["location"]
    section.tables.append(timing.cost_table(
        ms, f, f"{len(read)} recorded frames",
        labels={"capture": "capture (reading the frame file)"},
        extra={"detection_location_median_ms": float(np.median(ms["detection"]
                                                               + ms["location"]))}))
    section.plots["timing_breakdown"] = timing.breakdown_plot(
        {s: f[f"{s}_median_ms"] for s in ("capture", "detection", "location")})
    section.notes.append(
        f"Per frame, over {src.plan.how['repeated']}. 'capture' is reading and decoding the "
        "frame file from disk (the replay camera), not a camera's exposure and transfer (the "
        "paper's USB 2.0); detection is the rig's detector on both views, location Eq. 10 "
        "triangulation; 'total' is their sum (no velocity, tolerance check or recording).")
    return _note_unreadable(section, [r.problem for r in frames if r.droplet is None])


RUNNERS: dict[str, Callable[[EvalContext], Section]] = {
    "resolution": run_resolution,
    "accuracy": run_accuracy,
    "detectors": run_detectors,
    "timing": run_timing,
    "calibration": run_calibration,
}


def run_section(key: str, ctx: EvalContext) -> Section:
    """The section ``key`` measured from ``ctx.dataset``, or unavailable with the reason."""
    if key in RUNNERS:
        return RUNNERS[key](ctx)
    return unavailable(key, UNAVAILABLE.get(key, DEFAULT_UNAVAILABLE))

"""Detectors side by side on the same frames, against the truth and the Cramér–Rao bound.

Every installed detector type (default settings) sees the same frames of a droplet with the stage
at rest: the scatter of its centroids (px, per view) and of the triangulated positions (µm, per
axis) is its repeatability, and its mean offset from the exact image centres (when the camera is
simulated) its bias. Where the frames know their exact centres, the scatter is taken about them,
frame by frame, so droplet jitter (real motion) is not counted as detection noise. Where the
camera can compute the Cramér–Rao lower bound (the simulated one can), each scatter is shown as
a multiple of it.

:func:`run` takes the frames on the rig; :func:`build_section` turns the centroids into the
section, for recorded frames too (:mod:`.dataset`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Mapping

import numpy as np
from matplotlib.figure import Figure

from dropwatch.evaluation.context import EvalContext
from dropwatch.evaluation.methods import Method, budget_grid, measure_accuracy, method_config
from dropwatch.geometry.calibration import CalibratedPair, Calibration
from dropwatch.hookspecs import RigContext
from dropwatch.monitor.locate import detect_views
from dropwatch.plugin_host import Registry
from dropwatch.storage.report_files import Section, Table
from dropwatch.types import TruthKey

TITLE = "Detectors side by side: repeatability, bias and the Cramér–Rao bound"
VIEWS = ("real", "mirror")
MIN_FRAMES = 3  # fewer located frames give no usable scatter


def installed_detectors(registry: Registry, context: RigContext) -> dict:
    """Every installed detector type with its default settings, by name, built on the rig's
    ``context`` as the rig's own detector is."""
    out = {}
    for name in registry.names("detector"):
        reg = registry.get("detector", name)
        out[name] = reg.factory(reg.settings(), context)
    return out


def centroids_px(detector, image, views, polarity) -> np.ndarray:
    """One frame's centroid per view of :data:`VIEWS` (views × 2, px; NaN where not ok)."""
    uv = np.full((len(VIEWS), 2), np.nan)
    for r in detect_views(detector, image, views, polarity):
        if r.ok and r.view in VIEWS:
            uv[VIEWS.index(r.view)] = (r.u_px, r.v_px)
    return uv


@dataclass(frozen=True)
class DetectorRun:
    """One detector on the frames: its centroids (frames × views × 2, px, NaN where not ok)
    and the time it took per frame."""

    uv_px: np.ndarray
    ms_per_frame: float


def _measure(detector, frames, rig) -> DetectorRun:
    """``detector`` on every frame, timed over them all after one untimed call: a detector's
    one-time costs (numba loading its compiled code, buffers allocated on first use) are not
    per frame, and would otherwise land on whichever section first uses it in a process."""
    if frames:
        centroids_px(detector, frames[0].image, rig.views, rig.polarity)
    t0 = time.perf_counter()
    uv = [centroids_px(detector, frame.image, rig.views, rig.polarity) for frame in frames]
    ms = 1e3 * (time.perf_counter() - t0) / len(frames)
    return DetectorRun(np.array(uv, dtype=float).reshape(-1, len(VIEWS), 2), ms)


def run(ctx: EvalContext) -> Section:
    cal = ctx.calibration()
    n = ctx.n(100, 15)
    # Same optics as the calibration's rig, the droplet at rest: frames differ by noise alone.
    rig = ctx.rig(ctx.at_rest()) if ctx.dataset is None else ctx.rig()
    try:
        frames = ctx.park_frames(rig, n)
        truth = [f.truth for f in frames] if all(f.truth for f in frames) else None
        crlb = None
        if truth and hasattr(rig.camera, "position_crlb"):
            c = ctx.config.core
            crlb = rig.camera.position_crlb(truth[0][TruthKey.DROPLET_UM],
                                            delay_us=c.calibration.delay_us,
                                            pulse_width_us=c.monitor.pulse_width_us)
        results = {name: _measure(detector, frames, rig)
                   for name, detector in installed_detectors(ctx.registry, rig.context).items()}
    finally:
        rig.close()
    true_uv = (np.array([[t[TruthKey.CENTRES_PX][v] for v in VIEWS] for t in truth])
               if truth else None)
    section = build_section(results, cal, true_uv_px=true_uv, crlb=crlb)
    accuracy_side_by_side(ctx, section, list(results))
    return section


def accuracy_side_by_side(ctx: EvalContext, section: Section, names: list[str]) -> None:
    """Each detector's accuracy on the same grid: the rig calibrated and measured with it (the
    config's calibration model), against the droplets' true positions; the simulator's seeded
    rig shows every detector the same droplets and noise."""
    points = budget_grid(ctx)
    rows, figures = [], {}
    for name in names:
        method = Method(name, name, name, {})
        acc = measure_accuracy(ctx, method_config(ctx, method), points, floor=False)
        stats = acc.stats("droplet")
        if stats is None:
            return  # no truth: the accuracy section has the detector's error against the stage
        figures[name] = stats
        rows.append([name, stats["mean_3d_um"], stats["max_3d_um"],
                     *(stats[f"{a}_std_um"] for a in "xyz")])
    section.figures["accuracy_vs_droplet"] = figures
    section.tables.append(Table(
        f"Accuracy of each detector on the same {len(points)} grid points, calibrated with it "
        "(3-D error against the droplets' true positions, µm)",
        ["detector", "mean 3-D", "max 3-D", "σX", "σY", "σZ"], rows))


def build_section(results: Mapping[str, DetectorRun], cal: Calibration, *,
                  true_uv_px: np.ndarray | None = None, crlb: dict | None = None,
                  frames_are: str = "frames differ by noise alone") -> Section:
    """The section from each detector's centroids on the same frames of a droplet that does not
    move, triangulated with equal view weights through ``cal``. ``true_uv_px`` (frames × views
    × 2): the frames' exact image centres, for the scatter about them and the bias; ``crlb``:
    the camera's Cramér–Rao bound (``position_crlb``'s result); ``frames_are`` says in the
    table's title what the frames are."""
    section = Section("detectors", TITLE)
    # Equal view weights: the calibration's weights are the measured precision of one detector,
    # not of the others.
    pair = cal.pair(weighted=False)
    n = max((len(r.uv_px) for r in results.values()), default=0)

    def noise(uv, X, triangulator):
        """Centroids and positions minus those of the frames' exact centres, when known: the
        droplet may jitter between frames, and only the detector's own scatter is wanted."""
        if true_uv_px is None:
            return uv, X
        return uv - true_uv_px, X - triangulator.triangulate(true_uv_px[:, 0],
                                                             true_uv_px[:, 1])[0]

    figures: dict = {"frames": n, "detectors": {},
                     "scatter_about": "exact centres" if true_uv_px is not None else "mean"}
    rows = []
    for name, res in results.items():
        uv = res.uv_px
        X, _ = pair.triangulate(uv[:, 0], uv[:, 1])
        located = int(np.isfinite(X).all(axis=1).sum())
        duv, dX = noise(uv, X, pair)
        entry = {"located": located, "ms_per_frame": res.ms_per_frame}
        if located >= MIN_FRAMES:
            entry["sigma_px"] = {v: np.nanstd(duv[:, k], axis=0, ddof=1).tolist()
                                 for k, v in enumerate(VIEWS)}
            entry["sigma_um"] = np.nanstd(dX, axis=0, ddof=1).tolist()
            if true_uv_px is not None:
                entry["bias_px"] = {v: np.nanmean(uv[:, k] - true_uv_px[:, k], axis=0).tolist()
                                    for k, v in enumerate(VIEWS)}
            if crlb is not None:
                entry["sigma_over_crlb"] = (np.asarray(entry["sigma_um"])
                                            / np.asarray(crlb["sigma_um"])).tolist()
        figures["detectors"][name] = entry
        bias = [float(np.hypot(*entry["bias_px"][v])) if "bias_px" in entry else np.nan
                for v in VIEWS]
        rows.append([name, f"{located}/{n}", *entry.get("sigma_um", [np.nan] * 3),
                     *entry.get("sigma_over_crlb", [np.nan] * 3), *bias, entry["ms_per_frame"]])
        view_sigma = [float(np.mean(entry["sigma_px"][v])) for v in VIEWS] \
            if located >= MIN_FRAMES else []
        if view_sigma and min(view_sigma) > 0:  # a detector that snaps to pixels has none
            # The same centroids, each view weighted by its measured centroid precision.
            weighted = CalibratedPair(cal.P, cal.Q, cal.lens, tuple(view_sigma))
            _, dXw = noise(uv, weighted.triangulate(uv[:, 0], uv[:, 1])[0], weighted)
            w = {"view_sigma_px": view_sigma,
                 "sigma_um": np.nanstd(dXw, axis=0, ddof=1).tolist()}
            if crlb is not None:
                w["sigma_over_crlb"] = (np.asarray(w["sigma_um"])
                                        / np.asarray(crlb["sigma_um"])).tolist()
            entry["weighted_triangulation"] = w
            rows.append([f"{name}, views weighted", f"{located}/{n}", *w["sigma_um"],
                         *w.get("sigma_over_crlb", [np.nan] * 3), *bias, np.nan])
    if crlb is not None:
        figures["crlb_sigma_um"] = list(map(float, crlb["sigma_um"]))
        figures["crlb_sigma_px"] = {v: list(map(float, crlb["views"][v]["sigma_px"]))
                                    for v in VIEWS}
        rows.append(["Cramér–Rao bound", "", *figures["crlb_sigma_um"], 1.0, 1.0, 1.0,
                     np.nan, np.nan, np.nan])
        section.notes.append("The bound holds for unbiased estimators: a detector whose centroid "
                             "snaps to the pixel grid (hough) scatters less than the bound "
                             "because it is biased; read its bias columns.")
    else:
        section.notes.append("This camera cannot compute the Cramér–Rao bound (the simulated "
                             "one can); the ratios are left out.")
    section.figures = figures
    section.tables.append(Table(
        f"Repeatability of a droplet that does not move ({frames_are})",
        ["detector", "located", "σX µm", "σY µm", "σZ µm", "σX/CRLB", "σY/CRLB", "σZ/CRLB",
         "|bias| direct px", "|bias| mirror px", "ms per frame"], rows))
    section.plots["repeatability"] = _plot(figures)
    return section


def _plot(figures: dict) -> Figure:
    fig = Figure(figsize=(7, 3.5))
    ax = fig.add_subplot()
    names = [n for n, e in figures["detectors"].items() if "sigma_um" in e]
    width = 0.8 / max(1, len(names) + ("crlb_sigma_um" in figures))
    for i, name in enumerate(names):
        ax.bar(np.arange(3) + i * width, figures["detectors"][name]["sigma_um"], width, label=name)
    if "crlb_sigma_um" in figures:
        ax.bar(np.arange(3) + len(names) * width, figures["crlb_sigma_um"], width,
               label="Cramér–Rao bound", color="k")
    ax.set_xticks(np.arange(3) + width * len(names) / 2, ["X", "Y", "Z"])
    ax.set_ylabel("σ of the 3-D position (µm)")
    ax.set_yscale("log")
    ax.legend(fontsize="small")
    return fig

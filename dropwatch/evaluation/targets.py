"""Targets: the paper's method and dropwatch's, on the same frames of the same rig.

- Repeatability: σ per axis of a droplet at rest, frames differing by noise alone, within
  :data:`REPEATABILITY_TARGET` × the Cramér–Rao bound.
- Accuracy: mean 3-D error against the droplets' true positions within
  :data:`ACCURACY_TARGET` × the oracle floor (the exact image centres of the same droplets
  through the same calibration procedure), and never worse than the paper's method.

Both need a camera that knows the truth (the simulator); on another camera the section reports
the accuracy against the stage only.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from dropwatch.config import Config
from dropwatch.evaluation.accuracy import error_stats, paper_grid
from dropwatch.evaluation.context import EvalContext
from dropwatch.evaluation.methods import (DROPWATCH, PAPER, measure_accuracy,
                                          measure_repeatability, method_config)
from dropwatch.storage.report_files import Section, Table

TITLE = "Targets: the paper's method and dropwatch's on the same frames"
REPEATABILITY_TARGET = 1.5  # × the Cramér–Rao bound, every axis
ACCURACY_TARGET = 1.1  # × the oracle floor
METHODS = (PAPER, DROPWATCH)

# Issue 16's size targets (the ``size`` section checks them), against the simulated truth:
SIZE_SPHERE_MEAN_ABS_PCT = 1.5  # mean |volume error|, spheres of 20-70 µm, mirror defocused
SIZE_SPHEROID_MEAN_ABS_PCT = 3.0  # ... spheroids of aspect up to SIZE_SPHEROID_MAX_ASPECT
SIZE_SPHEROID_MAX_ASPECT = 1.3
SIZE_REPEATABILITY_PCT = 0.5  # 1 σ of the volume of a droplet at rest, % of its mean
# The anchors the README states beside them: shadow imaging by one camera, about 6 % coefficient
# of variation (a 2025 comparison); two orthogonal views, under 1 % for axisymmetric drops.
SIZE_ANCHOR_ONE_CAMERA_CV_PCT = 6.0
SIZE_ANCHOR_TWO_VIEWS_PCT = 1.0


def at_rest(ctx: EvalContext, method) -> Config:
    """The method's config with the droplet at rest (see :meth:`EvalContext.at_rest`): else
    the detectors' bias, which changes with where the droplet falls on the pixel grid, would
    count as scatter."""
    return ctx.at_rest(method_config(ctx, method))


def run(ctx: EvalContext) -> Section:
    section = Section("targets", TITLE)
    points = paper_grid(ctx)
    n_frames = ctx.n(100, 15)
    results = {}
    for method in METHODS:
        config = method_config(ctx, method)
        acc = measure_accuracy(ctx, config, points)
        rep = measure_repeatability(ctx, at_rest(ctx, method), n_frames)
        entry = {"label": method.label, "detector": method.detector,
                 "calibration": method.calibration,
                 "vs_stage": error_stats(acc.grid.error_um) if len(acc.grid.measured_um) > 1
                 else None,
                 "vs_droplet": acc.stats("droplet"), "floor_vs_droplet": acc.stats("floor"),
                 "repeatability": rep}
        if entry["vs_droplet"] and entry["floor_vs_droplet"]:
            entry["mean_3d_over_floor"] = (entry["vs_droplet"]["mean_3d_um"]
                                           / entry["floor_vs_droplet"]["mean_3d_um"])
        results[method.key] = entry
    section.figures = {"grid_points": len(points), "repeat_frames": n_frames,
                       "targets": {"repeatability_over_crlb": REPEATABILITY_TARGET,
                                   "accuracy_over_floor": ACCURACY_TARGET},
                       "methods": results}
    _tables(section, results)
    if all(r["repeatability"] and "sigma_over_crlb" in r["repeatability"]
           for r in results.values()):
        section.plots["repeatability"] = _plot(results)
    return section


def _mean(stats: dict | None) -> float:
    return stats["mean_3d_um"] if stats else float("nan")


def _tables(section: Section, results: dict) -> None:
    paper, ours = results["paper"], results["dropwatch"]
    rows = []
    for key, r in results.items():
        rep = r["repeatability"] or {}
        ratio = rep.get("sigma_over_crlb", [np.nan] * 3)
        rows.append([r["label"], *rep.get("sigma_um", [np.nan] * 3), *ratio,
                     _mean(r["vs_droplet"]), _mean(r["floor_vs_droplet"]),
                     r.get("mean_3d_over_floor", np.nan), _mean(r["vs_stage"])])
    section.tables.append(Table(
        f"Both methods on the same frames ({section.figures['grid_points']} grid points, "
        f"{section.figures['repeat_frames']} frames of a droplet at rest)",
        ["method", "σX µm", "σY µm", "σZ µm", "σX/CRLB", "σY/CRLB", "σZ/CRLB",
         "mean 3-D error vs droplet µm", "oracle floor µm", "error/floor",
         "mean 3-D error vs stage µm"], rows))
    if not (ours["vs_droplet"] and ours["repeatability"]
            and "sigma_over_crlb" in ours["repeatability"]):
        section.notes.append("This camera does not know the droplets' true positions or the "
                             "Cramér–Rao bound, so the targets cannot be checked here (the "
                             "simulated rig can); the accuracy against the stage is shown.")
        return
    checks = []
    for key, r in results.items():
        worst = max(r["repeatability"]["sigma_over_crlb"])
        checks.append([f"repeatability, worst axis (× CRLB): {key}",
                       f"≤ {REPEATABILITY_TARGET}", worst, worst <= REPEATABILITY_TARGET])
    for key, r in results.items():
        checks.append([f"accuracy (× oracle floor): {key}", f"≤ {ACCURACY_TARGET}",
                       r["mean_3d_over_floor"], r["mean_3d_over_floor"] <= ACCURACY_TARGET])
    never_worse = _mean(ours["vs_droplet"]) <= _mean(paper["vs_droplet"])
    checks.append(["accuracy: dropwatch's mean 3-D error over the paper method's", "≤ 1",
                   _mean(ours["vs_droplet"]) / _mean(paper["vs_droplet"]), never_worse])
    section.figures["met"] = {
        "repeatability": bool(max(ours["repeatability"]["sigma_over_crlb"])
                              <= REPEATABILITY_TARGET),
        "accuracy_floor": bool(ours["mean_3d_over_floor"] <= ACCURACY_TARGET),
        "never_worse_than_paper": bool(never_worse)}
    section.tables.append(Table("Targets", ["target", "required", "measured", "met"], checks))
    section.notes.append(
        "Repeatability is of a droplet at rest (the simulator's droplet jitter switched off), "
        "each frame's position taken about the position of the same frame's exact image "
        "centres through the same calibration, so only detection noise remains. Accuracy is against the droplets' true "
        "positions with their constant flight offset removed; the oracle floor is what the "
        "exact image centres of the same droplets give through the same calibration "
        "procedure, i.e. what the calibration data allows any detector.")


def _plot(results: dict) -> Figure:
    fig = Figure(figsize=(7, 3.2))
    ax = fig.add_subplot()
    width = 0.8 / len(results)
    for i, (key, r) in enumerate(results.items()):
        ax.bar(np.arange(3) + i * width, r["repeatability"]["sigma_over_crlb"], width, label=key)
    ax.axhline(REPEATABILITY_TARGET, color="r", ls="--", label="target")
    ax.axhline(1.0, color="k", lw=0.8, label="Cramér–Rao bound")
    ax.set_xticks(np.arange(3) + width * (len(results) - 1) / 2, ["X", "Y", "Z"])
    ax.set_ylabel("σ / Cramér–Rao bound")
    ax.legend(fontsize="small")
    return fig

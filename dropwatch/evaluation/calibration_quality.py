"""Calibration quality: how well P and Q fit the 27 stage-driven targets.

Reprojection RMS per view (px), the residual at each calibration point (3-D µm: stage position
against the point triangulated from its own centroids; and per view px: centroid against the
projection of the stage position) and the condition numbers of the Hartley-normalised DLT
systems.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from dropwatch.evaluation.context import EvalContext
from dropwatch.geometry import stereo
from dropwatch.geometry.calibration import Calibration
from dropwatch.storage.report_files import Section, Table

TITLE = "Calibration quality"


def residuals(cal: Calibration) -> dict[str, np.ndarray]:
    """Per calibration point: reprojection error per view (px, through the model's lens) and
    the 3-D residual (µm)."""
    return {f"{view}_px": np.linalg.norm(cal.project(view, cal.world_um) - uv, axis=1)
            for view, uv in (("real", cal.uv_real_px), ("mirror", cal.uv_mirror_px))} | {
        "error_3d_um": np.asarray(cal.error_3d_um, float)}


def plot(cal: Calibration, r: dict[str, np.ndarray]) -> Figure:
    fig = Figure(figsize=(11, 5))
    ax_px, ax_um = fig.subplots(2, 1, sharex=True)
    idx = np.arange(len(cal.world_um))
    ax_px.bar(idx - 0.2, r["real_px"], 0.4, label="direct view")
    ax_px.bar(idx + 0.2, r["mirror_px"], 0.4, label="mirror view")
    ax_px.set_ylabel("reprojection error (px)")
    ax_px.legend()
    ax_um.bar(idx, r["error_3d_um"], 0.6, color="tab:green")
    ax_um.set_ylabel("3-D residual (µm)")
    ax_um.set_xlabel("calibration point")
    ax_um.set_xticks(idx)
    fig.suptitle("residual per calibration point")
    fig.tight_layout()
    return fig


def build_section(cal: Calibration) -> Section:
    r = residuals(cal)
    cond = {"real": stereo.condition_number(cal.world_um, cal.uv_real_px),
            "mirror": stereo.condition_number(cal.world_um, cal.uv_mirror_px)}
    figures = {
        "points": int(len(cal.world_um)),
        "rms_real_px": stereo.rms(r["real_px"]),
        "rms_mirror_px": stereo.rms(r["mirror_px"]),
        "max_real_px": float(r["real_px"].max()),
        "max_mirror_px": float(r["mirror_px"].max()),
        "error_3d_mean_um": float(r["error_3d_um"].mean()),
        "error_3d_max_um": float(r["error_3d_um"].max()),
        "condition_real": cond["real"],
        "condition_mirror": cond["mirror"],
        "model": cal.model,
        "lens": {view: lens.to_dict() for view, lens in cal.lens.items()},
        "mirror_plane": cal.mirror_plane,
        "view_sigma_px": cal.view_sigma_px,
        "measured_sigma_px": cal.measured_sigma_px,
    }
    section = Section("calibration", TITLE, figures=figures)
    section.tables.append(Table("summary", ["view", "reprojection RMS (px)", "max (px)",
                                            "DLT condition number"],
                                [["direct", figures["rms_real_px"], figures["max_real_px"],
                                  cond["real"]],
                                 ["mirror", figures["rms_mirror_px"], figures["max_mirror_px"],
                                  cond["mirror"]]]))
    section.tables.append(Table(
        "residual per calibration point",
        ["point", "x (µm)", "y (µm)", "z (µm)", "direct (px)", "mirror (px)", "3-D (µm)"],
        [[i, *map(float, w), float(a), float(b), float(e)]
         for i, (w, a, b, e) in enumerate(zip(cal.world_um, r["real_px"], r["mirror_px"],
                                              r["error_3d_um"]))]))
    section.plots["residuals"] = plot(cal, r)
    section.notes.append(f"Model: {cal.summary()}.")
    section.notes.append(
        f"{figures['points']} calibration points. Reprojection error: image distance between a "
        "point's averaged centroid and the projection of its stage position (px). 3-D residual: "
        "distance between the stage position and the point triangulated from its own centroids "
        "(µm). Condition number: largest over second-smallest singular value of the normalised "
        "DLT system (its smallest is ~0 by construction); large means an ill-posed fit.")
    return section


def run(ctx: EvalContext) -> Section:
    return build_section(ctx.calibration())

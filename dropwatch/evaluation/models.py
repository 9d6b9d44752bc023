"""Calibration models side by side: the paper's two DLTs, each refined (with and without a radial
lens term), and the mirror-constrained model (one camera and the mirror plane), all fitted to the
same calibration targets and all triangulating the same held-out grid frames.

Each model is fitted twice: from every calibration point (the paper's 27-point cube) and from
few points (the cube's 8 vertices and its centre), where a model with fewer parameters should
hold up better. Errors are against the droplets' true positions when the camera knows them
(constant offset removed), else against the stage's reported positions.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from dropwatch.evaluation.accuracy import error_stats, grid_um, measure_grid
from dropwatch.evaluation.context import EvalContext
from dropwatch.geometry.calibration import Calibration, CalibrationError, fit_calibration
from dropwatch.monitor.calibration_procedure import frame_centre_px
from dropwatch.storage.report_files import Section, Table

TITLE = "Calibration models side by side"
MODELS = (("dlt", 0), ("refined", 0), ("refined", 1), ("mirror", 0), ("mirror", 1))


def few_points(world_um: np.ndarray) -> np.ndarray:
    """Indices of the 8 corners of the points' bounding box and the point nearest its centre,
    or an empty array when the points do not have all 8 corners (custom point sets)."""
    lo, hi = world_um.min(axis=0), world_um.max(axis=0)
    tol = 1e-6 * max(1.0, float(np.max(hi - lo)))
    extreme = (np.isclose(world_um, lo, atol=tol) | np.isclose(world_um, hi, atol=tol)).all(1)
    corners = np.flatnonzero(extreme)
    if len(corners) != 8:
        return np.array([], dtype=int)
    centre = int(np.argmin(np.linalg.norm(world_um - (lo + hi) / 2, axis=1)))
    return np.append(corners, centre)


def refit(cal: Calibration, model: str, radial: int, subset: np.ndarray | None = None,
          centre_px=None) -> Calibration:
    """``cal``'s targets (or a ``subset`` of them) fitted again with another model."""
    idx = np.arange(len(cal.world_um)) if subset is None else subset
    return fit_calibration(cal.world_um[idx], cal.uv_real_px[idx], cal.uv_mirror_px[idx],
                           model=model, radial_terms=radial, view_sigma_px=cal.view_sigma_px,
                           distortion_centre_px=centre_px)


def run(ctx: EvalContext) -> Section:
    section = Section("models", TITLE)
    cal = ctx.calibration()
    c = ctx.config.core.calibration
    n = ctx.n(6, 3)
    res = measure_grid(ctx, grid_um(c.centre_um, n, c.cube_um / n, end_um=c.cube_um / 2.0),
                       calibration=cal)
    truth = res.true_droplet_um is not None
    reference = res.true_droplet_um if truth else res.stage_um
    subsets = {"all": None}
    few = few_points(cal.world_um)
    if len(few):
        subsets["few"] = few
    centre = frame_centre_px(ctx.config.core.scene.view_rects())
    figures: dict = {"grid_points": len(res.measured_um), "against": "droplet truth" if truth
                     else "stage", "calibration_points": {"all": len(cal.world_um),
                                                          "few": int(len(few))},
                     "models": {}}
    rows = []
    for model, radial in MODELS:
        key = model + (f"+{radial}k" if radial else "")
        figures["models"][key] = {}
        for subset_name, subset in subsets.items():
            try:
                m = refit(cal, model, radial, subset, centre)
            except CalibrationError as exc:
                figures["models"][key][subset_name] = {"error": str(exc)}
                continue
            X, _ = m.pair().triangulate(res.uv_px[:, 0], res.uv_px[:, 1])
            err = X - reference
            if truth:
                err = err - err.mean(axis=0)
            s = error_stats(err)
            figures["models"][key][subset_name] = {"rms_px": m.rms_px, "held_out": s}
            rows.append([key, f"{len(m.world_um)} points", m.rms_px["real"],
                         m.rms_px["mirror"], s["mean_3d_um"], s["max_3d_um"]])
    section.figures = figures
    section.tables.append(Table(
        f"Each model fitted to the same targets, then triangulating the same {len(reference)} "
        f"held-out grid frames (3-D error against the {figures['against']}, µm)",
        ["model", "fitted from", "reprojection RMS direct px", "reprojection RMS mirror px",
         "mean 3-D error µm", "max 3-D error µm"], rows))
    section.notes.append(
        "dlt: the paper's two independent DLTs (22 parameters); refined: each refined by "
        "minimising its reprojection error; mirror: one camera and the mirror plane, the "
        "virtual camera its exact reflection (14 parameters); +1k: one radial lens coefficient "
        f"(about the frame centre {centre[0]:g}, {centre[1]:g} px; the mirror model shares "
        "one lens between the views). Reprojection RMS is on the points each was fitted to.")
    section.plots["models"] = _plot(figures)
    return section


def _plot(figures: dict) -> Figure:
    fig = Figure(figsize=(7, 3.2))
    ax = fig.add_subplot()
    keys = list(figures["models"])
    for j, subset in enumerate(("all", "few")):
        values = [figures["models"][k].get(subset, {}).get("held_out", {}).get("mean_3d_um",
                                                                                np.nan)
                  for k in keys]
        label = f"{figures['calibration_points'][subset]} points"
        ax.bar(np.arange(len(keys)) + 0.4 * j, values, 0.4, label=label)
    ax.set_xticks(np.arange(len(keys)) + 0.2, keys)
    ax.set_ylabel(f"mean 3-D error vs {figures['against']} (µm)")
    ax.legend(fontsize="small")
    return fig

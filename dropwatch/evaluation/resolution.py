"""Resolution (paper §4.1, Fig. 9): micrometres per pixel along X, Y and Z across the calibrated
cube, from the calibration's P and Q.

The resolution at a point along an axis is the stage displacement along that axis that moves
the stacked image coordinates of both views by one pixel RMS
(:func:`dropwatch.geometry.stereo.resolution_um_per_px`): smaller is finer. The paper reports about
2.52 µm/px on the X-Y plane and a finer Z.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from dropwatch.evaluation.context import EvalContext
from dropwatch.geometry import stereo
from dropwatch.geometry.calibration import Calibration, grid_points_um
from dropwatch.storage.report_files import Section, Table

TITLE = "Resolution (§4.1, Fig. 9)"
AXES = "XYZ"
PAPER_XY_UM_PER_PX = 2.52


def resolution_grid(cal: Calibration, centre_um, cube_um: float, n: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The n×n×n grid over the cube (N×3 µm) and the resolution at each point (N×3, µm/px
    along X, Y, Z)."""
    points = grid_points_um(centre_um, cube_um, n)
    return points, stereo.resolution_um_per_px(cal.P, cal.Q, points)


def resolution_stats(res_um_per_px: np.ndarray) -> dict[str, float]:
    """Per axis: mean, min, max (µm/px), max/min ratio and std/mean (uniformity); and the
    X-Y mean the paper quotes."""
    res = np.asarray(res_um_per_px, float)
    out: dict[str, float] = {}
    for i, axis in enumerate(AXES):
        r = res[:, i]
        a = axis.lower()
        out[f"{a}_mean_um_per_px"] = float(r.mean())
        out[f"{a}_min_um_per_px"] = float(r.min())
        out[f"{a}_max_um_per_px"] = float(r.max())
        out[f"{a}_max_over_min"] = float(r.max() / r.min())
        out[f"{a}_cv"] = float(r.std() / r.mean())
    out["xy_mean_um_per_px"] = float(res[:, :2].mean())
    return out


def plot(points_um: np.ndarray, res: np.ndarray, n: int) -> Figure:
    """Fig. 9: (a) per-axis resolution over the X-Y plane (averaged over Z), (b) a boxplot per
    axis over the whole cube."""
    fig = Figure(figsize=(13, 3.4))
    axs = fig.subplots(1, 4)
    xs = np.unique(points_um[:, 0])
    ys = np.unique(points_um[:, 1])
    # grid_points_um orders points x-major, then y, then z.
    cube = res.reshape(n, n, n, 3)
    hx = (xs[-1] - xs[0]) / max(n - 1, 1) / 2  # each cell centred on its grid point
    hy = (ys[-1] - ys[0]) / max(n - 1, 1) / 2
    for i, axis in enumerate(AXES):
        plane = cube[:, :, :, i].mean(axis=2)  # [x, y]
        ax = axs[i]
        im = ax.imshow(plane.T, origin="lower", aspect="equal",
                       extent=(xs[0] - hx, xs[-1] + hx, ys[0] - hy, ys[-1] + hy))
        fig.colorbar(im, ax=ax, label="µm/px")
        ax.set_title(f"{axis} resolution over X-Y")
        ax.set_xlabel("X (µm)")
        ax.set_ylabel("Y (µm)")
    axs[3].boxplot([res[:, i] for i in range(3)])
    axs[3].set_xticks([1, 2, 3], list(AXES))
    axs[3].set_ylabel("µm per pixel")
    axs[3].set_title("per axis, whole cube")
    fig.tight_layout()
    return fig


def build_section(points_um: np.ndarray, res: np.ndarray, n: int) -> Section:
    s = resolution_stats(res)
    section = Section("resolution", TITLE, figures={"grid_points_per_axis": n, **s})
    section.tables.append(Table(
        "resolution, µm per pixel (smaller is finer)",
        ["axis", "mean", "min", "max", "max/min", "std/mean"],
        [[a, s[f"{a.lower()}_mean_um_per_px"], s[f"{a.lower()}_min_um_per_px"],
          s[f"{a.lower()}_max_um_per_px"], s[f"{a.lower()}_max_over_min"], s[f"{a.lower()}_cv"]]
         for a in AXES]))
    section.tables.append(Table("paper vs this rig", ["figure", "paper", "measured"],
                                [["X-Y mean resolution (µm/px)", PAPER_XY_UM_PER_PX,
                                  s["xy_mean_um_per_px"]]]))
    section.plots["resolution"] = plot(points_um, res, n)
    section.notes.append(
        f"Resolution at {n}×{n}×{n} points across the calibrated cube, from P and Q: the stage "
        "displacement along each axis that moves both views' image coordinates by one pixel RMS, "
        "in µm per pixel (smaller is finer). Uniformity: max/min ratio and std/mean per axis.")
    return section


def run(ctx: EvalContext) -> Section:
    cal = ctx.calibration()
    c = ctx.config.core.calibration
    n = ctx.n(5, 3)
    points, res = resolution_grid(cal, c.centre_um, c.cube_um, n)
    return build_section(points, res, n)

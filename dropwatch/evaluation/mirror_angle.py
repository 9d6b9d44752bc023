"""§3.1 mirror angle (Fig. 8): the resolution index r(θ) = 1/cos θ + 1/sin θ, smallest at 45°,
and the resolution measured from a calibration at several mirror angles on the simulated rig."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from dropwatch.evaluation import rig_variants
from dropwatch.evaluation.context import EvalContext
from dropwatch.geometry import stereo
from dropwatch.simulation import Condition
from dropwatch.storage.report_files import Section, Table

TITLE = "Mirror angle and resolution (Fig. 8)"


def resolution_index(theta_deg) -> np.ndarray:
    """The paper's resolution index r(θ) = 1/cos θ + 1/sin θ (lower is finer)."""
    t = np.radians(np.asarray(theta_deg, dtype=float))
    return 1.0 / np.cos(t) + 1.0 / np.sin(t)


def run(ctx: EvalContext) -> Section:
    section = Section("mirror", TITLE)
    f = section.figures
    theta = np.linspace(20.0, 70.0, 501)
    r = resolution_index(theta)
    i_min = int(np.argmin(r))
    f["index_min_deg"] = float(theta[i_min])
    f["index_min"] = float(r[i_min])
    f["index_at_45"] = float(resolution_index(45.0))  # 2√2
    f["index_at_20"] = float(resolution_index(20.0))
    f["index_at_70"] = float(resolution_index(70.0))
    measured: list[dict] = []
    camera = ctx.config.plugins["camera"]
    if rig_variants.missing(ctx.config, ctx.registry, Condition.MIRROR_ANGLE_DEG):
        section.notes.append(
            f"The camera ({camera.type}) is not simulated: the mirror cannot be turned from "
            "here, so only the resolution index is shown. To measure, set the mirror to each "
            "angle, calibrate, and compare the calibrations' resolution.")
    else:
        angles = [40.0, 45.0, 50.0] if ctx.quick else [30.0, 40.0, 45.0, 50.0, 60.0]
        centre = np.asarray(ctx.config.core.calibration.centre_um, dtype=float)
        for k, angle in enumerate(angles):
            changes = rig_variants.set_conditions(ctx.config, ctx.registry,
                                               {Condition.MIRROR_ANGLE_DEG: angle})
            if ctx.quick:  # a preview: one frame per calibration point
                changes["calibration"] = {"frames_per_point": 1}
            config = ctx.variant(changes)
            rig = ctx.rig(config)
            try:
                calibration = ctx.calibrate(rig, config)
            finally:
                rig.close()
            res = stereo.resolution_um_per_px(calibration.P, calibration.Q, centre)
            measured.append({"mirror_angle_deg": angle, "x_um_per_px": float(res[0]),
                             "y_um_per_px": float(res[1]), "z_um_per_px": float(res[2]),
                             "index": float(resolution_index(angle)),
                             "calibration_residual_um": calibration.mean_error_3d_um})
            ctx.progress("mirror angle", k + 1, len(angles))
        f["measured"] = measured
        section.tables.append(Table(
            "Resolution at the cube centre from a calibration at each mirror angle",
            ["mirror °", "X µm/px", "Y µm/px", "Z µm/px", "r(θ)", "calibration residual µm"],
            [[m["mirror_angle_deg"], m["x_um_per_px"], m["y_um_per_px"], m["z_um_per_px"],
              m["index"], m["calibration_residual_um"]] for m in measured]))
        setting = rig_variants.setting(ctx.config, ctx.registry, Condition.MIRROR_ANGLE_DEG)
        section.notes.append(
            f"Measured on the simulated rig: each angle is its own camera.{setting} "
            "variant, calibrated on the cube; resolution is geometry.resolution_um_per_px "
            "(stage µm that move both views' image points by 1 px RMS) at the cube centre. "
            "The camera looks along Y, so Y is the depth the mirror view resolves: it is the "
            "axis r(θ) speaks of.")
        if ctx.quick:
            section.notes.append("Quick mode: each calibration averages 1 frame per point.")
    section.notes.append("r(θ) is the paper's index of the depth resolution of the mirror view; "
                         "its minimum, 2√2 at 45°, is why the mirror is set at 45°.")
    section.plots["mirror_resolution"] = _plot(theta, r, measured)
    return section


def _plot(theta, r, measured: list[dict]) -> Figure:
    fig = Figure(figsize=(6.5, 4.0))
    ax = fig.add_subplot()
    ax.plot(theta, r, color="k", label="r(θ) = 1/cos θ + 1/sin θ")
    ax.plot([45.0], [resolution_index(45.0)], "ko", ms=4)
    ax.set_xlabel("mirror angle θ, degrees")
    ax.set_ylabel("resolution index r(θ)")
    if measured:
        ax2 = ax.twinx()
        a = [m["mirror_angle_deg"] for m in measured]
        for key, colour in (("x", "tab:blue"), ("y", "tab:orange"), ("z", "tab:green")):
            ax2.plot(a, [m[f"{key}_um_per_px"] for m in measured], "o--", color=colour,
                     label=f"measured {key.upper()}")
        ax2.set_ylabel("measured resolution, µm/px")
        lines = ax.get_legend_handles_labels()
        lines2 = ax2.get_legend_handles_labels()
        ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, loc="upper center",
                  bbox_to_anchor=(0.5, -0.15), ncol=4, frameon=False)
    else:
        ax.legend(fontsize=8)
    ax.set_title("Mirror angle: resolution index and measured resolution (Fig. 8)")
    return fig

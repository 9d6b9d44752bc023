"""§4.5 working environment study: accuracy with and without room light (the paper: ~307 lux
against ~0 lux, no difference, since the strobe outshines what the ~1° view takes in)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from dropwatch.evaluation import rig_variants
from dropwatch.evaluation.context import EvalContext
from dropwatch.monitor.calibration_procedure import measure_at_points
from dropwatch.simulation import Condition
from dropwatch.storage.report_files import Section, Table
from dropwatch.types import DropletStatus

TITLE = "Working environment: ambient light (§4.5)"

# Unstrobed light inside the views as a fraction of the backlight's grey level
# (Condition.AMBIENT_LIGHT): 0.1 adds ~20 grey levels to a ~200 backlight, clearly visible in the
# image yet short of saturating it, a generous stand-in for a lit room seen through a ~1° view.
AMBIENT_LIGHT = 0.1


def grid_points_um(config, per_axis: int) -> np.ndarray:
    """A per_axis³ grid filling the inner 3/4 of the calibrated cube."""
    cal = config.core.calibration
    half = 0.375 * cal.cube_um
    ticks = np.linspace(-half, half, per_axis)
    g = np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 3)
    return g + np.asarray(cal.centre_um, dtype=float)


def accuracy(ctx: EvalContext, config, points_um: np.ndarray, label: str) -> dict:
    """Calibrate a fresh rig of ``config``, then locate the droplet at each grid point at the
    calibration delay; the error is against the stage's reported position."""
    rig = ctx.rig(config)
    try:
        calibration = ctx.calibrate(rig, config)
        core = config.core
        measured = measure_at_points(
            rig, calibration, points_um, delay_us=calibration.delay_us,
            pulse_width_us=core.monitor.pulse_width_us, approach_um=core.calibration.approach_um,
            settle_timeout_s=core.calibration.settle_timeout_s,
            grab_timeout_s=core.monitor.grab_timeout_s, trigger=core.monitor.trigger,
            progress=lambda done, total: ctx.progress(label, done, total))
    finally:
        rig.close()
    ok = [m for m in measured if m.droplet.status is DropletStatus.OK]
    err = np.array([np.linalg.norm(m.droplet.position_um - m.stage_um) for m in ok])
    axis_err = np.array([np.abs(m.droplet.position_um - m.stage_um) for m in ok]).reshape(-1, 3)
    return {
        "points": len(measured), "located": len(ok),
        "mean_error_um": float(err.mean()) if len(err) else None,
        "max_error_um": float(err.max()) if len(err) else None,
        "mean_abs_error_xyz_um": axis_err.mean(axis=0).tolist() if len(err) else None,
        "calibration_residual_um": calibration.mean_error_3d_um,
    }


def run(ctx: EvalContext) -> Section:
    section = Section("illumination", TITLE)
    per_axis = ctx.n(4, 2)
    points = grid_points_um(ctx.config, per_axis)
    camera = ctx.config.plugins["camera"]
    if rig_variants.missing(ctx.config, ctx.registry, Condition.AMBIENT_LIGHT):
        section.figures["as_configured"] = accuracy(ctx, ctx.config, points, "illumination")
        section.notes.append(
            f"The camera ({camera.type}) is not simulated, so the room light cannot be switched "
            "from here: this is the accuracy under the present light only. On a real rig the "
            "operator switches the room light (e.g. ~307 lux and ~0 lux, as in the paper) and "
            "runs this section once under each.")
        return section
    base = float(rig_variants.value_of(ctx.config, ctx.registry, Condition.AMBIENT_LIGHT))
    conditions = {"dark": 0.0, "ambient": max(AMBIENT_LIGHT, base)}
    results = {}
    for name, level in conditions.items():
        changes = rig_variants.set_conditions(ctx.config, ctx.registry,
                                           {Condition.AMBIENT_LIGHT: level})
        if ctx.quick:  # a preview: one frame per calibration point
            changes["calibration"] = {"frames_per_point": 1}
        config = ctx.variant(changes)
        results[name] = {"ambient_light": level,
                         **accuracy(ctx, config, points, f"illumination ({name})")}
    f = section.figures
    f["grid"] = f"{per_axis}x{per_axis}x{per_axis}"
    f.update(results)
    d, a = results["dark"]["mean_error_um"], results["ambient"]["mean_error_um"]
    f["difference_um"] = (a - d) if d is not None and a is not None else None
    section.tables.append(Table(
        f"Mean 3-D error over a {f['grid']} grid (vs the stage's reported positions)",
        ["condition", "ambient_light", "located", "mean error µm", "max error µm",
         "calibration residual µm"],
        [[name, r["ambient_light"], f"{r['located']}/{r['points']}", r["mean_error_um"],
          r["max_error_um"], r["calibration_residual_um"]] for name, r in results.items()]))
    section.plots["illumination_accuracy"] = _plot(results)
    section.notes.append(
        f"ambient_light is unstrobed stray light as a fraction of the backlight's grey level; "
        f"{conditions['ambient']:g} adds ~{conditions['ambient'] * 100:.0f}% of the strobe's "
        "light to every pixel (not shadowed by the droplet). Each condition is calibrated on its "
        "own, as a rig would be in its room.")
    if ctx.quick:
        section.notes.append("Quick mode: each calibration averages 1 frame per point.")
    section.notes.append("On a real rig the operator switches the room light and runs this "
                         "section under each light level; the simulator only stands in for it.")
    return section


def _plot(results: dict) -> Figure:
    fig = Figure(figsize=(5.0, 3.6))
    ax = fig.add_subplot()
    names = list(results)
    values = [results[n]["mean_error_um"] or 0.0 for n in names]
    bars = ax.bar([f"{n}\n(ambient {results[n]['ambient_light']:g})" for n in names], values,
                  color=["tab:grey", "tab:orange"][:len(names)])
    for bar, v in zip(bars, values):
        ax.text(bar.get_x() + bar.get_width() / 2, v, f"{v:.2f}", ha="center", va="bottom")
    ax.set_ylabel("mean 3-D error, µm")
    ax.set_title("Accuracy with and without ambient light")
    return fig

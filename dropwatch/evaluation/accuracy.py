"""Accuracy (paper §4.2, Fig. 10): a grid of stage positions inside the calibrated cube, each
measured once through the live procedure, compared with the stage.

The paper takes 11 points per axis at 40 µm pitch across its 400 µm cube and drops the first of
each axis (it is where backlash is taken up), leaving 10×10×10 = 1000 points; quick mode takes
4×4×4 at 100 µm pitch over the same cube. Ground truth is the position the stage reports, as in
the paper; on the simulator each frame also carries the true stage position.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure
from scipy import stats

from dropwatch.config import Config
from dropwatch.evaluation.context import EvalContext
from dropwatch.evaluation.oracle import oracle_rig
from dropwatch.geometry.calibration import CalibrationError
from dropwatch.monitor.calibration_procedure import calibrate_rig, measure_at_points
from dropwatch.storage.report_files import Section, Table
from dropwatch.types import DropletStatus, TruthKey

TITLE = "Accuracy (§4.2, Fig. 10)"
AXES = "XYZ"
PAPER = {"mean_3d_um": 2.7, "std_max_um": 2.0, "max_abs_um": 10.0}


def grid_um(centre_um, n: int, pitch_um: float, end_um: float = 200.0) -> np.ndarray:
    """``n`` points per axis at ``pitch_um`` ending at ``end_um`` from the centre (the paper's
    11 points at 40 µm from −200 to +200 with the first dropped): an n³×3 array."""
    axis = (np.arange(n) - (n - 1)) * float(pitch_um) + float(end_um)
    return np.asarray(centre_um, float) + np.array(list(itertools.product(axis, repeat=3)))


@dataclass(frozen=True)
class GridResult:
    """The raw measurement: one row per grid point that was located (status ok)."""

    points_um: np.ndarray  # every commanded grid point, N×3
    measured_um: np.ndarray  # M×3, located points only
    stage_um: np.ndarray  # M×3, the stage's reported positions
    true_stage_um: np.ndarray | None  # M×3 where the frames carry truth (simulator), else None
    n_total: int
    true_droplet_um: np.ndarray | None = None  # M×3, the droplets' true positions (simulator)
    uv_px: np.ndarray | None = None  # M×2×2, the centroids (direct, mirror) they were located from

    @property
    def error_um(self) -> np.ndarray:
        """Measured minus stage-reported position (the paper's error)."""
        return self.measured_um - self.stage_um

    @property
    def truth_error_um(self) -> np.ndarray | None:
        """Measured minus true stage position, its constant (mean) offset removed."""
        return _offset_removed(self.measured_um, self.true_stage_um)

    @property
    def droplet_error_um(self) -> np.ndarray | None:
        """Measured minus the droplet's true position, their constant (mean) offset removed:
        calibration maps stage positions, and the droplet is a constant flight away from the
        nozzle; jitter of the droplet about it is real motion the measurement must see."""
        return _offset_removed(self.measured_um, self.true_droplet_um)

    @property
    def truth_offset_um(self) -> np.ndarray | None:
        if self.true_stage_um is None:
            return None
        return (self.measured_um - self.true_stage_um).mean(axis=0)


def _offset_removed(measured_um: np.ndarray, truth_um: np.ndarray | None) -> np.ndarray | None:
    """Measured minus ``truth_um`` with the constant (mean) offset removed; None without truth."""
    if truth_um is None:
        return None
    err = measured_um - truth_um
    return err - err.mean(axis=0)


def measure_grid(ctx: EvalContext, points_um: np.ndarray, config: Config | None = None,
                 calibration=None, wrap=lambda rig: rig) -> GridResult:
    """Measure ``points_um`` on a fresh rig of ``config`` (default: ctx's) with ``calibration``
    (default: ``ctx.calibration()``), approaching each point as calibration does; ``wrap``
    changes the rig first (the oracle swaps its detector)."""
    config = config or ctx.config
    cal = calibration or ctx.calibration()
    c = config.core
    rig = ctx.rig(config)
    try:
        results = measure_at_points(
            wrap(rig), cal, points_um, delay_us=c.calibration.delay_us,
            pulse_width_us=c.monitor.pulse_width_us, approach_um=c.calibration.approach_um,
            settle_timeout_s=c.calibration.settle_timeout_s,
            grab_timeout_s=c.monitor.grab_timeout_s, trigger=c.monitor.trigger,
            progress=lambda done, total: ctx.progress("accuracy grid", done, total))
    finally:
        rig.close()
    return _grid_result(points_um, results)


def _grid_result(points_um, results) -> GridResult:
    ok = [r for r in results if r.droplet.status is DropletStatus.OK]
    measured = np.array([r.droplet.position_um for r in ok]).reshape(-1, 3)
    stage = np.array([r.stage_um for r in ok]).reshape(-1, 3)
    truth = {}
    for key in (TruthKey.STAGE_UM, TruthKey.DROPLET_UM):
        if ok and all(r.truth and key in r.truth for r in ok):
            truth[key] = np.array([r.truth[key] for r in ok], dtype=float).reshape(-1, 3)
    uv = np.array([[(v.u_px, v.v_px) for v in sorted(r.droplet.views, key=_view_order)]
                   for r in ok], dtype=float).reshape(-1, 2, 2)
    return GridResult(np.asarray(points_um, float), measured, stage, truth.get(TruthKey.STAGE_UM),
                      len(results), truth.get(TruthKey.DROPLET_UM), uv)


def _view_order(view_result) -> int:
    return ("real", "mirror").index(view_result.view)


def error_stats(err_um: np.ndarray) -> dict[str, float]:
    """Per-axis mean, sample std and max |error|, and the Euclidean 3-D error's mean, median
    and max (µm)."""
    err_um = np.asarray(err_um, float)
    d = np.linalg.norm(err_um, axis=1)
    out = {"mean_3d_um": float(d.mean()), "median_3d_um": float(np.median(d)),
           "max_3d_um": float(d.max())}
    for i, axis in enumerate(AXES):
        e = err_um[:, i]
        out[f"{axis.lower()}_mean_um"] = float(e.mean())
        out[f"{axis.lower()}_std_um"] = float(e.std(ddof=1)) if len(e) > 1 else float("nan")
        out[f"{axis.lower()}_max_abs_um"] = float(np.abs(e).max())
    return out


def describe(name: str, err_um: np.ndarray) -> str:
    """Text lines for a terminal (the benchmark script prints these)."""
    s = error_stats(err_um)
    lines = [f"{name}: mean 3-D error {s['mean_3d_um']:.3f} µm (median {s['median_3d_um']:.3f}, "
             f"max {s['max_3d_um']:.3f})"]
    for axis in "xyz":
        lines.append(f"    {axis.upper()}: mean {s[axis + '_mean_um']:+.3f} µm, std "
                     f"{s[axis + '_std_um']:.3f} µm, max |e| {s[axis + '_max_abs_um']:.3f} µm")
    return "\n".join(lines)


def histograms(err_um: np.ndarray, title: str) -> Figure:
    """Fig. 10(a–c): a histogram of each axis's error with its normal fit, and (d) a boxplot of
    the Euclidean 3-D error."""
    fig = Figure(figsize=(12, 3.2))
    axs = fig.subplots(1, 4)
    for i, axis in enumerate(AXES):
        e = err_um[:, i]
        mu, sigma = stats.norm.fit(e)
        ax = axs[i]
        ax.hist(e, bins=max(5, min(40, len(e) // 10)), density=True, alpha=0.6)
        if sigma > 0:
            x = np.linspace(e.min(), e.max(), 200)
            ax.plot(x, stats.norm.pdf(x, mu, sigma), "r-")
        ax.set_title(f"{axis}: μ={mu:+.3f}, σ={sigma:.3f} µm")
        ax.set_xlabel(f"{axis} error (µm)")
    axs[3].boxplot(np.linalg.norm(err_um, axis=1))
    axs[3].set_title("3-D distance error")
    axs[3].set_ylabel("µm")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def paper_grid(ctx: EvalContext) -> np.ndarray:
    """The paper's grid scaled to the configured cube: 10 points per axis at cube/10 pitch
    (40 µm for 400 µm), quick mode 4 at cube/4."""
    c = ctx.config.core.calibration
    n = ctx.n(10, 4)
    return grid_um(c.centre_um, n, c.cube_um / n, end_um=c.cube_um / 2.0)


def run(ctx: EvalContext) -> Section:
    points = paper_grid(ctx)
    section = build_section(measure_grid(ctx, points))
    floor = oracle_floor(ctx, points)
    if floor is None:
        section.notes.append("This camera does not know the exact image centres, so the oracle "
                             "floor (what the calibration data allows any detector) is left out.")
    elif "vs_stage" in section.figures and len(floor.measured_um) >= 2:
        rows = []
        for key, err in (("stage", floor.error_um), ("droplet", floor.droplet_error_um)):
            if err is None or f"vs_{key}" not in section.figures:
                continue
            floor_stats = error_stats(err)
            ratio = section.figures[f"vs_{key}"]["mean_3d_um"] / floor_stats["mean_3d_um"]
            section.figures[f"oracle_floor_vs_{key}"] = floor_stats
            section.figures[f"mean_3d_over_oracle_floor_vs_{key}"] = ratio
            rows.append([f"mean 3-D error vs {'stage' if key == 'stage' else 'droplet truth'} "
                         "(µm)", section.figures[f"vs_{key}"]["mean_3d_um"],
                         floor_stats["mean_3d_um"], ratio])
        section.tables.append(Table(
            "the detector against the oracle floor (exact image centres, same droplets, same "
            "calibration procedure)", ["figure", "detector", "oracle floor", "ratio"], rows))
    return section


def oracle_floor(ctx: EvalContext, points_um: np.ndarray,
                 config: Config | None = None) -> GridResult | None:
    """The grid measured with the exact image centres, through a calibration made the same way
    (``config``'s calibration section, default ctx's) from the exact centres; None when the
    camera does not know them (the exact detector then sees no droplet, and no calibration can
    be made)."""
    config = config or ctx.config
    rig = ctx.rig(config)  # fresh, so it sees the same droplets as the detector's calibration
    try:
        cal = calibrate_rig(oracle_rig(rig), config)
    except CalibrationError:
        return None
    finally:
        rig.close()
    return measure_grid(ctx, points_um, config=config, calibration=cal, wrap=oracle_rig)


def build_section(res: GridResult, grid_note: str | None = None) -> Section:
    """The section's figures, tables and plots from a measured grid. ``grid_note`` describes the
    grid in the first note (default: the live n×n×n grid, the first point of each axis dropped
    for backlash), e.g. for a grid read from a recording."""
    section = Section("accuracy", TITLE)
    located = len(res.measured_um)
    n = round(res.n_total ** (1 / 3))
    axis = np.unique(res.points_um[:, 0])
    pitch = float(np.diff(axis).mean()) if len(axis) > 1 else float("nan")
    section.figures.update({"grid_points": res.n_total, "located": located,
                            "points_per_axis": n, "pitch_um": pitch})
    if located < 2:
        section.notes.append(f"only {located} of {res.n_total} grid points were located; no "
                             "error statistics")
        return section
    stage = error_stats(res.error_um)
    section.figures["vs_stage"] = stage
    rows = [["mean 3-D error (µm)", PAPER["mean_3d_um"], stage["mean_3d_um"]],
            ["largest per-axis std (µm)", f"< {PAPER['std_max_um']}",
             max(stage[f"{a}_std_um"] for a in "xyz")],
            ["largest per-axis max |error| (µm)", f"≤ {PAPER['max_abs_um']}",
             max(stage[f"{a}_max_abs_um"] for a in "xyz")]]
    for a in "xyz":
        rows.append([f"{a.upper()} mean error (µm)", "-1" if a == "z" else "< 1",
                     stage[f"{a}_mean_um"]])
    truth = res.truth_error_um
    section.plots["errors_vs_stage"] = histograms(res.error_um, "error vs stage reported position")
    grid = grid_note or (f"{n}×{n}×{n}, {section.figures['pitch_um']:g} µm pitch, the first "
                         "point of each axis dropped for backlash")
    section.notes.append(f"{located} of {res.n_total} grid points located ({grid}); errors are "
                         "measured minus the stage's reported position, in µm.")
    if truth is not None:
        t = error_stats(truth)
        section.figures["vs_truth_offset_removed"] = t
        section.figures["truth_offset_um"] = [float(v) for v in res.truth_offset_um]
        rows.append(["mean 3-D error vs true stage, offset removed (µm)", "—", t["mean_3d_um"]])
        section.plots["errors_vs_truth"] = histograms(
            truth, "error vs true stage position, constant offset removed")
        off = res.truth_offset_um
        section.notes.append(
            "Against the simulator's true stage position the error has a constant offset "
            f"({off[0]:+.2f}, {off[1]:+.2f}, {off[2]:+.2f}) µm: every point, in calibration and "
            "here, is approached from below, so the carriage always lags its reported position "
            "by half its backlash. Calibration is fitted to the reported positions and absorbs "
            "the lag, so it is invisible against the stage (the paper's ground truth) and shows "
            "only against the truth; it is removed before the truth statistics.")
    droplet = res.droplet_error_um
    if droplet is not None:
        d = error_stats(droplet)
        section.figures["vs_droplet"] = d
        rows.append(["mean 3-D error vs the droplets' true positions (µm)", "—",
                     d["mean_3d_um"]])
        section.plots["errors_vs_droplet"] = histograms(
            droplet, "error vs the droplet's true position, constant flight offset removed")
        section.notes.append(
            "Against the droplets' true positions (their constant flight from the nozzle "
            "removed) the error is what the measurement gets wrong; against the stage it also "
            "holds the droplets' own jitter about the nozzle and the stage's positioning error, "
            "which are real motion, not measurement error.")
    section.tables.append(Table("paper vs this rig", ["figure", "paper", "measured"], rows))
    section.tables.append(Table(
        "error vs stage reported position (µm)", ["axis", "mean", "std", "max |e|"],
        [[a.upper(), stage[f"{a}_mean_um"], stage[f"{a}_std_um"], stage[f"{a}_max_abs_um"]]
         for a in "xyz"]))
    return section

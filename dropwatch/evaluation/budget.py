"""Error budget: which error source dominates the 3-D error, and by how much.

On the simulated rig every error source can be switched off. Starting from the config as it is,
the sources are switched off one after another (cumulatively) and the grid is calibrated and
measured again each time, against the droplets' true positions. The drop in mean-square 3-D
error at each step is that source's share: independent sources add in variance, and because the
simulator draws each source from its own seeded stream, every step sees the same droplets, so
the differences are not swamped by sampling noise.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from dropwatch.config import ConfigError
from dropwatch.evaluation import rig_variants
from dropwatch.evaluation.accuracy import oracle_floor
from dropwatch.evaluation.context import EvalContext, deep_merge
from dropwatch.evaluation.methods import budget_grid, measure_accuracy
from dropwatch.simulation import ErrorSource
from dropwatch.storage.report_files import Section, Table

TITLE = "Error budget: what the 3-D error is made of"
ORACLE = "oracle"  # a step that replaces the detector by the exact image centres

# (source, what switching it off means, the error source the rig switches off, or ORACLE) in
# the order they are switched off.
STEPS = (
    ("detection noise", "sensor noise off (no read noise, shot noise negligible, 16-bit ADC)",
     ErrorSource.SENSOR_NOISE),
    ("detection bias", "the detector replaced by the exact image centres", ORACLE),
    ("lens model", "lens distortion off (what the calibration's lens model leaves)",
     ErrorSource.LENS_DISTORTION),
    ("stage", "stage positioning error and backlash off", ErrorSource.STAGE_ERROR),
    ("calibration noise", "droplet jitter off (it scatters the calibration targets)",
     ErrorSource.DROPLET_JITTER),
)


def _ms(err_um: np.ndarray) -> float:
    return float(np.mean(np.sum(err_um**2, axis=1)))


def run(ctx: EvalContext) -> Section:
    section = Section("budget", TITLE)
    points = budget_grid(ctx)
    steps = []  # (source, meaning, config, oracle), checked before anything is measured
    changes: dict = {}
    oracle = False
    for source, meaning, switched in (("as configured", "", None),) + STEPS:
        try:
            if switched == ORACLE:
                oracle = True
            elif switched is not None:
                changes = deep_merge(changes, rig_variants.switch_off(ctx.config, ctx.registry,
                                                                   switched))
            steps.append((source, meaning, ctx.variant(changes), oracle))
        except (rig_variants.NotSimulated, ConfigError) as exc:
            section.unavailable = ("the error sources can only be switched off on the "
                                   f"simulated rig ({exc})")
            return section
    runs = []  # (source, meaning, mean-square error µm², mean 3-D error µm)
    for i, (source, meaning, config, oracle) in enumerate(steps):
        res = (oracle_floor(ctx, points, config) if oracle
               else measure_accuracy(ctx, config, points, floor=False).grid)
        err = None if res is None else res.droplet_error_um
        if err is None or len(err) < 2:
            section.unavailable = ("this camera does not know the droplets' true positions, "
                                   "so the error cannot be split by source")
            return section
        runs.append((source, meaning, _ms(err), float(np.linalg.norm(err, axis=1).mean())))
        ctx.progress("error budget", i + 1, len(steps))
    total_ms = runs[0][2]
    rows, shares = [], {}
    for (prev, cur) in zip(runs, runs[1:]):
        part = prev[2] - cur[2]
        shares[cur[0]] = part
        rows.append([cur[0], cur[1], part, np.sqrt(max(part, 0.0)),
                     100 * part / total_ms if total_ms > 0 else np.nan, cur[3]])
    shares["remaining"] = runs[-1][2]
    rows.append(["remaining", "every source above off", runs[-1][2], np.sqrt(runs[-1][2]),
                 100 * runs[-1][2] / total_ms if total_ms > 0 else np.nan, runs[-1][3]])
    dominant = max(shares, key=shares.get)
    ranked = sorted(shares.values(), reverse=True)
    section.figures = {
        "grid_points": len(points), "mean_square_3d_um2": total_ms,
        "mean_3d_um": runs[0][3], "shares_um2": shares,
        "share_percent": {k: 100 * v / total_ms for k, v in shares.items()},
        "dominant": dominant,
        "dominant_over_next": ranked[0] / ranked[1] if ranked[1] > 0 else float("inf")}
    section.tables.append(Table(
        f"Mean-square 3-D error against the droplets' true positions ({len(points)} points; "
        f"as configured: {total_ms:.4g} µm², mean 3-D error {runs[0][3]:.3f} µm)",
        ["source", "switched off by", "share µm²", "as rms µm", "% of total",
         "mean 3-D error after µm"], rows))
    section.notes.append(
        f"{dominant} dominates: {section.figures['share_percent'][dominant]:.0f} % of the "
        f"mean-square error, {section.figures['dominant_over_next']:.1f}× the next source. "
        "Sources are switched off cumulatively in the order listed, so a share is measured with "
        "the sources above it already off; a small negative share is sampling noise.")
    section.plots["budget"] = _plot(section.figures["share_percent"])
    return section


def _plot(share_percent: dict) -> Figure:
    fig = Figure(figsize=(7, 3))
    ax = fig.add_subplot()
    names = list(share_percent)
    ax.barh(names, [max(v, 0.0) for v in share_percent.values()])
    ax.invert_yaxis()
    ax.set_xlabel("% of the mean-square 3-D error")
    return fig

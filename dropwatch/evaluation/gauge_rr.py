"""§4.5: the crossed gauge R&R study (Tables 2–4, Fig. 13 b, c).

The reproducibility factor ("operator") is the calibration operation: each calibration is made on
a freshly built rig with its own noise seed. The parts are test points along an axis; each point
is measured ``repeats`` times with each calibration (fresh frames, approached as in calibration)
and :func:`dropwatch.evaluation.anova.gauge_rr` does the statistics.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from dropwatch.config import Config
from dropwatch.evaluation import anova as grr
from dropwatch.evaluation.context import EvalContext
from dropwatch.geometry.calibration import Calibration
from dropwatch.monitor.calibration_procedure import measure_at_points
from dropwatch.monitor.rig import Rig
from dropwatch.storage.report_files import Section, Table
from dropwatch.types import DropletStatus

TITLE = "Repeatability and reproducibility (crossed gauge R&R, §4.5)"
KEY = "gauge_rr"

AXES = ("X", "Y", "Z")
OFFSETS_UM = (40.0, 50.0, 60.0, 70.0, 80.0)  # the paper's test points along X
TABLE4_SIGMAS_UM = (7.21, 14.43, 21.65)      # the paper's Table 4 spreads (sample std. dev.)
TABLE4_CENTRE_UM = 60.0                       # Table 4 points are centred here along the axis

# The paper's Table 2 (with interaction): source → (DF, SS, MS, F, p); p "< 0.001" kept as text.
PAPER_TABLE2: dict[str, tuple[Any, ...]] = {
    grr.PART: (4, 13833.5, 3458.37, 45404.4, "< 0.001"),
    grr.OPERATOR: (2, 4.0, 2.01, 26.4, "< 0.001"),
    grr.INTERACTION: (8, 0.6, 0.08, 1.1, 0.354),
    grr.REPEATABILITY: (60, 4.0, 0.07, None, None),
    grr.TOTAL: (74, 13842.1, None, None, None),
}
# The paper's Table 3: component → (variance, % contribution, std. dev., % study variation).
PAPER_TABLE3: dict[str, tuple[float, float, float, float]] = {
    "total_grr": (0.146, 0.06, 0.3820, 2.51),
    "repeatability": (0.068, 0.03, 0.2611, 1.72),
    "reproducibility": (0.078, 0.03, 0.2788, 1.84),
    "part_to_part": (230.553, 99.94, 15.1840, 99.97),
    "total": (230.699, 100.00, 15.1888, 100.00),
}
# The paper's Table 4: σ → axis → (% total gauge R&R, % part-to-part).
PAPER_TABLE4: dict[float, dict[str, tuple[float, float]]] = {
    7.21: {"X": (0.41, 99.59), "Y": (0.09, 99.91), "Z": (17.71, 82.29)},
    14.43: {"X": (0.06, 99.94), "Y": (0.04, 99.96), "Z": (2.88, 97.12)},
    21.65: {"X": (0.03, 99.97), "Y": (0.02, 99.98), "Z": (0.97, 99.03)},
}
COMPONENT_LABELS = (("total_grr", "Total gauge R&R"), ("repeatability", "Repeatability"),
                    ("reproducibility", "Reproducibility (calibration)"),
                    ("part_to_part", "Part-to-part"), ("total", "Total variation"))
SOURCE_LABELS = {grr.PART: "Test point location", grr.OPERATOR: "Calibration operation",
                 grr.INTERACTION: "Location × calibration", grr.REPEATABILITY: "Repeatability",
                 grr.TOTAL: "Total"}


# ---------------------------------------------------------------------------- measuring


def measure_crossed(operators: Sequence[tuple[Rig, Calibration]], points_um: np.ndarray,
                    repeats: int, config: Config,
                    progress: Callable[[int, int], None] | None = None) -> np.ndarray:
    """Measure every point ``repeats`` times with every (rig, calibration) pair.

    Returns an array points × calibrations × repeats × 3 (x, y, z in µm). Each pass visits all
    points in order (approached as in calibration) and is repeated ``repeats`` times, so the
    repeats of a point are separate moves and frames. Raises RuntimeError if a droplet was not
    located (the ANOVA needs a balanced design).
    """
    pts = np.asarray(points_um, dtype=float).reshape(-1, 3)
    c = config.core
    out = np.full((len(pts), len(operators), repeats, 3), np.nan)
    total, done = len(operators), 0
    for j, (rig, cal) in enumerate(operators):
        ms = measure_at_points(
            rig, cal, np.tile(pts, (repeats, 1)), delay_us=c.calibration.delay_us,
            pulse_width_us=c.monitor.pulse_width_us, approach_um=c.calibration.approach_um,
            settle_timeout_s=c.calibration.settle_timeout_s,
            grab_timeout_s=c.monitor.grab_timeout_s, trigger=c.monitor.trigger)
        bad = [k for k, m in enumerate(ms) if m.droplet.status is not DropletStatus.OK]
        if bad:
            raise RuntimeError(f"gauge R&R: calibration {j + 1}: {len(bad)} of {len(ms)} "
                               f"measurements located no droplet (first status "
                               f"{ms[bad[0]].droplet.status.value})")
        xyz = np.array([m.droplet.position_um for m in ms]).reshape(repeats, len(pts), 3)
        out[:, j] = xyz.transpose(1, 0, 2)
        done += 1
        if progress:
            progress(done, total)
    return out


def spacing_for_sigma(sigma_um: float, n_points: int) -> float:
    """Spacing of ``n_points`` equally spaced positions whose sample std. dev. is ``sigma_um``
    (sd of k equally spaced points d apart = d·sqrt(k(k+1)/12))."""
    return sigma_um / math.sqrt(n_points * (n_points + 1) / 12.0)


def axis_points(centre_um: Sequence[float], axis: int, offsets_um: Sequence[float]) -> np.ndarray:
    pts = np.tile(np.asarray(centre_um, dtype=float), (len(offsets_um), 1))
    pts[:, axis] += np.asarray(offsets_um, dtype=float)
    return pts


# ---------------------------------------------------------------------------- tables, plots


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None else float(round(x, nd)) if math.isfinite(x) else x


def _anova_table(title: str, table: grr.AnovaTable, paper: bool) -> Table:
    cols = ["Source", "DF", "SS", "MS", "F", "p"]
    if paper:
        cols += ["paper DF", "paper SS", "paper MS", "paper F", "paper p"]
    rows = []
    for r in table.rows:
        row = [SOURCE_LABELS[r.source], r.df, _r(r.ss), _r(r.ms), _r(r.f), _r(r.p, 6)]
        if paper:
            row += list(PAPER_TABLE2.get(r.source, (None,) * 5))
        rows.append(row)
    return Table(title, cols, rows)


def _components_table(res: grr.GaugeRRResult) -> Table:
    comps = res.components
    rows = []
    for name, label in COMPONENT_LABELS:
        c = getattr(comps, name)
        rows.append([label, _r(c.variance, 6), _r(c.percent_contribution), _r(c.std_dev),
                     _r(c.study_variation), _r(c.percent_study_variation),
                     *PAPER_TABLE3[name]])
    return Table(
        f"Table 3: variance components (X, µm²; study variation = {comps.study_multiplier:g} SD); "
        f"ndc = {comps.ndc}",
        ["Source", "Variance", "% contribution", "SD", "Study var.", "% study var.",
         "paper variance", "paper % contribution", "paper SD", "paper % study var."], rows)


def _chart_plot(chart: grr.ControlChart, title: str, ylabel: str):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 3.2))
    ax = fig.add_subplot()
    x = np.arange(len(chart.points))
    for op in dict.fromkeys(chart.operators):
        idx = [k for k, o in enumerate(chart.operators) if o == op]
        ax.plot(x[idx], np.asarray(chart.points)[idx], "o-", label=f"calibration {op}")
    for value, name, style in ((chart.upper, "UCL", "--"), (chart.centre, "centre", "-"),
                               (chart.lower, "LCL", "--")):
        ax.axhline(value, color="k" if name == "centre" else "r", ls=style, lw=0.8,
                   label=f"{name} {value:.4g}")
    ax.set_xticks(x, chart.parts, fontsize=7)
    ax.set_xlabel("test point offset (µm), by calibration operation")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


def _components_plot(res: grr.GaugeRRResult):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.2))
    ax = fig.add_subplot()
    names = COMPONENT_LABELS[:4]
    x = np.arange(len(names))
    comps = res.components
    ax.bar(x - 0.2, [getattr(comps, n).percent_contribution for n, _ in names], 0.4,
           label="% contribution")
    ax.bar(x + 0.2, [getattr(comps, n).percent_study_variation for n, _ in names], 0.4,
           label="% study variation")
    ax.set_xticks(x, [label for _, label in names], fontsize=7)
    ax.set_ylabel("%")
    ax.set_title("Components of variation (Fig. 13 a)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _component_figures(res: grr.GaugeRRResult) -> dict[str, Any]:
    return {name: {k: getattr(getattr(res.components, name), k)
                   for k in ("variance", "percent_contribution", "std_dev", "study_variation",
                             "percent_study_variation")}
            for name, _ in COMPONENT_LABELS}


# ---------------------------------------------------------------------------- section


def _operator_configs(ctx: EvalContext, n: int) -> list[Config]:
    """One config per calibration operation; simulated noise differs through the rig seed."""
    seed = ctx.config.core.rig.seed
    if seed is None:
        return [ctx.config] * n  # a fresh random seed on every build already
    return [ctx.variant({"rig": {"seed": int(seed) + 1000 * k}}) for k in range(n)]


def run(ctx: EvalContext) -> Section:
    n_cal = ctx.n(3, 2)
    n_pts = ctx.n(5, 3)
    repeats = ctx.n(5, 3)
    sigmas = TABLE4_SIGMAS_UM if not ctx.quick else (TABLE4_SIGMAS_UM[1],)
    centre = np.asarray(ctx.config.core.calibration.centre_um, dtype=float)
    offsets = OFFSETS_UM[:n_pts]
    section = Section(KEY, TITLE)

    rigs: list[Rig] = []
    try:
        operators = []
        for k, cfg in enumerate(_operator_configs(ctx, n_cal)):
            rig = ctx.rig(cfg)
            rigs.append(rig)
            operators.append((rig, ctx.calibrate(rig, cfg)))
            ctx.progress("gauge R&R: calibrations", k + 1, n_cal)

        # Tables 2, 3 and Fig. 13: points along X.
        xyz = measure_crossed(operators, axis_points(centre, 0, offsets), repeats, ctx.config,
                              lambda d, t: ctx.progress("gauge R&R: X study", d, t))
        y = xyz[..., 0]
        labels = tuple(f"{o:g}" for o in offsets)
        cal_labels = tuple(str(k + 1) for k in range(n_cal))
        res = grr.gauge_rr(y)
        xbar, rchart = grr.control_charts(y, labels, cal_labels)

        # Table 4: five (quick: three) points along each axis at each spread.
        table4: dict[str, Any] = {}
        rows4 = []
        n4 = n_pts
        for s in sigmas:
            d = spacing_for_sigma(s, n4)
            offs = TABLE4_CENTRE_UM + d * (np.arange(n4) - (n4 - 1) / 2)
            entry = {"spacing_um": d, "sigma_used_um": float(np.std(offs, ddof=1)),
                     "offsets_um": offs.tolist()}
            for a, axis in enumerate(AXES):
                m = measure_crossed(operators, axis_points(centre, a, offs), repeats, ctx.config)
                r = grr.gauge_rr(m[..., a])
                entry[axis] = {"total_grr": r.components.total_grr.percent_contribution,
                               "part_to_part": r.components.part_to_part.percent_contribution,
                               "interaction_pooled": r.interaction_pooled, "ndc": r.ndc,
                               "measurements_um": m[..., a].tolist()}
                paper = PAPER_TABLE4.get(s, {}).get(axis, (None, None))
                rows4.append([f"{s:g}", _r(d), axis, _r(entry[axis]["total_grr"]),
                              _r(entry[axis]["part_to_part"]), *paper])
                ctx.progress("gauge R&R: Table 4", len(rows4), len(sigmas) * len(AXES))
            table4[f"{s:g}"] = entry
    finally:
        for rig in rigs:
            rig.close()

    comps = res.components
    section.figures = {
        "design": {"calibrations": n_cal, "points_um": [list(map(float, p)) for p in
                                                          axis_points(centre, 0, offsets)],
                   "repeats": repeats},
        "measurements_x_um": y.tolist(),
        "interaction_p": res.full_anova.row(grr.INTERACTION).p,
        "interaction_pooled": res.interaction_pooled,
        "anova_full": res.full_anova.to_dict(),
        "anova_reduced": res.reduced_anova.to_dict() if res.reduced_anova else None,
        "components": _component_figures(res),
        "zeroed": list(comps.zeroed),
        "ndc": res.ndc,
        "xbar_chart": xbar.to_dict(),
        "range_chart": rchart.to_dict(),
        "table4": table4,
    }
    section.tables.append(_anova_table(
        "Table 2: two-way ANOVA with interaction (X, µm); F of part and calibration against "
        "the interaction", res.full_anova, paper=True))
    if res.interaction_pooled:
        section.tables.append(_anova_table(
            f"ANOVA without the interaction (p = {res.full_anova.row(grr.INTERACTION).p:.3g} "
            f"> {res.alpha:g}: pooled into repeatability)", res.reduced_anova, paper=False))
    section.tables.append(_components_table(res))
    section.tables.append(Table(
        "Table 4: % contribution of variance by test-point spread and axis "
        f"({n4} points × {n_cal} calibrations × {repeats} repeats each)",
        ["σ of points (µm)", "spacing (µm)", "axis", "% total gauge R&R", "% part-to-part",
         "paper % total gauge R&R", "paper % part-to-part"], rows4))
    section.plots = {
        "components": _components_plot(res),
        "r_chart": _chart_plot(rchart, "R chart by calibration operation (Fig. 13 b)",
                               "range of X (µm)"),
        "xbar_chart": _chart_plot(xbar, "X-bar chart by calibration operation (Fig. 13 c)",
                                  "mean X (µm)"),
    }
    section.notes = [
        f"{n_cal} calibrations (each on a freshly built rig with its own noise) × {n_pts} test "
        f"points along X at {', '.join(labels)} µm from the cube centre × {repeats} repeats = "
        f"{y.size} measurements of X.",
        f"Interaction p = {res.full_anova.row(grr.INTERACTION).p:.3g}: "
        + ("pooled into repeatability (AIAG rule, as the paper does)." if res.interaction_pooled
           else "kept in the model."),
        f"Part-to-part contributes {comps.part_to_part.percent_contribution:.2f} % of the "
        f"variance (paper 99.94 %); ndc = {res.ndc}.",
        "Table 4 spreads: the spacing of equally spaced points is chosen so that the sample "
        "standard deviation of their positions equals the paper's σ; points centred "
        f"{TABLE4_CENTRE_UM:g} µm from the cube centre along the axis."
        + (" Quick mode: one spread." if ctx.quick else ""),
    ]
    return section

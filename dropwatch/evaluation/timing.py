"""§4.3 time efficiency (Table 1, Fig. 11): the cost of monitoring one droplet, step by step,
measured through the real monitoring loop."""

from __future__ import annotations

from typing import Mapping

import numpy as np
from matplotlib.figure import Figure

from dropwatch.evaluation import rig_variants
from dropwatch.evaluation.context import EvalContext
from dropwatch.evaluation.monitoring_run import monitoring
from dropwatch.storage.report_files import Section, Table

TITLE = "Time efficiency (Table 1, Fig. 11)"

# Paper Table 1 (Matlab, 640×480 over USB 2.0), ms per droplet.
PAPER_MS = {"capture": 40.4, "detection": 10.7, "location": 0.04028, "total": 51.1}
STEPS = (("capture", "capture_s"), ("detection", "detect_s"), ("location", "locate_s"),
         ("total", "total_s"))


def run(ctx: EvalContext) -> Section:
    n_cycles = ctx.n(500, 20)
    calibration = ctx.calibration()
    rig = ctx.rig()
    timings: list[dict] = []
    try:
        with monitoring(rig, calibration, ctx.config) as monitor:
            monitor.run(n_cycles, on_cycle=lambda record, stats: (
                timings.append(dict(record.timing_s)),
                ctx.progress("timing", len(timings), n_cycles)))
    finally:
        rig.close()
    per_cycle = len(ctx.config.core.monitor.delays_us)  # droplets (frames) per cycle
    ms = {step: np.array([t[key] for t in timings]) * 1e3 / per_cycle for step, key in STEPS}
    section = Section("timing", TITLE)
    f = section.figures
    f["cycles"] = len(timings)
    f["droplets_per_cycle"] = per_cycle
    # What the cycle spends besides the three steps: velocity, tolerance check, bookkeeping.
    other = ms["total"] - ms["capture"] - ms["detection"] - ms["location"]
    section.tables.append(cost_table(ms, f, f"{len(timings)} cycles",
                                     extra={"other_median_ms": float(np.median(other))}))
    section.plots["timing_breakdown"] = breakdown_plot(
        {s: f[f"{s}_median_ms"] for s in ("capture", "detection", "location")})
    section.notes.append(
        "Per droplet = per cycle divided by the droplets a cycle takes "
        f"({per_cycle} strobe delays); 'total' is the whole cycle (also velocity, tolerance "
        "check) per droplet, without recording and alarm delivery.")
    if rig_variants.is_simulated(ctx.config, ctx.registry, "camera"):
        section.notes.append("On the simulated rig 'capture' is the simulator's rendering of the "
                             "frame, not a camera's exposure and transfer (the paper's USB 2.0).")
    return section


def cost_table(ms: Mapping[str, np.ndarray], figures: dict, counted: str, *,
               labels: Mapping[str, str] | None = None,
               extra: Mapping[str, float] | None = None) -> Table:
    """Table 1 from the ms per droplet of each step (``ms``: step → one value per droplet or
    cycle): each step's median and 99th percentile into ``figures`` (``<step>_median_ms``,
    ``<step>_p99_ms``), then ``extra``, the droplets per second and the paper's figures; the
    table beside the paper's, titled with what was ``counted``, each step named by ``labels``
    where given."""
    rows = []
    for step, values in ms.items():
        median, p99 = float(np.median(values)), float(np.percentile(values, 99))
        figures[f"{step}_median_ms"] = median
        figures[f"{step}_p99_ms"] = p99
        rows.append([(labels or {}).get(step, step), median, p99, PAPER_MS[step]])
    figures.update(extra or {})
    total = figures["total_median_ms"]
    figures["droplets_per_s"] = 1e3 / total if total > 0 else None
    figures["paper_ms"] = dict(PAPER_MS)
    return Table(f"Computational cost per droplet, ms ({counted})",
                 ["step", "median ms", "p99 ms", "paper ms (Table 1)"], rows)


def breakdown_plot(measured_ms: Mapping[str, float]) -> Figure:
    """Fig. 11: the median ms per droplet of capture, detection and location (``measured_ms``,
    step → ms) stacked beside the paper's Table 1."""
    fig = Figure(figsize=(6.5, 3.6))
    ax = fig.add_subplot()
    labels = ["dropwatch (median)", "paper (Table 1)"]
    colours = {"capture": "tab:blue", "detection": "tab:orange", "location": "tab:green"}
    for i, values in enumerate([measured_ms, {k: PAPER_MS[k] for k in colours}]):
        left = 0.0
        total = sum(values.values()) or 1.0
        for step, colour in colours.items():
            ax.barh(i, values[step], left=left, color=colour, label=step if i == 0 else None)
            share = values[step] / total
            if share > 0.08:
                ax.text(left + values[step] / 2, i, f"{100 * share:.0f}%", ha="center",
                        va="center", color="white", fontsize=8)
            left += values[step]
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel("time per droplet, ms")
    ax.set_title("Breakdown of the cost per droplet (Fig. 11)")
    ax.legend(loc="lower right", fontsize=8)
    return fig

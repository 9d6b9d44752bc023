"""Beyond the paper (issue 6): the closed loop on the simulated rig. A nozzle that drifts
slowly (thermally) and whose drive voltage steps down, monitored open loop and with the loop
closed (same seed, same cycles), through the real Monitor with the simulated printer applying
the corrections; and a nozzle that clogs, which no correction fixes: how soon the alarm comes."""

from __future__ import annotations

import math
from importlib import resources

import yaml

from dropwatch.config import Config, parse_config
from dropwatch.evaluation import rig_variants
from dropwatch.evaluation.context import EvalContext, deep_merge
from dropwatch.evaluation.monitoring_run import monitoring
from dropwatch.plugin_host import Registry
from dropwatch.process import run_report
from dropwatch.process.run_report import ProcessRun
from dropwatch.simulation import Condition
from dropwatch.storage.report_files import Section, Table
from dropwatch.types import DropletStatus, EventKind

DEMO_CONFIG = "sim-closed-loop.yaml"
TITLE = "Closed loop: landing error with and without correction, and a clogged nozzle"

# The demo (configs/sim-closed-loop.yaml, shipped as dropwatch.configs) gives the process and
# correction sections of a config without its own, and the faults (:func:`demo_faults`): over
# FULL_CYCLES cycles its drift takes the open loop out of its tolerance; for another tolerance
# the drift is scaled with it, so the story is the same.
_DEMO = yaml.safe_load((resources.files("dropwatch.configs") / DEMO_CONFIG).read_text())
DEMO_PROCESS = _DEMO["process"]
DEMO_CORRECTION = _DEMO["correction"]
DEMO_TOLERANCE_UM = float(DEMO_PROCESS["landing_tolerance_um"])
# The faults the section injects, all set on the strobe.
FAULTS = (Condition.NOZZLE_DRIFT_UM_PER_1000, Condition.DRIVE_STEP_V,
          Condition.DRIVE_STEP_AT_DROPLET, Condition.CLOG_AT_DROPLET)
FULL_CYCLES, QUICK_CYCLES = 1500, 400
STEP_AT = 2 / 3  # of the run: the drift has built up, and there are cycles left to recover
CLOG_AFTER_BASELINE_CYCLES = 20
DEFAULT_SEED = 1  # open and closed loop must see the same droplets


def why_unavailable(config: Config, registry: Registry) -> str:
    """Why the section cannot run on this rig ("" when it can): the faults are injected into a
    simulated strobe, and a simulated printer applies the corrections."""
    strobe = config.plugins["strobe"].type
    if rig_variants.missing(config, registry, *FAULTS):
        able = " or ".join(f"strobe type {t}" for t in rig_variants.types_that(registry, *FAULTS))
        return (f"needs the simulated rig ({able or 'no installed strobe type can'}) to inject "
                f"a nozzle drift, a drive-voltage step and a clog; this rig's strobe is "
                f"{strobe!r}")
    if rig_variants.printer_type(registry) is None:
        return ("needs a simulated printer (an alarm type that applies corrections) to close "
                "the loop; none is installed")
    return ""


def demo_faults(registry: Registry) -> tuple[tuple[float, float, float], float]:
    """The demo's nozzle drift (x, y, z µm per 1000 droplets) and drive-voltage step (V)."""
    demo = parse_config(_DEMO, registry, DEMO_CONFIG)
    return (tuple(rig_variants.value_of(demo, registry, Condition.NOZZLE_DRIFT_UM_PER_1000)),
            float(rig_variants.value_of(demo, registry, Condition.DRIVE_STEP_V)))


def scenario(ctx: EvalContext, cycles: int, closed: bool, clog_at_droplet: int | None = None
             ) -> Config:
    """ctx's config with a process section (its own, else the demo's), the faults of a
    ``cycles``-cycle run (the drift scaled so that it builds up as much, relative to the
    tolerance, as the demo's over FULL_CYCLES), the simulated printer as the only alarm target,
    and a correction section (its own, else the demo's) when ``closed``."""
    raw, per_cycle = ctx.config.raw, len(ctx.config.core.monitor.delays_us)
    own = ctx.config.core.process
    process = dict(DEMO_PROCESS) if own is None else dict(raw["process"] or {})
    # A process that checks no tolerance is scored against the demo's.
    tolerance_um = (own.landing_tolerance_um if own is not None and own.landing_tolerance_um
                    else DEMO_TOLERANCE_UM)
    process["landing_tolerance_um"] = tolerance_um
    scale = FULL_CYCLES / cycles * tolerance_um / DEMO_TOLERANCE_UM
    step_cycle = round(STEP_AT * cycles)
    seed = raw["rig"].get("seed")
    drift_um_per_1000, drive_step_V = demo_faults(ctx.registry)
    changes = rig_variants.set_conditions(ctx.config, ctx.registry, {
        Condition.NOZZLE_DRIFT_UM_PER_1000: [d * scale for d in drift_um_per_1000],
        Condition.DRIVE_STEP_V: drive_step_V,
        # the first droplet of step_cycle: one droplet per strobe delay per cycle
        Condition.DRIVE_STEP_AT_DROPLET: per_cycle * step_cycle + 1,
        Condition.CLOG_AT_DROPLET: clog_at_droplet})
    changes["rig"] = {"seed": DEFAULT_SEED if seed is None else seed}
    # Only the simulated printer: it applies the corrections; a log target would print
    # every simulated out-of-tolerance droplet, a real one must not hear of them at all.
    changes["alarms"] = [{"type": rig_variants.printer_type(
        ctx.registry, ("strobe", ctx.config.plugins["strobe"].type))}]
    data = deep_merge(raw, changes)
    data["process"] = process
    if closed:
        data.setdefault("correction", dict(DEMO_CORRECTION))
    else:
        data.pop("correction", None)
    label = "closed loop" if closed else "open loop"
    return parse_config(data, ctx.registry, f"{ctx.config.source} ({label} scenario)")


def _monitor(ctx: EvalContext, config: Config, cycles: int, calibration, label: str,
             until_fault: bool = False) -> tuple[ProcessRun, int | None]:
    """Run ``cycles`` cycles of ``config`` on a fresh rig: the run as its record holds it, and
    the first cycle whose first droplet was missing. ``until_fault``: stop a few cycles after
    the first nozzle_fault."""
    first_missing: list[int] = []
    fault_at: list[int] = []

    def on_cycle(record, stats) -> None:
        if not first_missing and record.droplets[0].status is DropletStatus.MISSING:
            first_missing.append(record.cycle)
        if not fault_at and any(e.kind is EventKind.NOZZLE_FAULT for e in record.events):
            fault_at.append(record.cycle)
        ctx.progress(label, record.cycle + 1, cycles)

    rig = ctx.rig(config)
    try:
        with monitoring(rig, calibration, config) as monitor:
            monitor.run(cycles, on_cycle=on_cycle,
                        should_stop=lambda: until_fault and bool(fault_at)
                        and monitor.stats.cycles > fault_at[0] + 5)
            run = run_report.load_run(monitor.recorder.path, monitor.recorder.run_id)
    finally:
        rig.close()
    return run, (first_missing[0] if first_missing else None)


def run(ctx: EvalContext) -> Section:
    why = why_unavailable(ctx.config, ctx.registry)
    if why:
        return Section("closed_loop", TITLE, unavailable=why)
    section = Section("closed_loop", TITLE)
    cycles = ctx.n(FULL_CYCLES, QUICK_CYCLES)
    calibration = ctx.calibration()
    open_cfg, closed_cfg = scenario(ctx, cycles, False), scenario(ctx, cycles, True)
    process = closed_cfg.core.process
    open_run, _ = _monitor(ctx, open_cfg, cycles, calibration, "open loop")
    closed_run, _ = _monitor(ctx, closed_cfg, cycles, calibration, "closed loop")
    per_cycle = len(closed_cfg.core.monitor.delays_us)
    clog_cycle = process.subgroup_cycles * process.baseline_subgroups + CLOG_AFTER_BASELINE_CYCLES
    clog_cfg = scenario(ctx, cycles, True, clog_at_droplet=per_cycle * clog_cycle + 1)
    clog_run, first_missing = _monitor(ctx, clog_cfg, clog_cycle + 10 * process.clog_cycles,
                                       calibration, "clogged nozzle", until_fault=True)

    f = section.figures

    def fault(condition: Condition):
        return rig_variants.value_of(closed_cfg, ctx.registry, condition)

    step_cycle = (fault(Condition.DRIVE_STEP_AT_DROPLET) - 1) // per_cycle
    tol = process.landing_tolerance_um
    f["scenario"] = {"cycles": cycles, "seed": closed_cfg.core.rig.seed,
                     "drift_um_per_1000": list(fault(Condition.NOZZLE_DRIFT_UM_PER_1000)),
                     "drive_step_V": fault(Condition.DRIVE_STEP_V), "drive_step_cycle": step_cycle,
                     "landing_tolerance_um": tol, "subgroup_cycles": process.subgroup_cycles,
                     "baseline_cycles": process.subgroup_cycles * process.baseline_subgroups,
                     "correction": closed_cfg.policy.type}
    f.update(_comparison(run_report.figures(open_run, tol),
                         run_report.figures(closed_run, tol)))
    f["clog"] = _clog_latency(clog_run, first_missing, process.clog_cycles)
    transient = _out_cycles(closed_run, tol, step_cycle, step_cycle + 10 * process.subgroup_cycles)
    f["closed_loop_out_after_step_cycles"] = len(transient)

    rows = [[label, r["error_rms_um"], r["error_p95_um"], r["error_max_um"],
             r["within_tolerance_fraction"], r["out_of_tolerance_cycles"],
             r["longest_out_run_cycles"], r["corrections"]]
            for label, r in (("open loop", f["open_loop"]), ("closed loop", f["closed_loop"]))]
    section.tables.append(Table(f"Landing error over {cycles} cycles (tolerance {tol:g} µm)",
                                ["run", "RMS µm", "p95 µm", "max µm", "within", "cycles out",
                                 "longest run out", "corrections"], rows))
    section.notes += _notes(f, transient, process)
    section.plots = {"landing_error": run_report.plot_landing_error(
        [("open loop", open_run), ("closed loop", closed_run)], tol),
        "offsets": run_report.plot_offsets([("closed loop", closed_run)])}
    for fig in section.plots.values():
        for ax in fig.axes:
            ax.axvline(step_cycle, color="grey", ls="-.", lw=1)
    return section


def _comparison(fo: dict, fc: dict) -> dict:
    """Open against closed loop: the reduction, and whether the drift alarmed in time."""
    first_out, first_alarm = fo["first_out_of_tolerance_cycle"], fo["first_landing_drift_cycle"]
    return {"open_loop": fo, "closed_loop": fc,
            "rms_reduction": _ratio(fo["error_rms_um"], fc["error_rms_um"]),
            "out_of_tolerance_cycles_open": fo["out_of_tolerance_cycles"],
            "out_of_tolerance_cycles_closed": fc["out_of_tolerance_cycles"],
            # None when the closed loop had none out: the pair above says it
            "out_of_tolerance_reduction": _ratio(fo["out_of_tolerance_cycles"],
                                                 fc["out_of_tolerance_cycles"]),
            "corrections_sent": fc["corrections"],
            "open_loop_first_drift_alarm_cycle": first_alarm,
            "open_loop_first_out_of_tolerance_cycle": first_out,
            "drift_alarm_before_out_of_tolerance": first_alarm is not None and (
                first_out is None or first_alarm < first_out)}


def _clog_latency(run: ProcessRun, first_missing: int | None, bound_cycles: int) -> dict:
    """Cycles from the clog to its nozzle_fault, counted inclusively: the alarm comes with the
    clog_cycles-th droplet missing in a row."""
    faults = [c for c in run.event_cycles("nozzle_fault", fault="clogged")
              if first_missing is not None and c >= first_missing]
    latency = faults[0] - first_missing + 1 if faults else None
    return {"clog_cycle": first_missing, "nozzle_fault_cycle": faults[0] if faults else None,
            "latency_cycles": latency, "bound_cycles": bound_cycles,
            "within_bound": latency is not None and latency <= bound_cycles}


def _ratio(a, b) -> float | None:
    return None if a is None or not b else a / b


def _out_cycles(run: ProcessRun, tol: float, start: int, end: int) -> list[int]:
    """The :func:`process_report.scored` cycles in [start, end) whose landing error is beyond
    ``tol``."""
    mask = run_report.scored(run) & (run.cycle >= start) & (run.cycle < end)
    return [int(c) for c, e in zip(run.cycle[mask], run.error_um[mask]) if math.hypot(*e) > tol]


def _notes(f: dict, transient: list[int], process) -> list[str]:
    s, c = f["scenario"], f["clog"]
    notes = [
        f"Scenario: the nozzle drifts {s['drift_um_per_1000'][0]:g}, "
        f"{s['drift_um_per_1000'][1]:g} µm per 1000 droplets (x, y) and its drive voltage "
        f"steps by {s['drive_step_V']:+g} V at cycle {s['drive_step_cycle']} (grey dash-dot "
        f"line); seed {s['seed']}, the same droplets open and closed loop. The first "
        f"{s['baseline_cycles']} cycles are the baseline: they set the charts' limits (and the "
        "target, where the config leaves it open, so they are not scored then).",
        f"RMS landing error {f['open_loop']['error_rms_um']:.2f} µm open loop, "
        f"{f['closed_loop']['error_rms_um']:.2f} µm closed loop (reduction "
        f"{f['rms_reduction']:.2f}×); cycles out of tolerance {f['out_of_tolerance_cycles_open']} "
        f"open, {f['out_of_tolerance_cycles_closed']} closed, with {f['corrections_sent']} "
        f"corrections sent."]
    if f["drift_alarm_before_out_of_tolerance"]:
        notes.append(f"Open loop, the landing chart flagged the drift at cycle "
                     f"{f['open_loop_first_drift_alarm_cycle']}, before the first droplet out "
                     f"of tolerance (cycle {f['open_loop_first_out_of_tolerance_cycle']}).")
    else:
        notes.append(f"Open loop, the drift alarm (cycle {f['open_loop_first_drift_alarm_cycle']}) "
                     f"did NOT come before the first droplet out of tolerance (cycle "
                     f"{f['open_loop_first_out_of_tolerance_cycle']}).")
    notes.append(
        "What the closed loop cannot prevent: a sudden change lands droplets off target until a "
        f"subgroup ({process.subgroup_cycles} cycles, plus {process.settle_cycles} settling "
        f"after each correction) has measured it and the correction has reached the printer; "
        f"after the drive step, {len(transient)} closed-loop cycles were out of tolerance"
        f"{f' (cycles {transient[0]}–{transient[-1]})' if transient else ''}. Nor can it fix a "
        "nozzle that jets nothing: it alarms instead.")
    if not any(process.scan_velocity_mm_s):
        notes.append("This process has no scan velocity (process.scan_velocity_mm_s), so the "
                     "drive step changes the droplet's speed but hardly its landing point; a "
                     "scanning head (configs/sim-closed-loop.yaml: 200 mm/s) shows the step's "
                     "landing transient.")
    if c["latency_cycles"] is None:
        notes.append("Clogged nozzle: NO nozzle_fault was raised.")
    else:
        notes.append(f"Clogged nozzle (from cycle {c['clog_cycle']}): nozzle_fault at cycle "
                     f"{c['nozzle_fault_cycle']}, {c['latency_cycles']} cycles with no droplet "
                     f"(bound: clog_cycles = {c['bound_cycles']}).")
    return notes

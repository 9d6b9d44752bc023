"""`dropwatch sweep`: the drop-formation filmstrip and the jetting window of the configured rig
(default: the embedded simulated one), as ``sweep.html``, ``sweep.csv`` and ``filmstrip.png``
in ``--out`` (the work itself is :mod:`dropwatch.monitor.sweep`)."""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import math
import sys
import time

import numpy as np
from rich.console import Console

from dropwatch.cli.common import EXIT_RUNTIME, NumberArg
from dropwatch.cli.console import progress_bar
from dropwatch.config import ConfigError, ProcessSection, load_config
from dropwatch.cli.rig_calibration import rig_calibration
from dropwatch.monitor.calibration_procedure import visit
from dropwatch.monitor.rig import build_rig
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.reasons import error_text
from dropwatch.storage.paths import check_folder_output

MAX_STEPS = 400  # per sweep: a step too small for the range is a typo, not an hour-long run
DEFAULT_DELAY_STEPS = 16
DEFAULT_DRIVE_SPAN_V, DEFAULT_DRIVE_STEP_V = 2.0, 1.0  # ± about the drive in force
DRIVE = "drive_voltage_V"


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "sweep", help="step the strobe delay and the drive voltage: filmstrip, jetting window",
        description="On the rig a config names (default: the embedded simulated one), step the "
                    "strobe delay from the jetting pulse to the landing (the drop-formation "
                    "filmstrip; break-off, ligament, satellites, speed and volume per delay) "
                    "and the drive voltage (speed, volume and satellites: the jetting window). "
                    "Writes sweep.html, sweep.csv and filmstrip.png into --out.")
    p.add_argument("config", nargs="?", help="rig config YAML (default: the embedded sim.yaml)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write the sweep into")
    p.add_argument("--calibration", help="calibration file to use instead of calibrating first")
    delay_help = {"from": "first strobe delay, µs (default 0: the jetting pulse)",
                  "to": "last strobe delay, µs (default: the landing, from the process "
                        "section's standoff_um and the speed at the monitor delays)",
                  "step": f"between delays, µs (default: the range in {DEFAULT_DELAY_STEPS} "
                          "steps)"}
    for name, text in delay_help.items():
        p.add_argument(f"--delay-{name}-us", action=NumberArg, kind=float, metavar="US",
                       **({"gt": 0} if name == "step" else {"ge": 0}), default=None, help=text)
    drive_help = {"from": f"first drive voltage, V (default: the drive in force − "
                          f"{DEFAULT_DRIVE_SPAN_V:g} V)",
                  "to": f"last drive voltage, V (default: the drive + {DEFAULT_DRIVE_SPAN_V:g} "
                        "V)",
                  "step": f"between drive voltages, V (default {DEFAULT_DRIVE_STEP_V:g} V)"}
    for name, text in drive_help.items():
        p.add_argument(f"--drive-{name}-V", action=NumberArg, kind=float, metavar="V",
                       **({"gt": 0} if name == "step" else {}), default=None, help=text)
    p.add_argument("--no-drive", action="store_true", help="step the delay only")
    p.add_argument("--frames-per-step", action=NumberArg, kind=int, ge=1, default=3, metavar="N",
                   help="frames per delay step, cycles per drive step (default 3)")
    p.set_defaults(func=sweep_command)


def steps(start: float, stop: float, step: float, what: str, unit: str) -> tuple[float, ...]:
    """start, start+step, … up to stop (included within a millionth of a step); ``what`` and
    ``unit`` name the options (``--delay-from-us``) in an error."""
    name = f"--{what}-{{}}-{unit}".format
    if stop < start:
        raise ConfigError(f"{name('to')} ({stop:g}) is below {name('from')} ({start:g})")
    n = int(math.floor((stop - start) / step + 1e-6)) + 1
    if n > MAX_STEPS:
        raise ConfigError(f"{name('step')} {step:g} makes {n} steps from {start:g} to "
                          f"{stop:g}; at most {MAX_STEPS}")
    return tuple(float(start + i * step) for i in range(n))


def _delays(args, landing_us: float) -> tuple[float, ...]:
    start = 0.0 if args.delay_from_us is None else args.delay_from_us
    stop = landing_us if args.delay_to_us is None else args.delay_to_us
    step = args.delay_step_us or max((stop - start) / DEFAULT_DELAY_STEPS, 1e-3)
    return steps(start, stop, step, "delay", "us")


def _drives(args, now_V: float | None) -> tuple[float, ...]:
    asked = [v for v in (args.drive_from_V, args.drive_to_V, args.drive_step_V)
             if v is not None]
    if args.no_drive:
        if asked:
            raise ConfigError("--no-drive: given with --drive-from-V/--drive-to-V/"
                              "--drive-step-V; choose one")
        return ()
    if now_V is None:
        if asked:
            raise ConfigError(f"--drive-*-V: no plugin exposes {DRIVE} for the rig's strobe; "
                              "it cannot be stepped")
        return ()
    start = now_V - DEFAULT_DRIVE_SPAN_V if args.drive_from_V is None else args.drive_from_V
    stop = now_V + DEFAULT_DRIVE_SPAN_V if args.drive_to_V is None else args.drive_to_V
    return steps(start, stop, args.drive_step_V or DEFAULT_DRIVE_STEP_V, "drive", "V")


def _check_delays(rig, delays, pulse_width_us: float) -> None:
    for d in delays:  # the strobe refuses what it cannot produce: a one-line error now
        try:
            rig.strobe.set_timing(d, pulse_width_us)
        except ValueError as exc:
            raise ConfigError(f"--delay-*-us: the strobe refuses a delay of {d:g} µs: "
                              f"{error_text(exc, typed=False)}") from None


def sweep_command(args: argparse.Namespace) -> int:
    from dropwatch.monitor.sweep import SweepError, SweepPlan, Sweeper, sweep_settings
    from dropwatch.monitor.sweep_filmstrip import filmstrip, png_bytes
    from dropwatch.monitor.sweep_report import SWEEP_FILES, write_sweep

    console = Console(stderr=True)
    t0 = time.monotonic()
    pm = make_plugin_manager()
    registry = build_registry(pm)
    config = load_config(args.config, registry)
    section = config.core
    check_folder_output(args.out, "--out", SWEEP_FILES)
    standoff_um = (section.process or ProcessSection()).standoff_um
    rig = build_rig(config, registry)
    try:
        cal = rig_calibration(rig, config, console, args.calibration)
        visit(rig, section.monitor.stage_um or section.calibration.centre_um,
              section.calibration.approach_um, section.calibration.settle_timeout_s)
        settings = sweep_settings(pm, {"stage": rig.stage, "strobe": rig.strobe,
                                       "camera": rig.camera})
        setting = settings.get(DRIVE)
        m = section.monitor
        plan = SweepPlan((), (), args.frames_per_step, m.pulse_width_us,
                         (m.delays_us[0], m.delays_us[1]), m.trigger, m.grab_timeout_s,
                         standoff_um)
        drives = _drives(args, setting.get() if setting else None)
        sweeper = Sweeper(rig, cal, plan)
        try:
            ref = sweeper.reference()
        except SweepError as exc:
            print(f"dropwatch: error: {config.source}: {exc}", file=sys.stderr)
            return EXIT_RUNTIME
        delays = _delays(args, ref.landing_us)
        _check_delays(rig, delays, m.pulse_width_us)
        sweeper.plan = dataclasses.replace(plan, delays_us=delays, drive_V=drives)
        with progress_bar(console, "sweeping") as advance:
            sweeper.progress = advance
            result = sweeper.run(ref, setting)
    finally:
        rig.close()
    strip = None
    if result.strips:
        landing = ref.position_at(ref.landing_us)
        strip = png_bytes(filmstrip([(d, f.image) for d, f in result.strips], rig.views, cal,
                                    ref.tip_um, landing))
    created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    path = write_sweep(result, strip, args.out, {"rig": section.rig.name,
                                                 "config": config.source, "created": created,
                                                 "standoff_um": standoff_um})
    if not drives and not args.no_drive:
        console.print(f"sweep: no plugin exposes {DRIVE} for the rig's strobe; the drive "
                      "voltage was not stepped", highlight=False, soft_wrap=True)
    b = result.break_off
    said = (f"break-off {b.break_off_us:.4g} ± {b.uncertainty_us:.3g} µs" if b is not None
            and math.isfinite(b.break_off_us) else (b.why if b is not None else "no delay steps"))
    speed = float(np.linalg.norm(ref.velocity_m_s))
    console.print(f"sweep: {len(delays)} delay steps, {len(drives)} drive steps, "
                  f"{args.frames_per_step} frames each; speed {speed:.4g} m/s, landing "
                  f"{ref.landing_us:.4g} µs; {said}; {time.monotonic() - t0:.1f} s; wrote "
                  f"{path}", highlight=False, soft_wrap=True)
    return 0

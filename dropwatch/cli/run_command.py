"""`dropwatch run` (calibrate if needed, then monitor) and `dropwatch plugins`."""

from __future__ import annotations

import argparse
import contextlib
import enum
import signal
import sys
import threading
from pathlib import Path

from rich.console import Console

from dropwatch.cli.common import EXIT_RUNTIME
from dropwatch.cli.console import StatusLine, print_summary, progress_bar
from dropwatch.config import ROLE_SECTIONS, ConfigError, load_config
from dropwatch.geometry import calibration as cal_mod
from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from dropwatch.monitor.calibration_procedure import calibrate_rig, visit
from dropwatch.monitor.loop import Monitor
from dropwatch.monitor.rig import build_rig
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.process.nozzle_process import for_config as process_for_config
from dropwatch.storage.recorder import Recorder


def add_parsers(sub) -> None:
    p = sub.add_parser("run", help="calibrate (unless given a calibration) and monitor droplets",
                       description="Monitor droplets on the rig a config names; with no CONFIG, "
                                   "the embedded simulated rig.")
    p.add_argument("config", nargs="?", help="rig config YAML (default: the embedded sim.yaml)")
    p.add_argument("--cycles", type=int, default=None,
                   help="cycles to run (default: until Ctrl-C); each cycle is one droplet per "
                        "strobe delay")
    p.add_argument("--calibration", help="calibration file to use instead of calibrating first")
    p.add_argument("--save-calibration", metavar="PATH",
                   help="where to save the calibration made at start (default: beside the record)")
    p.add_argument("--record", metavar="PATH", help="SQLite record (default: the config's "
                                                    "record.path)")
    p.add_argument("--report", metavar="DIR",
                   help="when the run ends (Ctrl-C too), write its process report (landing "
                        "error, corrections, nozzle health) into DIR; needs a process section")
    p.set_defaults(func=run_command)

    p = sub.add_parser("plugins", help="list the installed plugin types and their settings")
    p.add_argument("--settings", action="store_true", help="show every setting with its default")
    p.set_defaults(func=plugins_command)


def run_command(args: argparse.Namespace) -> int:
    console = Console(stderr=True)
    registry = build_registry(make_plugin_manager())
    config = load_config(args.config, registry)
    record_path = Path(args.record or config.core.record.path)
    if args.cycles is not None and args.cycles < 0:
        raise SystemExit("dropwatch: error: --cycles must be >= 0")
    if args.report and config.core.process is None:  # before calibrating, not after the run
        raise ConfigError(f"--report needs a process section in {config.source}")
    rig = build_rig(config, registry)
    try:
        if args.calibration:
            calibration = cal_mod.load_calibration(args.calibration)
            cal_mod.check_rig(calibration, config.core.rig.name, config.rig_fingerprint(),
                              args.calibration)
            cal_path = args.calibration
        else:
            with progress_bar(console, "calibrating") as advance:
                calibration = calibrate_rig(rig, config, progress=advance)
            cal_path = args.save_calibration or str(record_path.with_suffix(".calibration.yaml"))
            cal_mod.save_calibration(calibration, cal_path)
            console.print(f"calibrated: {calibration.summary()}; saved to {cal_path}")
        section = config.core
        # Parked the way calibration approached its points, so backlash is taken up alike.
        visit(rig, section.monitor.stage_um or section.calibration.centre_um,
              section.calibration.approach_um, section.calibration.settle_timeout_s)
        recorder = Recorder(record_path, config_source=config.source,
                            rig_name=config.core.rig.name, calibration=str(cal_path))
        d = config.core.delivery
        dispatcher = Dispatcher(rig.alarms, d.outbox_path,
                                DeliveryPolicy(**d.model_dump(exclude={"outbox_path"})))
        monitor = Monitor(rig, calibration, config.core.monitor, recorder, dispatcher,
                          process=process_for_config(config.core, rig.policy))
        status = StatusLine(console)
        try:
            with status, stop_on_first_interrupt() as stop:
                stats = monitor.run(args.cycles, on_cycle=status.update, should_stop=stop)
        except KeyboardInterrupt:  # the second Ctrl-C: stop now, mid-cycle
            stats = monitor.stats
        finally:
            dispatcher.close()  # drains the queues for up to drain_timeout_s
            monitor.flush()
            recorder.close()
        print_summary(console, stats, record_path, dispatcher, monitor.process)
        if args.report:
            write_process_report(console, config, record_path, recorder.run_id, args.report)
    finally:
        rig.close()
    if stats.every_frame_failed:  # partial failures are counted in the summary; none is a run
        print(f"dropwatch: error: {config.source}: no usable frame in {stats.cycles} cycles "
              f"({stats.no_frame} of {stats.droplets} frames failed; last: "
              f"{stats.last_fault or 'no frame'}); {record_path} holds them", file=sys.stderr)
        return EXIT_RUNTIME
    return 0


def write_process_report(console: Console, config, record_path: Path, run_id: int,
                         out_dir: str) -> Path:
    """The process report of run ``run_id`` of the record, written into ``out_dir``."""
    # Imported here: matplotlib is only needed when a report is asked for.
    from dropwatch.process import run_report
    from dropwatch.storage.report_files import write_report

    try:
        run = run_report.load_run(record_path, run_id)
    except run_report.ProcessReportError as exc:
        raise SystemExit(f"dropwatch: error: --report: {exc}") from None
    process = config.core.process
    section = run_report.report_section(run, process.landing_tolerance_um)
    path = write_report([section], out_dir, {"config": config.source,
                                             "rig": config.core.rig.name,
                                             "record": str(record_path), "run_id": run_id})
    console.print(f"process report: {path}")
    return path


@contextlib.contextmanager
def stop_on_first_interrupt():
    """The first Ctrl-C lets the cycle in progress finish and be recorded; a second one
    interrupts at once."""
    requested = threading.Event()

    def handler(signum, frame):
        if requested.is_set():
            raise KeyboardInterrupt
        requested.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield requested.is_set
    finally:
        signal.signal(signal.SIGINT, previous)


def _plain(value):
    """A default as a YAML user writes it: enums by value, containers element by element."""
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v) for v in value)
    if isinstance(value, dict):
        return {_plain(k): _plain(v) for k, v in value.items()}
    return value


def plugins_command(args: argparse.Namespace) -> int:
    registry = build_registry(make_plugin_manager())
    out = sys.stdout
    for role in (*ROLE_SECTIONS, "alarm", "policy"):
        for entry in registry.entries(role):
            reg = entry.registration
            out.write(f"{role}.type: {reg.name:<10} {reg.summary}  [plugin {entry.plugin_name}]\n")
            if args.settings:
                for name, field in reg.settings.model_fields.items():
                    default = "(required)" if field.is_required() else \
                        repr(_plain(field.get_default(call_default_factory=True)))
                    out.write(f"    {name} = {default}  # {field.description or ''}\n")
    return 0

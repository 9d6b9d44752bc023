"""`dropwatch evaluate`: run the report's sections on a rig, or on a recorded dataset's frames,
and write the report."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rich.console import Console

from dropwatch.cli.common import EXIT_RUNTIME
from dropwatch.cli.console import progress_bar
from dropwatch.config import Config, ConfigError, load_config
from dropwatch.evaluation import EvalContext
from dropwatch.evaluation import parallel_sections as eval_parallel
from dropwatch.evaluation.sections import run_section, section_keys
from dropwatch.geometry.calibration import load_calibration, save_calibration
from dropwatch.offline import measure_dataset
from dropwatch.offline.worker_pool import WorkerCrashed, add_jobs_arg, parse_jobs
from dropwatch.plugin_host import Registry, build_registry, make_plugin_manager
from dropwatch.storage.datasets import load_dataset
from dropwatch.storage.report_files import check_report_folder, write_report

# Written beside the report when the calibration was made from the dataset, so the same
# frames can be measured with it (`dropwatch measure --calibration`).
CALIBRATION_FILE = "calibration.yaml"


def add_parsers(sub) -> None:
    p = sub.add_parser("evaluate",
                       help="measure the rig as the paper's §4 does and write a report",
                       description="Run the evaluation's sections on the rig a config names "
                                   "(default: the embedded simulated rig), or with --dataset on "
                                   "a recorded dataset's frames, and write DIR/report.html, "
                                   "DIR/report.json and the plots as PNG.")
    p.add_argument("config", nargs="?", help="rig config YAML (default: the embedded sim.yaml)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the report")
    p.add_argument("--quick", action="store_true",
                   help="fewer points and repeats (a preview, and what the tests run)")
    p.add_argument("--sections", metavar="KEY,...",
                   help=f"only these sections (default: all: {', '.join(section_keys())})")
    p.add_argument("--dataset", metavar="DIR",
                   help="evaluate this recorded dataset's frames instead of driving the rig: "
                        "rows of kind cube calibrate, grid test accuracy, monitor give "
                        "repeatability and timing")
    p.add_argument("--calibration", metavar="CAL",
                   help="with --dataset: use this calibration instead of calibrating from the "
                        "cube rows")
    p.add_argument("--detector", metavar="TYPE",
                   help="with --dataset: detector type to use instead of the config's (with its "
                        "default settings)")
    add_jobs_arg(p, "the sections (simulated or recorded rigs only: a rig with devices is "
                    "measured one section at a time)")
    p.set_defaults(func=evaluate_command)


def _keys(text: str | None) -> list[str]:
    keys = section_keys()
    if not text:
        return keys
    wanted = [k.strip() for k in text.split(",") if k.strip()]
    unknown = [k for k in wanted if k not in keys]
    if unknown:
        raise ConfigError(f"--sections: {unknown[0]!r} is not a section; valid choices: "
                          f"{', '.join(keys)}")
    return wanted


def _run_sections(console: Console, ctx: EvalContext, keys: list[str], jobs: int) -> list:
    def done(section, seconds: float) -> None:
        if section.unavailable:
            console.print(f"{section.title}: not measured: {section.unavailable}")
        else:
            console.print(f"{section.title}: {seconds:.1f} s")

    why = eval_parallel.why_serial(ctx, jobs, keys)
    if not why:
        return eval_parallel.run_sections(ctx, keys, jobs, done)
    if jobs > 1 and why != eval_parallel.NOTHING_TO_SHARE:
        console.print(f"--jobs {jobs}: one section at a time: {why}")
    sections = []
    for key in keys:
        t0 = time.perf_counter()
        section = run_section(key, ctx)
        done(section, time.perf_counter() - t0)
        sections.append(section)
    return sections


def evaluate_command(args: argparse.Namespace) -> int:
    try:
        return _evaluate(args)
    except WorkerCrashed as exc:  # one line, as the CLI's other errors; no report is written
        print(f"dropwatch: error: {exc}", file=sys.stderr)
        return EXIT_RUNTIME


def _evaluate(args: argparse.Namespace) -> int:
    console = Console(stderr=True)
    jobs = parse_jobs(args.jobs)
    registry = build_registry(make_plugin_manager())
    config = load_config(args.config, registry)
    keys = _keys(args.sections)
    # Before evaluating: the report, and the calibration made from a dataset, go into --out.
    saved = (CALIBRATION_FILE,) if args.dataset is not None and not args.calibration else ()
    check_report_folder(args.out, "--out", saved)
    if args.dataset is not None:
        return _evaluate_dataset(args, console, registry, config, keys, jobs)
    if args.calibration or args.detector:
        raise ConfigError("--calibration and --detector apply to evaluating a --dataset; the "
                          "live evaluation calibrates the rig itself with the config's detector")
    with progress_bar(console, "evaluating") as advance:
        ctx = EvalContext(config, registry, quick=args.quick,
                          progress=lambda label, done, total: advance(done, total))
        sections = _run_sections(console, ctx, keys, jobs)
    path = write_report(sections, args.out, {"config": config.source, "rig": config.core.rig.name,
                                             "quick": args.quick})
    console.print(f"report: {path}")
    return 0


def _evaluate_dataset(args: argparse.Namespace, console: Console, registry: Registry,
                      config: Config, keys: list[str], jobs: int) -> int:
    # Imported here: only this path needs it, and it imports every section module.
    from dropwatch.evaluation import dataset as dataset_eval

    dataset = load_dataset(args.dataset)
    dataset.require_stereo("evaluate")
    detector = measure_dataset.detector_choice(config, registry, args.detector)
    calibration = None
    if args.calibration:
        calibration = load_calibration(args.calibration)
        measure_dataset.check_calibration_for(calibration, dataset, args.calibration)
    plan = dataset_eval.plan_rows(dataset, have_calibration=calibration is not None)
    source = dataset_eval.DatasetSource(dataset, detector, plan,
                                        dataset_eval.read_truth(dataset.folder))
    source.check(have_calibration=calibration is not None)  # before any frame is read
    with progress_bar(console, "evaluating") as advance:
        ctx = EvalContext(config, registry, quick=args.quick,
                          progress=lambda label, done, total: advance(done, total),
                          _calibration=calibration, dataset=source)
        cal = ctx.calibration()  # first: a dataset that cannot calibrate fails before the rest
        sections = _run_sections(console, ctx, keys, jobs)
    out = Path(args.out)
    meta = {"config": config.source, "rig": cal.rig_name or f"dataset:{dataset.name}",
            "quick": args.quick, "dataset": str(dataset.folder.resolve()),
            "detector": detector.type, "calibration": args.calibration or CALIBRATION_FILE,
            "dataset_rows": dataset_eval.rows_summary(dataset, plan),
            "unreadable_frames": source.all_unreadable()}
    path = write_report(sections, out, meta)
    if calibration is None:
        save_calibration(cal, out / CALIBRATION_FILE)
        console.print(f"calibration from the dataset: {cal.summary()}; saved to "
                      f"{out / CALIBRATION_FILE}")
    bad = source.all_unreadable()
    if bad:
        console.print(f"{len(bad)} frame(s) could not be read and were skipped: "
                      + "; ".join(bad))
    console.print(f"report: {path}")
    return 0

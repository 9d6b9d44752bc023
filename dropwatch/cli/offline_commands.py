"""Offline commands: ``simulate`` records a dataset, ``calibrate`` (from a dataset or a live rig),
``detect`` and ``measure`` work on a recorded dataset through the replay plugins."""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np
from rich.console import Console

from dropwatch.cli.common import EXIT_INPUT, EXIT_RUNTIME, NumberArg
from dropwatch.cli.console import progress_bar
from dropwatch.config import Config, ConfigError, load_config, load_yaml, parse_config
from dropwatch.geometry.calibration import load_calibration, save_calibration
from dropwatch.monitor.calibration_procedure import calibrate_rig
from dropwatch.monitor.rig import build_rig
from dropwatch.offline import measure_dataset, measure_dataset_pooled
from dropwatch.offline.record_dataset import plan, publish, record, recording_folder
from dropwatch.offline.worker_pool import WorkerCrashed, add_jobs_arg, parse_jobs
from dropwatch.plugin_host import Registry, build_registry, make_plugin_manager
from dropwatch.storage.datasets import MANIFEST, DatasetError, load_dataset
from dropwatch.storage.paths import check_file_output, check_folder_output
from dropwatch.storage.partial_files import partial_path


def _config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", dest="config_opt", metavar="CONFIG",
                   help="rig config YAML whose detector (and calibration and monitor settings) "
                        "to use (default: the embedded sim.yaml)")


def _detector_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--detector", metavar="TYPE", help="detector type to use instead of the "
                   "config's (with its default settings)")


def add_parsers(sub) -> None:
    p = sub.add_parser("simulate", help="record a dataset from the simulated rig",
                       description="Drive the rig a config names (default: the embedded "
                                   "simulated one) and write a recorded dataset, with truth.csv.")
    p.add_argument("config", nargs="?", help="rig config YAML (default: the embedded sim.yaml)")
    p.add_argument("--out", required=True, metavar="DIR", help="dataset folder to write")
    p.add_argument("--calibration-cube", action="store_true",
                   help="record the 27-point calibration cube, frames_per_point frames each "
                        "(the default when nothing else is asked for)")
    p.add_argument("--grid", action=NumberArg, kind=int, ge=0, default=0, metavar="N",
                   help="record an N×N×N grid of stage positions")
    p.add_argument("--span-um", action=NumberArg, kind=float, gt=0, default=None,
                   help="edge of the grid's cube, µm (default: the calibration cube_um)")
    p.add_argument("--grid-frames", action=NumberArg, kind=int, ge=1, default=1, metavar="N",
                   help="frames per grid position (default 1)")
    p.add_argument("--frames", action=NumberArg, kind=int, ge=0, default=0, metavar="N",
                   help="frames per delay at the monitoring position")
    p.add_argument("--delays", metavar="US,US,...", help="strobe delays of the monitoring "
                   "frames, µs (default: the config's monitor.delays_us)")
    p.add_argument("--seed", action=NumberArg, kind=int, ge=0,
                   help="random seed (default: the config's rig.seed)")
    p.add_argument("--format", choices=("png", "tiff"), default="png", help="frame file format")
    p.add_argument("--force", action="store_true", help="replace DIR if it exists")
    p.set_defaults(func=simulate_command)

    p = sub.add_parser("calibrate", help="calibrate from a dataset, or the rig a config names",
                       description="With --dataset: fit P and Q from a recorded dataset's stage "
                                   "positions. Without: run the stage calibration on the rig "
                                   "CONFIG names (default: the embedded simulated one).")
    p.add_argument("config", nargs="?", help="rig config YAML (default: the embedded sim.yaml)")
    p.add_argument("--dataset", metavar="DIR", help="calibrate from this recorded dataset")
    p.add_argument("--out", required=True, metavar="CAL", help="calibration file to write")
    _config_arg(p)
    _detector_arg(p)
    p.add_argument("--delay-us", action=NumberArg, kind=float, ge=0,
                   help="with --dataset: use the frames at this delay (default: the commonest "
                        "delay of the positioned frames)")
    p.set_defaults(func=calibrate_command)

    p = sub.add_parser("detect", help="run the detector on every frame of a dataset",
                       description="Write one row per frame and view with everything the "
                                   "detector reports. A dataset with a single view is allowed.")
    p.add_argument("--dataset", required=True, metavar="DIR")
    p.add_argument("--out", required=True, metavar="DETECTIONS.csv")
    _config_arg(p)
    _detector_arg(p)
    add_jobs_arg(p, "the frames")
    p.set_defaults(func=detect_command)

    p = sub.add_parser("measure", help="locate the droplet in every frame of a dataset",
                       description="Write one row per frame: the triangulated position, the "
                                   "per-view centroids, and a status saying why when there is "
                                   "no position.")
    p.add_argument("--dataset", required=True, metavar="DIR")
    p.add_argument("--calibration", required=True, metavar="CAL")
    p.add_argument("--out", required=True, metavar="RESULT.csv")
    _config_arg(p)
    _detector_arg(p)
    add_jobs_arg(p, "the frames")
    p.set_defaults(func=measure_command)


def _registry() -> Registry:
    return build_registry(make_plugin_manager())


def _console() -> Console:
    return Console(stderr=True)


def _print(text: str) -> None:
    print(text, flush=True)


# --- simulate ------------------------------------------------------------------------------


def _delays(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        delays = tuple(float(d) for d in text.split(",") if d.strip())
    except ValueError:
        raise ConfigError(f"--delays: {text!r} is not a comma-separated list of numbers") from None
    if not delays or not all(math.isfinite(d) and d >= 0 for d in delays):
        raise ConfigError(f"--delays: {text!r} must list delays >= 0 µs")
    return delays


def simulate_command(args: argparse.Namespace) -> int:
    if args.grid == 1:  # the others are checked as parsed (NumberArg)
        raise ConfigError("--grid: 1 is invalid: must be >= 0 and not 1 (a grid needs two "
                          "positions an axis)")
    delays = _delays(args.delays)
    if delays and not args.frames:
        raise ConfigError("--delays: the delays are those of the monitoring frames; give "
                          "--frames N too")
    registry = _registry()
    data, source = load_yaml(args.config)
    if args.seed is not None:
        data = {**data, "rig": {**(data.get("rig") or {}), "seed": args.seed}}
    config = parse_config(data, registry, source)
    cube = args.calibration_cube or not (args.grid or args.frames)
    shots = plan(config, cube=cube, grid=args.grid, span_um=args.span_um, frames=args.frames,
                 delays_us=delays, grid_frames=args.grid_frames)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: exists and is not a folder")
    check_folder_output(out, "--out")
    if out.is_dir() and any(out.iterdir()):
        if not args.force:
            raise DatasetError(f"{out}: exists and is not empty; give --force to replace it")
        # --force only ever deletes a dataset, never a folder that merely was named by mistake.
        if not (out / MANIFEST).exists():
            raise DatasetError(f"{out}: not a dataset folder (no {MANIFEST}); refusing to "
                               "replace it")
    # Recorded under DIR.partial, renamed to DIR when complete (the old dataset is replaced
    # only then); one stopped early stays DIR.partial.
    rig = build_rig(config, registry)
    try:
        work = recording_folder(out)
        with progress_bar(_console(), "recording") as advance:
            written, lost = record(rig, config, shots, work, ext=args.format, progress=advance)
    finally:
        rig.close()
    publish(work, out)
    kinds = Counter(s.kind for s in shots)
    _print(f"wrote {written} frames ({', '.join(f'{n} {k} positions' for k, n in kinds.items())})"
           f" to {out}" + (f"; {lost} frames lost" if lost else ""))
    return 0


# --- calibrate -----------------------------------------------------------------------------


def _config_path(args: argparse.Namespace) -> str | None:
    positional, option = getattr(args, "config", None), getattr(args, "config_opt", None)
    if positional and option and positional != option:
        raise ConfigError(f"two configs given: {positional} and --config {option}")
    return positional or option


def calibrate_command(args: argparse.Namespace) -> int:
    check_file_output(args.out, "--out")  # before calibrating, not after
    registry = _registry()
    config = load_config(_config_path(args), registry)
    console = _console()
    if args.dataset is None:
        if args.detector or args.delay_us is not None:
            raise ConfigError("--detector and --delay-us apply to calibrating from a --dataset; "
                              "set the rig's detector and delay in its config")
        rig = build_rig(config, registry)
        try:
            with progress_bar(console, "calibrating") as advance:
                cal = calibrate_rig(rig, config, progress=advance)
        finally:
            rig.close()
    else:
        dataset = load_dataset(args.dataset)
        detector = measure_dataset.detector_choice(config, registry, args.detector)
        rig = measure_dataset.open_replay_rig(dataset, config, registry, detector)
        try:
            with progress_bar(console, "calibrating") as advance:
                cal = measure_dataset.calibrate_dataset(rig, dataset, config, detector,
                                                delay_us=args.delay_us, progress=advance)
        finally:
            rig.close()
    save_calibration(cal, args.out)
    _print(f"calibration {cal.rig_name}: {cal.summary()}")
    _print(f"saved to {args.out}")
    return 0


# --- detect, measure -----------------------------------------------------------------------


def _crashed(exc: WorkerCrashed, out: str) -> int:
    """A dead worker: one line naming the rows lost (the partial CSV keeps the rows before
    them)."""
    print(f"dropwatch: error: {exc}; {partial_path(out)} holds the rows before them, {out} was "
          "not written", file=sys.stderr)
    return EXIT_RUNTIME


def _every_frame_failed(rows: list[dict[str, str]], dataset, out: str) -> int | None:
    """EXIT_INPUT with one line when no frame of the dataset could be read: a run whose every
    frame failed is not done. Partial failures are each row's status, counted in the summary."""
    if not rows or any(r["status"] != measure_dataset.NO_FRAME for r in rows):
        return None
    frames = len(dataset.rows)
    print(f"dropwatch: error: {dataset.folder}: none of its {frames} frames could be read "
          f"(first: {rows[0].get('message') or 'no frame'}); {out} gives each one's reason",
          file=sys.stderr)
    return EXIT_INPUT


def detect_command(args: argparse.Namespace) -> int:
    check_file_output(args.out, "--out")
    jobs = parse_jobs(args.jobs)
    registry = _registry()
    config: Config = load_config(args.config_opt, registry)
    dataset = load_dataset(args.dataset)
    detector = measure_dataset.detector_choice(config, registry, args.detector)
    rig = measure_dataset.open_replay_rig(dataset, config, registry, detector)
    try:
        with progress_bar(_console(), "detecting") as advance:
            rows = measure_dataset.write_table(
                args.out, measure_dataset.detect_columns(dataset),
                measure_dataset_pooled.detect_rows(rig, dataset, config, detector, jobs, advance))
    except WorkerCrashed as exc:
        return _crashed(exc, args.out)
    finally:
        rig.close()
    counts = Counter(r["status"] for r in rows)
    _print(f"detected {len(dataset.rows)} frames × {len(dataset.views)} views: "
           + ", ".join(f"{n} {s}" for s, n in counts.most_common()) + f"; wrote {args.out}")
    return _every_frame_failed(rows, dataset, args.out) or 0


def measure_command(args: argparse.Namespace) -> int:
    check_file_output(args.out, "--out")
    jobs = parse_jobs(args.jobs)
    registry = _registry()
    config = load_config(args.config_opt, registry)
    dataset = load_dataset(args.dataset)
    dataset.require_stereo("measure")
    cal = load_calibration(args.calibration)
    measure_dataset.check_calibration_for(cal, dataset, args.calibration)
    detector = measure_dataset.detector_choice(config, registry, args.detector)
    rig = measure_dataset.open_replay_rig(dataset, config, registry, detector)
    try:
        with progress_bar(_console(), "measuring") as advance:
            rows = measure_dataset.write_table(
                args.out, measure_dataset.measure_columns(dataset),
                measure_dataset_pooled.measure_rows(rig, dataset, cal, config, detector, jobs,
                                              advance))
    except WorkerCrashed as exc:
        return _crashed(exc, args.out)
    finally:
        rig.close()
    counts = Counter(r["status"] for r in rows)
    errors = np.array([float(r["error_um"]) for r in rows if r.get("error_um")])
    text = (f"measured {len(rows)} frames: "
            + ", ".join(f"{n} {s}" for s, n in counts.most_common()))
    if errors.size:
        text += (f"; 3-D error vs stage position: mean {errors.mean():.2f} µm, max "
                 f"{errors.max():.2f} µm over {errors.size} frames")
    _print(text + f"; wrote {args.out}")
    return _every_frame_failed(rows, dataset, args.out) or 0

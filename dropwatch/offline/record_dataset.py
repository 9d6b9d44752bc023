"""Recording a dataset from a (simulated) rig, so the offline path can be tested end to end.

Each stage point is approached from below on every axis, as the calibration procedure does, so
backlash is taken up the same way as when calibrating live. The manifest holds what a recorder on
a real rig knows (the position the stage reports, the delay); ``truth.csv`` beside it holds what
only a simulator knows (the exact droplet position and image centres of every frame).

A recording is written into ``DIR.partial`` (:func:`recording_folder`) and renamed to ``DIR``
once complete (:func:`publish`): a folder under the name asked for is a whole dataset. One cut
short (Ctrl-C, SIGTERM, an error) stays ``DIR.partial``, with a manifest of the frames recorded
so far and ``meta.partial`` in its dataset.yaml saying how far it got: frames from a real rig
cost time, and the partial dataset can be read like any other.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dropwatch.config import Config
from dropwatch.geometry.calibration import cube_points_um, grid_points_um
from dropwatch.monitor.rig import Rig
from dropwatch.storage.datasets import (DatasetError, RecordedRig, Row, format_number,
                                        write_dataset, write_image)
from dropwatch.storage.partial_files import partial_path
from dropwatch.types import TruthKey

log = logging.getLogger(__name__)

TRUTH = "truth.csv"
RECORDING = ".dropwatch-recording"  # in a folder being recorded: it is ours to replace
EXTRA_COLUMNS = ("kind", "point", "frame")
TRUTH_COLUMNS = ("image", "kind", "delay_us", "present", "droplet_x_um", "droplet_y_um",
                 "droplet_z_um", "nozzle_x_um", "nozzle_y_um", "nozzle_z_um", "u_real_px",
                 "v_real_px", "u_mirror_px", "v_mirror_px", "diameter_real_px",
                 "diameter_mirror_px", "satellites", "droplet_number")


@dataclass(frozen=True)
class Shot:
    """Frames to record: ``frames`` at each of ``delays_us`` at a stage point."""

    kind: str  # cube, grid or monitor
    point: int
    stage_um: tuple[float, float, float]
    delays_us: tuple[float, ...]
    frames: int


def plan(config: Config, *, cube: bool, grid: int, span_um: float | None, frames: int,
         delays_us: Sequence[float] | None, grid_frames: int = 1) -> list[Shot]:
    """The shots of a recording: the calibration cube, an n×n×n grid, the monitoring frames."""
    cal, mon = config.core.calibration, config.core.monitor
    shots: list[Shot] = []
    if cube:
        for i, p in enumerate(cube_points_um(cal.centre_um, cal.cube_um)):
            shots.append(Shot("cube", i, tuple(map(float, p)), (cal.delay_us,),
                              cal.frames_per_point))
    if grid:
        span = cal.cube_um if span_um is None else span_um
        for i, p in enumerate(grid_points_um(cal.centre_um, span, grid)):
            shots.append(Shot("grid", i, tuple(map(float, p)), (cal.delay_us,), grid_frames))
    if frames:
        park = mon.stage_um or cal.centre_um
        shots.append(Shot("monitor", 0, tuple(map(float, park)),
                          tuple(delays_us or mon.delays_us), frames))
    return shots


def _truth_cells(image: str, kind: str, delay_us: float, truth: dict[str, Any] | None) -> dict:
    cells = {"image": image, "kind": kind, "delay_us": format_number(delay_us)}
    if not truth:
        return cells
    centres = truth.get(TruthKey.CENTRES_PX, {})
    diam = truth.get(TruthKey.DIAMETER_PX, {})
    for prefix, key in (("droplet", TruthKey.DROPLET_UM), ("nozzle", TruthKey.STAGE_UM)):
        for axis, value in zip("xyz", truth.get(key) or (math.nan,) * 3):
            cells[f"{prefix}_{axis}_um"] = format_number(value)
    for view in ("real", "mirror"):
        u, v = centres.get(view, (math.nan, math.nan))
        cells[f"u_{view}_px"], cells[f"v_{view}_px"] = format_number(u), format_number(v)
        cells[f"diameter_{view}_px"] = format_number(diam.get(view, math.nan))
    cells["present"] = str(bool(truth.get(TruthKey.PRESENT, True))).lower()
    cells["satellites"] = str(truth.get(TruthKey.SATELLITES, ""))
    cells["droplet_number"] = str(truth.get(TruthKey.DROPLET_NUMBER, ""))
    return cells


def recording_folder(out: Path) -> Path:
    """``out.partial``, empty, to record ``out`` into. One left by an earlier recording that
    stopped is replaced; any other folder of that name is an error (not ours to delete)."""
    work = partial_path(out)
    if work.exists():
        if not (work / RECORDING).is_file():
            raise DatasetError(f"{work}: exists and was not left by a dropwatch recording; "
                               "remove it or record elsewhere")
        shutil.rmtree(work)
    work.mkdir(parents=True)
    (work / RECORDING).write_text("recording in progress or stopped; see dataset.yaml\n")
    return work


def publish(work: Path, out: Path) -> None:
    """Rename the complete recording ``work`` to ``out``, replacing the (empty, or checked to
    be a dataset by the caller) folder there."""
    (work / RECORDING).unlink()
    if out.is_dir():
        shutil.rmtree(out)
    os.replace(work, out)


def record(rig: Rig, config: Config, shots: Sequence[Shot], out: Path, *, ext: str = "png",
           progress: Callable[[int, int], None] | None = None) -> tuple[int, int]:
    """Drive the rig through ``shots`` and write the dataset into ``out``; returns (frames
    written, frames lost to a failed grab). Stopped early (any exception, Ctrl-C), the frames
    so far are written as a dataset marked partial, and the exception says so."""
    rows: list[Row] = []
    truths: list[dict] = []
    total = sum(len(s.delays_us) * s.frames for s in shots)
    try:
        lost = _record_shots(rig, config, shots, out, ext, progress, rows, truths, total)
    except BaseException as exc:
        partial = f"stopped after {len(rows)} of {total} frames ({type(exc).__name__})"
        _write_files(config, out, rows, truths, {"partial": partial})
        exc.add_note(f"{out} holds the {len(rows)} frames recorded (a dataset marked partial)")
        raise
    _write_files(config, out, rows, truths, {})
    return len(rows), lost


def _record_shots(rig: Rig, config: Config, shots: Sequence[Shot], out: Path, ext: str,
                  progress, rows: list[Row], truths: list[dict], total: int) -> int:
    cal, mon = config.core.calibration, config.core.monitor
    lost = 0
    for shot in shots:
        point = np.asarray(shot.stage_um)
        rig.stage.move_to(*(point - cal.approach_um))
        rig.stage.wait_settled(cal.settle_timeout_s)
        rig.stage.move_to(*point)
        rig.stage.wait_settled(cal.settle_timeout_s)
        stage_um = tuple(float(c) for c in rig.stage.position_um())  # what the rig reports
        for delay in shot.delays_us:
            rig.strobe.set_timing(delay, mon.pulse_width_us)
            for k in range(shot.frames):
                getattr(rig.strobe, mon.trigger)()
                try:
                    frame = rig.camera.grab(mon.grab_timeout_s)
                except Exception as exc:  # a lost frame is missing from the dataset, as on a rig
                    log.warning("%s point %d: no frame: %s", shot.kind, shot.point, exc)
                    lost += 1
                    continue
                name = f"{len(rows):05d}-{shot.kind}.{ext}"
                write_image(out, name, frame.image)
                rows.append(Row(len(rows) + 2, name, stage_um, float(frame.delay_us),
                                {"kind": shot.kind, "point": str(shot.point), "frame": str(k)}))
                truths.append(_truth_cells(name, shot.kind, frame.delay_us, frame.truth))
                if progress:
                    progress(len(rows) + lost, total)
    return lost


def _write_files(config: Config, out: Path, rows: list[Row], truths: list[dict],
                 meta: dict) -> None:
    """dataset.yaml, manifest.csv and truth.csv of the frames in ``rows``."""
    scene = config.core.scene
    write_dataset(out, rows, polarity=scene.polarity, views=scene.view_rects(),
                  extra_columns=EXTRA_COLUMNS,
                  rig=RecordedRig(name=config.core.rig.name, fingerprint=config.rig_fingerprint()),
                  description=f"recorded by dropwatch simulate from {config.source}",
                  meta={"seed": config.core.rig.seed, "truth": TRUTH, **meta})
    with (out / TRUTH).open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=TRUTH_COLUMNS, restval="", extrasaction="ignore")
        writer.writeheader()
        writer.writerows(truths)

"""The dataset half of the offline commands: a replay rig over a dataset, calibration from its
stage positions, and the per-frame detection and measurement tables.

Everything goes through the same plugins and procedures as the live loop; only the stage, strobe
and camera are the ``replay`` ones.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import math
from collections import Counter
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np

from dropwatch.config import Config, ConfigError, PluginChoice
from dropwatch.geometry.calibration import Calibration, CalibrationError
from dropwatch.hookspecs import RigContext
from dropwatch.monitor import calibration_procedure as procedure
from dropwatch.sizing.fitted_size import view_silhouette
from dropwatch.sizing.formation import analyse_formation
from dropwatch.sizing.formation_size import size_beside_satellites
from dropwatch.monitor.locate import detect_views, locate, unlocated_reason
from dropwatch.monitor.rig import Rig, build_rig
from dropwatch.plugin_host import PluginError, Registry
from dropwatch.storage.datasets import MANIFEST, Dataset, DatasetError, Row, format_number
from dropwatch.storage.partial_files import renamed_when_complete
from dropwatch.types import DetectStatus, DropletStatus, ViewResult

log = logging.getLogger(__name__)

REPLAY = "replay"
DELAY_TOL_US = 1e-6
NO_FRAME = DropletStatus.NO_FRAME.value
STAGE_OUT = ("stage_x_um", "stage_y_um", "stage_z_um")
MEASURE_COLUMNS = ("image", "x_um", "y_um", "z_um", "status", "residual_px", "u_real_px",
                   "v_real_px", "u_mirror_px", "v_mirror_px", "status_real", "status_mirror",
                   "delay_us", "message")
# The droplet's size (issue 16), after every other column so older readers keep their columns.
SIZE_COLUMNS = ("diameter_um", "volume_pl", "volume_se_pl", "blur_real_px", "blur_mirror_px")
# The satellites behind it (issue 16): their count and total volume, after the size columns.
SATELLITE_COLUMNS = ("satellites", "satellite_volume_pl")
# What ``detect`` adds per view from the silhouette at the detector's centroid.
DETECT_SIZE_COLUMNS = ("width_px", "height_px", "blur_px")
# Every field a detector reports, so a field added to ViewResult reaches the table too.
DETECT_FIELDS = tuple(f.name for f in dataclasses.fields(ViewResult) if f.name != "view")

Progress = Callable[[int, int], None]


def same_delay(a: float, b: float) -> bool:
    """Delays match when equal or when either is unknown (NaN), as the replay camera matches."""
    return math.isnan(a) or math.isnan(b) or abs(a - b) <= DELAY_TOL_US


def detector_choice(config: Config, registry: Registry, name: str | None) -> PluginChoice:
    """The config's detector, or ``--detector NAME`` with that type's default settings."""
    current = config.plugins["detector"]
    if name is None or name == current.type:
        return current
    registration = registry.get("detector", name)
    if registration is None:
        valid = ", ".join(registry.names("detector")) or "(none installed)"
        raise ConfigError(f"--detector: {name!r} is not a known detector plugin; valid choices: "
                          f"{valid}")
    return PluginChoice("detector", name, registration.settings(), "--detector")


def open_replay_rig(dataset: Dataset, config: Config, registry: Registry,
                    detector: PluginChoice, rows: Sequence[Row] | None = None) -> Rig:
    """The config's rig with the replay stage, strobe and camera over ``dataset``, the scene
    (views, polarity) of its dataset.yaml and ``detector`` (see :func:`detector_choice`).

    ``rows`` (rows of ``dataset``): replay only those, in that order, so a position shared by
    frames of several uses gives only these, and a rig never moved gives them in this order."""
    overrides = {"detector": detector}
    folder = str(dataset.folder.resolve())
    for role in ("stage", "strobe", "camera"):
        registration = registry.get(role, REPLAY)
        if registration is None:
            raise PluginError(f"no {role} plugin of type {REPLAY!r} is installed (is the replay "
                              "plugin blocked?)")
        values: dict = {"dataset": folder}
        if role == "camera" and rows is not None:  # the camera alone gives frames
            values["rows"] = [r.line for r in rows]
        settings = registration.settings.model_validate(values)
        overrides[role] = PluginChoice(role, REPLAY, settings, f"{role} (replay)")
    # The context is built here, not from the config's scene, because a dataset's views may be a
    # single one (detect) that the config's scene section would reject.
    context = RigContext(polarity=dataset.polarity, views=dataset.views,
                         config_dir=dataset.folder, seed=config.core.rig.seed,
                         um_per_px=config.core.scene.um_per_px)
    return build_rig(config, registry, overrides=overrides, context=context)


def replay_camera(rig: Rig, dataset: Dataset, registry: Registry, rows: Sequence[Row]):
    """A replay camera over ``rows`` of ``dataset``, in that order, on ``rig``'s context (which
    has the dataset loaded already): a worker swaps one in per chunk of rows instead of building
    a whole rig each time."""
    registration = registry.get("camera", REPLAY)
    settings = registration.settings.model_validate(
        {"dataset": str(dataset.folder.resolve()), "rows": [r.line for r in rows]})
    return registration.factory(settings, rig.context)


# --- calibration ---------------------------------------------------------------------------


def calibration_delay(rows: Sequence[Row], requested: float | None) -> float:
    """The delay calibration frames are taken from: ``requested``, else the commonest delay of
    the positioned rows. One delay only, because the droplet moves with the delay and frames at
    another one would be averaged into the wrong position."""
    if requested is not None:
        if not (math.isfinite(requested) and requested >= 0):
            raise ConfigError(f"--delay-us: {requested} is invalid: must be a delay >= 0 µs")
        return float(requested)
    known = Counter(r.delay_us for r in rows if not math.isnan(r.delay_us))
    return known.most_common(1)[0][0] if known else math.nan


def calibrate_dataset(rig: Rig, dataset: Dataset, config: Config, detector: PluginChoice, *,
                      delay_us: float | None = None,
                      progress: Progress | None = None) -> Calibration:
    """Fit P and Q from the dataset's frames with a stage position: each distinct position is a
    calibration point, its frames (at the calibration delay) averaged."""
    dataset.require_stereo("calibrate")
    manifest = dataset.folder / MANIFEST
    positioned = dataset.positioned_rows()
    if not positioned:
        raise DatasetError(f"{manifest}: no row has a stage position (x_um, y_um, z_um); "
                           "calibration needs them")
    delay = calibration_delay(positioned, delay_us)
    rows = [r for r in positioned if same_delay(r.delay_us, delay)]
    if not rows:
        raise DatasetError(f"{manifest}: no row with a stage position has delay_us {delay}")
    if len(rows) < len(positioned):
        log.info("calibrating from the %d frames at delay %s µs; %d at other delays are left out",
                 len(rows), delay, len(positioned) - len(rows))
    counts = Counter(r.stage_um for r in rows)  # insertion order: first appearance
    strobe_delay = config.core.calibration.delay_us if math.isnan(delay) else delay
    parts = []
    for i, (point, n) in enumerate(counts.items()):
        # One point at a time so every recorded frame is used exactly once; approach 0 because
        # a replay stage has no backlash to take up.
        parts.append(procedure.collect_targets(
            rig, np.array([point], dtype=float), frames_per_point=n, approach_um=0.0,
            delay_us=strobe_delay, pulse_width_us=config.core.monitor.pulse_width_us,
            settle_timeout_s=config.core.calibration.settle_timeout_s,
            grab_timeout_s=config.core.monitor.grab_timeout_s, trigger="fire"))
        if progress:
            progress(i + 1, len(counts))
    targets = procedure.merge_targets(parts)
    meta = {"dataset": str(dataset.folder.resolve()), "polarity": dataset.polarity.value,
            "views": {v.name: [v.x_px, v.y_px, v.w_px, v.h_px] for v in dataset.views},
            "detector": {"type": detector.type,
                         "settings": detector.settings.model_dump(mode="json")}}
    try:
        return procedure.fit_targets(targets, config.core.calibration,
                                     rig_name=f"dataset:{dataset.name}",
                                     rig_fingerprint=dataset.fingerprint(), delay_us=delay,
                                     config=meta)
    except CalibrationError as exc:
        raise CalibrationError(f"{dataset.folder}: {exc}") from None


def check_calibration_for(cal: Calibration, dataset: Dataset, source: str) -> None:
    """Raise unless ``cal`` was made for frames with these views."""
    if cal.rig_fingerprint not in dataset.accepted_fingerprints():
        made_for = cal.rig_name or "another rig"
        raise CalibrationError(
            f"{source}: made for other views or another rig ({made_for}, fingerprint "
            f"{cal.rig_fingerprint}); {dataset.folder} has views fingerprint "
            f"{dataset.fingerprint()}: calibrate from a dataset with these views")


# --- per-frame tables ----------------------------------------------------------------------


def _stage_cells(row: Row) -> dict[str, str]:
    stage = row.stage_um or (None, None, None)
    return {c: format_number(s) for c, s in zip(STAGE_OUT, stage)}


def grab_row(rig: Rig, row: Row, timeout_s: float):
    """The row's frame, or the reason there is none. The replay camera, never moved, returns
    the frames in manifest order: one grab per row keeps the two in step."""
    try:
        frame = rig.camera.grab(timeout_s)
    except Exception as exc:  # one unreadable frame is that row's status, not the run's end
        return None, str(exc) or type(exc).__name__
    if frame.source != row.image:
        raise RuntimeError(f"replay out of step: row {row.line} is {row.image}, camera gave "
                           f"{frame.source}")
    return frame, ""


def _problems(results: Sequence[ViewResult]) -> str:
    return "; ".join(f"{r.view}: {r.status.value}" + (f" ({r.message})" if r.message else "")
                     for r in results if not r.ok)


def measure_row(rig: Rig, row: Row, cal: Calibration, pair, timeout_s: float) -> dict[str, str]:
    """The output row of one manifest row (``pair``: ``cal.pair()``, made once): the
    triangulated position, or why there is none."""
    frame, why = grab_row(rig, row, timeout_s)
    out = {c: "" for c in (*MEASURE_COLUMNS, *SIZE_COLUMNS, *SATELLITE_COLUMNS)}
    out.update(image=row.image, delay_us=format_number(row.delay_us))
    out.update(_stage_cells(row))
    if frame is None:
        out.update(status=NO_FRAME, status_real=NO_FRAME, status_mirror=NO_FRAME, message=why)
        return out
    results = detect_views(rig.detector, frame.image, rig.views, rig.polarity)
    d = locate(results, pair, cycle=0, frame=frame)
    by_view = {r.view: r for r in results}
    why = unlocated_reason(d) if d.status is DropletStatus.UNLOCATED else _problems(results)
    out.update(status=d.status.value, message=why,
               status_real=by_view["real"].status.value,
               status_mirror=by_view["mirror"].status.value)
    for name in ("real", "mirror"):
        r = by_view[name]
        if r.status in (DetectStatus.OK, DetectStatus.EDGE):  # edge: biased, for diagnosis
            out.update({f"u_{name}_px": format_number(r.u_px),
                        f"v_{name}_px": format_number(r.v_px)})
    if d.status is DropletStatus.OK:
        out.update(x_um=format_number(d.x_um), y_um=format_number(d.y_um),
                   z_um=format_number(d.z_um), residual_px=format_number(d.residual_px))
        # Only at the calibration's delay is the droplet where the stage position says.
        if row.stage_um is not None and same_delay(row.delay_us, cal.delay_us):
            out["error_um"] = format_number(float(np.linalg.norm(
                d.position_um - np.asarray(row.stage_um))))
        size = _size_cells(out, rig, frame.image, results, cal, d.position_um)
        _satellite_cells(out, rig, frame.image, results, cal, d.position_um, size)
    return out


def _size_cells(out: dict[str, str], rig: Rig, image, results, cal: Calibration,
                position_um):
    """The size columns of an ``ok`` droplet, or its reason appended to ``message`` (the
    status stays the position's); a view's blur is written whenever its silhouette was. A
    droplet with a satellite in its silhouette window is sized without the satellite
    (:func:`size_beside_satellites`)."""
    size = size_beside_satellites(image, rig.views, results, rig.polarity, cal, position_um)
    for name in ("real", "mirror"):
        out[f"blur_{name}_px"] = format_number(size.blur_px(name))
    if size.ok:
        out.update(diameter_um=format_number(size.diameter_um),
                   volume_pl=format_number(size.volume_pl),
                   volume_se_pl=format_number(size.volume_se_pl))
    else:
        out["message"] = "; ".join(m for m in (out["message"], size.why) if m)
    return size


def _satellite_cells(out: dict[str, str], rig: Rig, image, results, cal: Calibration,
                     position_um, size) -> None:
    """The satellite columns of an ``ok`` droplet, or why not appended to ``message``. One
    frame gives no velocity, so no traced nozzle tip: the capillary is told by the view's
    border it enters from (see :func:`analyse_formation`)."""
    form = analyse_formation(image, rig.views, results, rig.polarity, cal, position_um, None,
                             size=size)
    if form.ok:
        out.update(satellites=str(form.count),
                   satellite_volume_pl=format_number(form.satellite_volume_pl))
    else:
        out["message"] = "; ".join(m for m in (out["message"], form.why) if m)


def measure_rows(rig: Rig, dataset: Dataset, cal: Calibration, timeout_s: float,
                 progress: Progress | None = None) -> Iterator[dict[str, str]]:
    """One output row per manifest row: the triangulated position, or why there is none."""
    n = len(dataset.rows)
    pair = cal.pair()
    for i, row in enumerate(dataset.rows):
        out = measure_row(rig, row, cal, pair, timeout_s)
        if progress:
            progress(i + 1, n)
        yield out


def detect_row(rig: Rig, row: Row, timeout_s: float) -> list[dict[str, str]]:
    """The output rows of one manifest row, one per view, with every field the detector
    reports."""
    frame, why = grab_row(rig, row, timeout_s)
    if frame is None:
        results = [{"status": NO_FRAME, "message": why, "view": v.name} for v in rig.views]
    else:
        views = {v.name: v for v in rig.views}
        results = [{"view": r.view, **{f: getattr(r, f) for f in DETECT_FIELDS},
                    **_silhouette_cells(frame.image, views.get(r.view), r, rig.polarity)}
                   for r in detect_views(rig.detector, frame.image, rig.views, rig.polarity)]
    out = []
    for r in results:
        cells = {"image": row.image, "view": r["view"], "delay_us": format_number(row.delay_us)}
        for f in (*DETECT_FIELDS, *DETECT_SIZE_COLUMNS):
            value = r.get(f, "")
            if isinstance(value, DetectStatus):
                value = value.value
            elif isinstance(value, float):
                value = format_number(value)
            cells[f] = str(value)
        cells.update(_stage_cells(row))
        out.append(cells)
    return out


def _silhouette_cells(image, view, result: ViewResult, polarity) -> dict[str, float]:
    """The view's blur-corrected width, height and blur (px) at an ``ok`` centroid; empty
    otherwise (not found, or the silhouette could not be measured)."""
    if view is None or not result.ok:
        return {}
    sil = view_silhouette(image, view, result, polarity)
    if not sil.ok:
        return {}
    return {"width_px": sil.width_px, "height_px": sil.height_px, "blur_px": sil.blur_px}


def detect_rows(rig: Rig, dataset: Dataset, timeout_s: float,
                progress: Progress | None = None) -> Iterator[dict[str, str]]:
    """One output row per manifest row and view, with every field the detector reports."""
    n = len(dataset.rows)
    for i, row in enumerate(dataset.rows):
        yield from detect_row(rig, row, timeout_s)
        if progress:
            progress(i + 1, n)


def measure_columns(dataset: Dataset) -> list[str]:
    extra = [*STAGE_OUT, "error_um"] if dataset.positioned_rows() else []
    return [*MEASURE_COLUMNS, *extra, *SIZE_COLUMNS, *SATELLITE_COLUMNS]


def detect_columns(dataset: Dataset) -> list[str]:
    extra = list(STAGE_OUT) if dataset.positioned_rows() else []
    return ["image", "view", *DETECT_FIELDS, "delay_us", *extra, *DETECT_SIZE_COLUMNS]


def write_table(path: str | Path, columns: Sequence[str], rows) -> list[dict[str, str]]:
    """Stream ``rows`` into a CSV; returns them. Written as ``PATH.partial`` (flushed per row,
    so a crash keeps what was done) and renamed to ``path`` once every row is in: a CSV under
    its own name is complete, one cut short (Ctrl-C, SIGTERM, a dead worker) stays
    ``PATH.partial``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kept = []
    try:
        with renamed_when_complete(path, newline="", keep_partial=True) as fh:
            writer = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore",
                                    restval="")
            writer.writeheader()
            for row in rows:
                writer.writerow(row)
                fh.flush()
                kept.append(row)
    finally:
        # A generator over worker processes ends them now, not when the exception is dropped.
        getattr(rows, "close", lambda: None)()
    return kept

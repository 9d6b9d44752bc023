"""Which manifest rows feed what, and the truth ``dropwatch simulate`` wrote beside them.

:func:`plan_rows` sorts the rows:

- calibration: the rows of kind ``cube`` (the ``kind`` column ``dropwatch simulate`` writes);
  without a ``kind`` column, every row with a stage position. Not used when a calibration file
  is given.
- accuracy: the rows of kind ``grid``, each measured once and compared with the stage position
  the manifest records (the paper's ground truth) and, where ``truth.csv`` is there, with the
  true stage position. Without a ``kind`` column every positioned row is a test point when a
  calibration file is given, and there is none when the rows calibrate.
- repeatability (detectors side by side) and timing: the rows of kind ``monitor``; else the
  largest set of frames at one position and one delay, if it has at least
  :data:`MIN_REPEATS`.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from dropwatch.evaluation.detectors import MIN_FRAMES
from dropwatch.offline import measure_dataset
from dropwatch.offline.record_dataset import TRUTH
from dropwatch.storage.datasets import MANIFEST, STEREO_VIEWS, Dataset, DatasetError, Row
from dropwatch.types import TruthKey

KIND_CUBE, KIND_GRID, KIND_MONITOR = "cube", "grid", "monitor"
# Fewer frames at one position and delay give the detectors section no usable scatter.
MIN_REPEATS = MIN_FRAMES


@dataclass(frozen=True)
class RowPlan:
    """The rows each use takes, and how they were chosen (sentences for the report)."""

    calibration: tuple[Row, ...]
    grid: tuple[Row, ...]
    repeated: tuple[Row, ...]
    no_accuracy: str = ""  # why there are no accuracy test points, when there are none
    how: dict[str, str] = field(default_factory=dict)


def kind(row: Row) -> str:
    """The row's ``kind`` cell, normalised ("" without one)."""
    return row.extra.get("kind", "").strip().lower()


def _groups(rows: Sequence[Row]) -> dict[tuple, list[Row]]:
    """Rows by (stage position, delay), in order of first appearance."""
    out: dict[tuple, list[Row]] = {}
    for r in rows:
        delay = None if math.isnan(r.delay_us) else r.delay_us
        out.setdefault((r.stage_um, delay), []).append(r)
    return out


def _where(key: tuple) -> str:
    stage, delay = key
    at = "an unknown position" if stage is None else f"({', '.join(f'{c:g}' for c in stage)}) µm"
    return f"{at}, delay {'unknown' if delay is None else f'{delay:g} µs'}"


def plan_rows(dataset: Dataset, *, have_calibration: bool) -> RowPlan:
    """Sort the manifest's rows into calibration, accuracy and repeated frames (see the module
    docstring). ``have_calibration``: a calibration file is given, so no row calibrates."""
    manifest = dataset.folder / MANIFEST
    positioned = dataset.positioned_rows()
    how: dict[str, str] = {}
    no_accuracy = ""
    if "kind" in dataset.columns:
        cube = tuple(r for r in positioned if kind(r) == KIND_CUBE)
        grid = tuple(r for r in positioned if kind(r) == KIND_GRID)
        how["calibration"] = f"the {len(cube)} rows of kind {KIND_CUBE!r} of {manifest}"
        how["accuracy"] = f"the {len(grid)} rows of kind {KIND_GRID!r} of {manifest}"
        if not grid:
            no_accuracy = f"{manifest} has no row of kind {KIND_GRID!r} with a stage position"
        monitor = tuple(r for r in dataset.rows if kind(r) == KIND_MONITOR)
    else:
        cube = tuple(positioned)
        how["calibration"] = (f"every row with a stage position ({len(cube)}; {manifest} has no "
                              "kind column)")
        if have_calibration:
            grid = tuple(positioned)
            how["accuracy"] = (f"every row with a stage position ({len(grid)}; {manifest} has no "
                               "kind column)")
        else:
            grid = ()
            no_accuracy = (f"{manifest} has no kind column, so every frame with a stage position "
                           "was used to calibrate and none is left to test against; record the "
                           "test points as rows of kind 'grid', or give --calibration")
        monitor = ()
    if have_calibration:
        cube = ()
        how["calibration"] = "the calibration file given"
    if monitor:
        repeated = monitor
        how["repeated"] = f"the {len(monitor)} rows of kind {KIND_MONITOR!r} of {manifest}"
    else:
        best = max(_groups(dataset.rows).items(), key=lambda kv: len(kv[1]), default=None)
        if best is not None and len(best[1]) >= MIN_REPEATS:
            repeated = tuple(best[1])
            how["repeated"] = (f"the {len(repeated)} frames at {_where(best[0])}, the most "
                               f"frames at one position and delay in {manifest}")
        else:
            repeated = ()
    return RowPlan(cube, grid, repeated, no_accuracy, how)


def steady_rows(rows: Sequence[Row], prefer_delay_us: float) -> list[Row]:
    """The frames of a droplet that does not move: the largest group at one position and one
    delay, the group at ``prefer_delay_us`` (the calibration's) if it has enough frames."""
    groups = _groups(rows)
    preferred = [g for (stage, delay), g in groups.items()
                 if delay is not None and measure_dataset.same_delay(delay, prefer_delay_us)
                 and len(g) >= MIN_REPEATS]
    if preferred:
        return max(preferred, key=len)
    return max(groups.values(), key=len, default=[])


def rows_summary(dataset: Dataset, plan: RowPlan) -> dict:
    """How many manifest rows each use took (for report.json)."""
    used = {r.line for r in (*plan.calibration, *plan.grid, *plan.repeated)}
    return {"rows": len(dataset.rows), "calibration": len(plan.calibration),
            "grid": len(plan.grid), "repeated": len(plan.repeated),
            "unused": sum(r.line not in used for r in dataset.rows),
            "kinds": dict(Counter(kind(r) for r in dataset.rows)) if "kind" in dataset.columns
            else {}}


# --- truth.csv ------------------------------------------------------------------------------


def _truth_number(text: str, where: str, column: str) -> float:
    if not text:
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise DatasetError(f"{where}: {column} {text!r} is not a number") from None


def read_truth(folder: Path) -> dict[str, dict] | None:
    """``truth.csv`` (written by ``dropwatch simulate``) as image → truth in the live frames'
    shape (``stage_um``: the true stage position, ``centres_px``: the exact image centres per
    view; each left out where blank); None when the dataset has no truth file."""
    path = Path(folder) / TRUTH
    if not path.exists():
        return None
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            table = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DatasetError(f"{path}: cannot read: {exc}") from None
    if table and "image" not in table[0]:
        raise DatasetError(f"{path} row 1: missing column image")
    out: dict[str, dict] = {}
    for line, cells in enumerate(table, start=2):
        where = f"{path} row {line}"
        num = {c: _truth_number((cells.get(c) or "").strip(), where, c) for c in
               ("nozzle_x_um", "nozzle_y_um", "nozzle_z_um", "u_real_px", "v_real_px",
                "u_mirror_px", "v_mirror_px")}
        truth: dict = {}
        stage = [num[f"nozzle_{a}_um"] for a in "xyz"]
        if all(math.isfinite(v) for v in stage):
            truth[TruthKey.STAGE_UM] = tuple(stage)
        centres = {v: (num[f"u_{v}_px"], num[f"v_{v}_px"]) for v in STEREO_VIEWS}
        if all(math.isfinite(c) for uv in centres.values() for c in uv):
            truth[TruthKey.CENTRES_PX] = centres
        out[(cells.get("image") or "").strip()] = truth
    return out

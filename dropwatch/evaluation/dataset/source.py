"""The recorded dataset as the report's rig: replay rigs over some of its rows, its calibration
from its cube rows, and one pass over frames read, detected and located as ``dropwatch
measure`` does."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

from dropwatch.config import PluginChoice
from dropwatch.evaluation.context import EvalContext
from dropwatch.evaluation.dataset.plan import KIND_CUBE, RowPlan, kind
from dropwatch.geometry.calibration import Calibration
from dropwatch.monitor.locate import detect_views, locate
from dropwatch.monitor.rig import Rig
from dropwatch.offline import measure_dataset
from dropwatch.storage.datasets import MANIFEST, Dataset, DatasetError, Row
from dropwatch.types import Droplet, Frame


class _NotingCamera:
    """The replay camera, noting every frame it could not give (a corrupt or missing file) so
    the report can name it; the exception still reaches the caller, which skips the frame."""

    def __init__(self, camera, noted: list[str]) -> None:
        self.camera = camera
        self.noted = noted

    def grab(self, timeout_s: float) -> Frame:
        try:
            return self.camera.grab(timeout_s)
        except Exception as exc:
            self.noted.append(str(exc) or type(exc).__name__)
            raise

    def close(self) -> None:
        self.camera.close()


@dataclass
class DatasetSource:
    """A recorded dataset under evaluation: its rows sorted by use, the detector, the truth
    (or None), and the frames that could not be read, per step, as the report names them."""

    dataset: Dataset
    detector: PluginChoice
    plan: RowPlan
    truth: dict[str, dict] | None = None
    unreadable: dict[str, list[str]] = field(default_factory=dict)

    def check(self, have_calibration: bool) -> None:
        """Raise :class:`DatasetError` when there is nothing to calibrate from and no
        calibration file: before any section runs, not halfway through the report."""
        if have_calibration or self.plan.calibration:
            return
        manifest = self.dataset.folder / MANIFEST
        if "kind" in self.dataset.columns:
            kinds = sorted({kind(r) or "(blank)" for r in self.dataset.rows})
            raise DatasetError(f"{manifest}: no row of kind {KIND_CUBE!r} with a stage position "
                               f"to calibrate from (kinds: {', '.join(kinds)}); give "
                               "--calibration CAL")
        raise DatasetError(f"{manifest}: no row has a stage position (x_um, y_um, z_um) to "
                           "calibrate from; give --calibration CAL")

    def rig(self, ctx: EvalContext, rows: Sequence[Row] | None = None, step: str = "") -> Rig:
        """A replay rig over ``rows`` (default: every row); frames it cannot give are noted
        under ``step``."""
        rig = measure_dataset.open_replay_rig(self.dataset, ctx.config, ctx.registry, self.detector,
                                      rows=rows)
        noted = self.unreadable.setdefault(step or "frames", [])
        return dataclasses.replace(rig, camera=_NotingCamera(rig.camera, noted))

    def calibrate(self, ctx: EvalContext) -> Calibration:
        """P and Q from the calibration rows, exactly as ``dropwatch calibrate --dataset`` does
        from a dataset holding only those rows."""
        self.check(have_calibration=False)
        rows = self.plan.calibration
        rig = self.rig(ctx, rows, "calibration")
        try:
            return measure_dataset.calibrate_dataset(
                rig, dataclasses.replace(self.dataset, rows=rows), ctx.config, self.detector,
                progress=lambda done, total: ctx.progress("calibration", done, total))
        finally:
            rig.close()

    def truth_of(self, row: Row) -> dict:
        return (self.truth or {}).get(row.image, {})

    def all_unreadable(self) -> list[str]:
        return sorted({m for messages in self.unreadable.values() for m in messages})


# --- one pass over frames -------------------------------------------------------------------


@dataclass(frozen=True)
class FrameResult:
    """One row's frame: read, detected and located, or the reason it could not be read."""

    row: Row
    droplet: Droplet | None  # None: no frame
    problem: str
    read_s: float = math.nan
    detect_s: float = math.nan
    locate_s: float = math.nan


def read_rows(ctx: EvalContext, rows: Sequence[Row], step: str,
              each: Callable[[Rig, Row, Frame | None, str, float], None]) -> None:
    """Read every row's frame on a replay rig over ``rows`` (never moved, so its camera gives
    them in order) and hand each to ``each(rig, row, frame, problem, read_s)``; a frame that
    cannot be read arrives as None with the reason."""
    timeout_s = ctx.config.core.monitor.grab_timeout_s
    rig = ctx.dataset.rig(ctx, rows, step)
    try:
        for i, row in enumerate(rows):
            t0 = time.perf_counter()
            frame, why = measure_dataset.grab_row(rig, row, timeout_s)
            each(rig, row, frame, why, time.perf_counter() - t0)
            ctx.progress(step, i + 1, len(rows))
    finally:
        rig.close()


def locate_rows(ctx: EvalContext, rows: Sequence[Row], step: str) -> list[FrameResult]:
    """Every row's frame read, detected by the rig's detector and located (Eq. 10), each step
    timed as the monitoring loop times it; the same functions as ``dropwatch measure``."""
    pair = ctx.calibration().pair()  # the triangulator `measure` and the loop use
    clock = time.perf_counter
    out: list[FrameResult] = []

    def each(rig: Rig, row: Row, frame: Frame | None, why: str, read_s: float) -> None:
        if frame is None:
            out.append(FrameResult(row, None, why))
            return
        t1 = clock()
        results = detect_views(rig.detector, frame.image, rig.views, rig.polarity)
        t2 = clock()
        droplet = locate(results, pair, cycle=0, frame=frame)
        out.append(FrameResult(row, droplet, "", read_s, t2 - t1, clock() - t2))

    read_rows(ctx, rows, step, each)
    return out


def unreadable_note(problems: Sequence[str]) -> list[str]:
    """The note naming the frames that could not be read (none when every frame was read)."""
    if not problems:
        return []
    return [f"{len(problems)} frame(s) could not be read and were skipped: "
            + "; ".join(problems)]

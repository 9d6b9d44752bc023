"""The ``replay`` stage, strobe and camera: a recorded dataset played back through the roles.

The stage records where it was sent, the strobe records the delay it was set to, and the camera
returns the dataset's frames taken at that position and delay, cycling through them (frames whose
delay is blank match any delay). Until the stage is first moved, the camera ignores positions and
returns the frames in manifest order, so a detect/measure pass is one ``grab`` per manifest row.
The camera's ``rows`` setting replays only some rows, in the order given (e.g. the grid of a
dataset that also holds calibration frames at the same positions). The three meet in
``context.shared``: the dataset under ``"replay.dataset"`` (loaded once, whole) and the stage and
strobe under ``"replay.stage"`` / ``"replay.strobe"``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Sequence

import numpy as np
from pydantic import Field

from dropwatch.api import (MANIFEST, Dataset, Frame, Registration, RigContext, Row, Settings,
                           hookimpl, load_dataset, read_image)

DATASET_KEY = "replay.dataset"
STAGE_KEY = "replay.stage"
STROBE_KEY = "replay.strobe"


class ReplaySettings(Settings):
    dataset: str | None = Field(
        None, description="Dataset folder (relative to the config's folder). The replay stage, "
                          "strobe and camera share one, so giving it once is enough.")


class ReplayCameraSettings(ReplaySettings):
    position_tolerance_um: float = Field(
        1e-3, gt=0, description="A recorded frame is at the stage's position when every axis is "
                                "this close (covers rounding of positions written as text).")
    rows: tuple[int, ...] | None = Field(
        None, description="Replay only these rows of manifest.csv, by line number (the header is "
                          "line 1), in this order; default: every row.")


def _dataset(settings: ReplaySettings, context: RigContext) -> Dataset | None:
    """The shared dataset, loaded by whichever replay object names it first."""
    shared = context.shared
    if settings.dataset is None:
        return shared.get(DATASET_KEY)
    folder = Path(settings.dataset)
    if not folder.is_absolute():
        folder = Path(context.config_dir) / folder
    current = shared.get(DATASET_KEY)
    if current is not None:
        if current.folder.resolve() != folder.resolve():
            raise ValueError(f"replay objects name two datasets: {current.folder} and {folder}")
        return current
    shared[DATASET_KEY] = load_dataset(folder)
    return shared[DATASET_KEY]


def select_rows(dataset: Dataset, lines: Sequence[int]) -> Dataset:
    """``dataset`` with only its manifest rows on ``lines`` (manifest.csv line numbers), in the
    order of ``lines``."""
    by_line = {r.line: r for r in dataset.rows}
    missing = [n for n in lines if n not in by_line]
    if missing:
        raise ValueError(f"{dataset.folder / MANIFEST}: no row on line(s) "
                         f"{', '.join(map(str, missing))}")
    return dataclasses.replace(dataset, rows=tuple(by_line[n] for n in lines))


class ReplayStage:
    """Goes wherever it is sent, at once: the recorded positions are the stage's ruler."""

    def __init__(self, settings: ReplaySettings, context: RigContext) -> None:
        _dataset(settings, context)
        self.target_um: tuple[float, float, float] | None = None  # None: never moved
        context.shared[STAGE_KEY] = self

    def move_to(self, x_um: float, y_um: float, z_um: float) -> None:
        self.target_um = (float(x_um), float(y_um), float(z_um))

    def wait_settled(self, timeout_s: float) -> None:
        pass

    def position_um(self) -> tuple[float, float, float]:
        return self.target_um if self.target_um is not None else (math.nan,) * 3

    def close(self) -> None:
        pass


class ReplayStrobe:
    """Records the timing; jetting and flashing happened when the dataset was recorded."""

    def __init__(self, settings: ReplaySettings, context: RigContext) -> None:
        _dataset(settings, context)
        self.delay_us: float | None = None  # None: never set, any delay matches
        self.pulse_width_us: float | None = None
        context.shared[STROBE_KEY] = self

    def set_timing(self, delay_us: float, pulse_width_us: float) -> None:
        if not (math.isfinite(delay_us) and delay_us >= 0 and pulse_width_us > 0):
            raise ValueError(f"cannot replay timing delay {delay_us} µs, width "
                             f"{pulse_width_us} µs")
        self.delay_us, self.pulse_width_us = float(delay_us), float(pulse_width_us)

    def arm(self) -> None:
        pass

    def fire(self) -> None:
        pass

    def close(self) -> None:
        pass


class ReplayCamera:
    def __init__(self, settings: ReplayCameraSettings, context: RigContext) -> None:
        dataset = _dataset(settings, context)
        if dataset is None:
            raise ValueError("needs a `dataset:` setting (the dataset folder)")
        # Only the camera selects: the stage and strobe record where they were sent, whatever
        # the rows, so the shared dataset stays whole.
        self.dataset = dataset if settings.rows is None else select_rows(dataset, settings.rows)
        self._context = context
        self._tol = settings.position_tolerance_um
        self._cursors: dict[tuple, int] = {}
        self._count = 0

    def _selection(self) -> tuple[tuple, list[Row]]:
        """The rows the next frame comes from, and the key of their cursor."""
        stage = self._context.shared.get(STAGE_KEY)
        strobe = self._context.shared.get(STROBE_KEY)
        target = stage.target_um if stage is not None else None
        delay = strobe.delay_us if strobe is not None else None
        rows = list(self.dataset.rows)
        if target is not None:
            rows = [r for r in rows if r.stage_um is not None
                    and np.all(np.abs(np.subtract(r.stage_um, target)) <= self._tol)]
            if not rows:
                raise LookupError(f"{self.dataset.folder}: no frame recorded at stage position "
                                  f"{target} µm")
        if delay is not None:
            at_delay = [r for r in rows if math.isnan(r.delay_us)
                        or abs(r.delay_us - delay) <= 1e-6]
            if not at_delay:
                where = f" at stage position {target} µm" if target is not None else ""
                raise LookupError(f"{self.dataset.folder}: no frame recorded at delay "
                                  f"{delay} µs{where}")
            rows = at_delay
        return (target, delay), rows

    def grab(self, timeout_s: float) -> Frame:
        key, rows = self._selection()
        i = self._cursors.get(key, 0)
        self._cursors[key] = i + 1  # advance even if this frame is bad, so one file costs one
        row = rows[i % len(rows)]
        index = self._count
        self._count += 1
        path = self.dataset.image_path(row)
        image = read_image(path, bayer=self.dataset.spec.bayer)
        h, w = image.shape
        for v in self._context.views:
            if v.x_px + v.w_px > w or v.y_px + v.h_px > h:
                raise ValueError(f"{path}: frame is {w}×{h} px but view {v.name} "
                                 f"{[v.x_px, v.y_px, v.w_px, v.h_px]} extends past it")
        return Frame(image=image, index=index, t_s=time.time(), delay_us=row.delay_us,
                     stage_um=row.stage_um, source=row.image)

    def close(self) -> None:
        pass


@hookimpl
def dropwatch_stages():
    yield Registration("replay", ReplayStage, ReplaySettings,
                       "Replay a recorded dataset: goes to the recorded positions.",
                       process_safe=True)


@hookimpl
def dropwatch_strobes():
    yield Registration("replay", ReplayStrobe, ReplaySettings,
                       "Replay a recorded dataset: records the timing, fires nothing.",
                       process_safe=True)


@hookimpl
def dropwatch_cameras():
    yield Registration("replay", ReplayCamera, ReplayCameraSettings,
                       "Replay a recorded dataset's frames at the stage's position and delay.",
                       process_safe=True)

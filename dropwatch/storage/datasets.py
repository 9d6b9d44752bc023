"""Recorded datasets: a folder of frames with ``manifest.csv`` and ``dataset.yaml``.

``manifest.csv`` has a header and at least the columns ``image,x_um,y_um,z_um,delay_us``: the
frame's file (relative to the folder), the stage position it was taken at (all three blank when
unknown) and the strobe delay (blank when unknown). Other columns are kept and ignored.
``dataset.yaml`` gives the ``polarity``, the pixel rectangles of the ``views`` and, for frames
stored as raw sensor mosaics, their ``bayer`` pattern. Frames are 8- or 16-bit PNG, TIFF, JPEG or
BMP files; colour ones are taken as their luminance (:mod:`dropwatch.pixels`), 16-bit ones stay
16-bit.

Row numbers in messages are the manifest's line numbers, the header being row 1, as a
spreadsheet shows them. A missing or unreadable frame is not a load error: :func:`read_image`
(:mod:`.frame_files`) raises :class:`FrameError` for it when it is used, so one bad file costs
one frame. A frame that leads out of the folder through a symlink is a load error (its row is
named), and :meth:`Dataset.image_path` checks again when the frame is read.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Iterable, Literal, Mapping, Sequence

import cv2
import numpy as np
import yaml
from pydantic import Field, ValidationError, field_validator

from dropwatch.pixels import BAYER_PATTERNS, FrameError
from dropwatch.storage.frame_files import read_image  # noqa: F401 (re-exported: api, tests)
from dropwatch.storage.paths import resolve_inside
from dropwatch.types import Polarity, ViewRect
from dropwatch.validation import (StrictModel, check_views, describe_validation_error,
                                  load_yaml_mapping)

MANIFEST = "manifest.csv"
SPEC = "dataset.yaml"
REQUIRED_COLUMNS = ("image", "x_um", "y_um", "z_um", "delay_us")
STAGE_COLUMNS = ("x_um", "y_um", "z_um")
STEREO_VIEWS = ("real", "mirror")


class DatasetError(ValueError):
    """A dataset folder is malformed; the message names the file, row or key."""


log = logging.getLogger(__name__)


class RecordedRig(StrictModel):
    name: str = Field(description="Name of the rig the dataset was recorded on.")
    fingerprint: str = Field(description="That rig's calibration fingerprint, so a calibration "
                                         "made live on it can measure this dataset.")


class DatasetSpec(StrictModel):
    """The contents of ``dataset.yaml``. Unknown keys are errors, so a typo is not ignored;
    numbers are finite and true/false is no number (:class:`StrictModel`)."""

    polarity: Polarity = Field(description="dark: backlit shadowgraph; bright: front-lit.")
    views: dict[str, tuple[int, int, int, int]] = Field(
        description="Pixel rectangles [x, y, w, h]: `real` and `mirror`, or a single view of "
                    "any name for a plain drop-watcher recording (detect only).")
    bayer: Literal[BAYER_PATTERNS] | None = Field(  # type: ignore[valid-type]
        None, description="The frames are raw Bayer mosaics with this pattern (the first row's "
                          "first two pixels: RG, BG, GB or GR), demosaiced to luminance when "
                          "read; none: grey or colour frames.")
    description: str = Field("", description="Free text.")
    rig: RecordedRig | None = Field(None, description="The rig it was recorded on, if known.")
    meta: dict[str, Any] = Field(default_factory=dict, description="Free-form metadata, kept "
                                                                   "and not used.")

    @field_validator("views")
    @classmethod
    def _views(cls, views):
        return check_views(views, allow_single=True)

    def view_rects(self) -> tuple[ViewRect, ...]:
        order = [n for n in STEREO_VIEWS if n in self.views] or list(self.views)
        return tuple(ViewRect(name, *self.views[name]) for name in order)


@dataclass(frozen=True)
class Row:
    """One manifest row: one frame."""

    line: int  # row number in manifest.csv, header = 1
    image: str
    stage_um: tuple[float, float, float] | None
    delay_us: float  # NaN when unknown
    extra: Mapping[str, str] = field(default_factory=dict)


def views_fingerprint(views: Sequence[ViewRect]) -> str:
    """What a calibration made from a dataset records: a hash of the view rectangles."""
    payload = {v.name: [v.x_px, v.y_px, v.w_px, v.h_px] for v in views}
    text = json.dumps({"views": payload}, sort_keys=True)
    return "views:" + hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Dataset:
    folder: Path
    spec: DatasetSpec
    rows: tuple[Row, ...]
    columns: tuple[str, ...]  # the manifest header, extra columns included

    @property
    def name(self) -> str:
        return self.folder.resolve().name

    @property
    def polarity(self) -> Polarity:
        return self.spec.polarity

    @property
    def views(self) -> tuple[ViewRect, ...]:
        return self.spec.view_rects()

    @property
    def stereo(self) -> bool:
        return set(self.spec.views) == set(STEREO_VIEWS)

    def image_path(self, row: Row) -> Path:
        """The row's frame file, its symlinks resolved now to check that it is inside the
        folder (they may have changed since loading); raises :class:`FrameError` if not."""
        target, outside = resolve_inside(self.folder, row.image)
        if outside is not None:
            raise FrameError(f"{self.folder / row.image}: leads to {target}, outside the "
                             f"dataset folder {outside}")
        return self.folder / row.image

    def fingerprint(self) -> str:
        return views_fingerprint(self.views)

    def accepted_fingerprints(self) -> set[str]:
        """Fingerprints of calibrations valid for these frames: one made from a dataset with
        the same views, or one made live on the rig that recorded it."""
        accepted = {self.fingerprint()}
        if self.spec.rig is not None:
            accepted.add(self.spec.rig.fingerprint)
        return accepted

    def require_stereo(self, command: str) -> None:
        if not self.stereo:
            raise DatasetError(f"{self.folder / SPEC}: {command} needs the views 'real' and "
                               f"'mirror', this dataset has {sorted(self.spec.views)}")

    def positioned_rows(self) -> list[Row]:
        return [r for r in self.rows if r.stage_um is not None]


# --- reading -------------------------------------------------------------------------------


def read_spec(folder: Path) -> DatasetSpec:
    path = folder / SPEC
    if not path.exists():
        raise DatasetError(f"{path}: not found; a dataset folder needs {SPEC} and {MANIFEST}")
    data = load_yaml_mapping(path, DatasetError, "keys (polarity, views)")
    try:
        return DatasetSpec.model_validate(data)
    except ValidationError as exc:
        raise DatasetError(f"{path}: {describe_validation_error(exc, DatasetSpec, item='key')}"
                           ) from None


def _number(text: str, where: str, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise DatasetError(f"{where}: {column} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise DatasetError(f"{where}: {column} {text!r} is not a finite number")
    return value


def _image_name(text: str, where: str) -> str:
    if not text:
        raise DatasetError(f"{where}: image is empty")
    if not text.isprintable():  # a NUL no path can hold; a control character no frame name has
        raise DatasetError(f"{where}: image {text!r} holds a control character")
    pure = PurePosixPath(text.replace("\\", "/"))
    if pure.is_absolute() or ".." in pure.parts:
        raise DatasetError(f"{where}: image {text!r} must be a file inside the dataset folder")
    return text


def _parse_row(cells: dict[str, str], where: str, line: int) -> Row:
    image = _image_name(cells["image"], where)
    given = [c for c in STAGE_COLUMNS if cells[c]]
    if given and len(given) < 3:
        blank = [c for c in STAGE_COLUMNS if not cells[c]]
        raise DatasetError(f"{where}: {', '.join(blank)} blank but {', '.join(given)} given; "
                           "the stage position needs all three or none")
    stage = tuple(_number(cells[c], where, c) for c in STAGE_COLUMNS) if given else None
    delay = _number(cells["delay_us"], where, "delay_us") if cells["delay_us"] else math.nan
    extra = {k: v for k, v in cells.items() if k not in REQUIRED_COLUMNS}
    return Row(line, image, stage, delay, extra)


def read_manifest(folder: Path) -> tuple[tuple[Row, ...], tuple[str, ...]]:
    path = folder / MANIFEST
    try:
        # utf-8-sig: spreadsheets often write a byte-order mark before the header.
        with path.open(newline="", encoding="utf-8-sig") as fh:
            table = list(csv.reader(fh))
    except FileNotFoundError:
        raise DatasetError(f"{path}: not found; a dataset folder needs {SPEC} and "
                           f"{MANIFEST}") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DatasetError(f"{path}: cannot read: {exc}") from None
    if not table:
        raise DatasetError(f"{path}: empty; needs a header with {','.join(REQUIRED_COLUMNS)}")
    header = [h.strip() for h in table[0]]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise DatasetError(f"{path} row 1: missing column(s) {', '.join(missing)}; the header "
                           f"needs {','.join(REQUIRED_COLUMNS)}")
    dupes = sorted({h for h in header if header.count(h) > 1})
    if dupes:
        raise DatasetError(f"{path} row 1: column(s) {', '.join(dupes)} appear more than once")
    rows = []
    for line, cells in enumerate(table[1:], start=2):
        if not any(c.strip() for c in cells):
            continue  # blank lines (often one at the end) are not frames
        where = f"{path} row {line}"
        if len(cells) != len(header):
            raise DatasetError(f"{where}: has {len(cells)} fields, the header has {len(header)}")
        rows.append(_parse_row(dict(zip(header, (c.strip() for c in cells))), where, line))
    if not rows:
        raise DatasetError(f"{path}: lists no frames")
    return tuple(rows), tuple(header)


def load_dataset(folder: str | Path) -> Dataset:
    """Read and validate a dataset folder; raise :class:`DatasetError` with one line."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not a dataset folder (no such directory)")
    spec = read_spec(folder)
    rows, columns = read_manifest(folder)
    for row in rows:  # `..` is refused in the text: only a symlink can lead out
        target, outside = resolve_inside(folder, row.image)
        if outside is not None:
            raise DatasetError(f"{folder / MANIFEST} row {row.line}: image {row.image!r} leads "
                               f"through a symlink to {target}, outside the dataset folder "
                               f"{outside}; frames must be files inside it")
    return Dataset(folder, spec, rows, columns)


# --- writing -------------------------------------------------------------------------------


def format_number(value: float | None) -> str:
    """repr round-trips a float exactly, so positions written and read back compare equal."""
    return "" if value is None or not math.isfinite(value) else repr(float(value))


def write_image(folder: Path, name: str, image: np.ndarray) -> None:
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: cannot write image")


def write_dataset(folder: str | Path, rows: Iterable[Row], *, polarity: Polarity,
                  views: Sequence[ViewRect], extra_columns: Sequence[str] = (),
                  rig: RecordedRig | None = None, description: str = "",
                  meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``dataset.yaml`` and ``manifest.csv`` into ``folder`` (the frames are written by the
    caller, with :func:`write_image`). Returns the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    spec = DatasetSpec(polarity=polarity, description=description, rig=rig, meta=dict(meta or {}),
                       views={v.name: (v.x_px, v.y_px, v.w_px, v.h_px) for v in views})
    doc = spec.model_dump(mode="json", exclude_none=True)
    (folder / SPEC).write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    with (folder / MANIFEST).open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow([*REQUIRED_COLUMNS, *extra_columns])
        for row in rows:
            stage = row.stage_um or (None, None, None)
            writer.writerow([row.image, *(format_number(s) for s in stage),
                             format_number(row.delay_us),
                             *(row.extra.get(c, "") for c in extra_columns)])
    return folder

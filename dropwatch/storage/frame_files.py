"""Reading one frame file: checked before it is decoded, then decoded to a grey array.

A frame is an 8- or 16-bit PNG, TIFF, JPEG or BMP file. Before OpenCV decodes it, its header
(:mod:`.frame_headers`) must declare an image that fits in :data:`MAX_FRAME_MB_ENV` megabytes
decoded (default :data:`DEFAULT_MAX_FRAME_MB`: a 40-megapixel 16-bit colour frame; droplet
cameras give a few megapixels), of 8 or 16 bits, and must not be cut short. So a 2 MB file that
declares 16000×16000 16-bit RGBA is refused for the cost of reading its header, not of the
4 GB its decoding takes. The limit is an environment variable, not a setting of the dataset:
it guards the machine against the files, so the files cannot raise it; the worker processes of
``--jobs`` inherit it. (OpenCV's own ``OPENCV_IO_MAX_IMAGE_PIXELS`` is read once, when cv2 is
first imported, and counts pixels, not bytes: it stays OpenCV's last resort, 2³⁰ px.)

Every problem is a :class:`~dropwatch.pixels.FrameError` naming the file and what is wrong,
so one bad file costs one frame.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import cv2
import numpy as np

from dropwatch.pixels import FrameError, is_colour, to_luminance
from dropwatch.storage.frame_headers import HeaderError, inspect
from dropwatch.storage.paths import not_a_file

MAX_FRAME_MB_ENV = "DROPWATCH_MAX_FRAME_MB"
DEFAULT_MAX_FRAME_MB = 256.0
MB = 1_000_000  # bytes
log = logging.getLogger(__name__)
# Dataset folders whose colour frames were already reported: once per folder, not per frame.
_colour_reported: set[Path] = set()


def max_frame_mb() -> float:
    """The largest decoded frame, MB: ``$DROPWATCH_MAX_FRAME_MB`` or the default. Read at each
    call, so a test or a long-lived process sees a change."""
    text = os.environ.get(MAX_FRAME_MB_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_FRAME_MB
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise FrameError(f"{MAX_FRAME_MB_ENV}={text!r}: must be a number of megabytes > 0 "
                         f"(default {DEFAULT_MAX_FRAME_MB:g})")
    return value


def check_frame_file(path: Path, limit_mb: float | None = None) -> str:
    """The format of the frame file at ``path`` (PNG, JPEG, TIFF, BMP) once its header is
    checked against ``limit_mb`` (default :func:`max_frame_mb`); raises :class:`FrameError`
    if it is not a readable file, is cut short or corrupt, or declares a frame too large."""
    name = str(path)
    why = not_a_file(path)
    if why:
        raise FrameError(f"{name}: {why}")
    try:
        limit = max_frame_mb() if limit_mb is None else limit_mb
    except FrameError as exc:
        raise FrameError(f"{name}: {exc}") from None
    try:
        with path.open("rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size == 0:
                raise FrameError(f"{name}: empty file")
            declared = inspect(fh, size)
    except HeaderError as exc:
        raise FrameError(f"{name}: corrupt image ({exc})") from None
    except OSError as exc:
        raise FrameError(f"{name}: cannot be read ({exc.strerror or exc})") from None
    decoded_mb = declared.decoded_bytes / MB
    if decoded_mb > limit:
        raise FrameError(f"{name}: {declared.kind} declares {declared.describe()}: "
                         f"{decoded_mb:.0f} MB decoded, over the {limit:g} MB limit "
                         f"({MAX_FRAME_MB_ENV}); not decoded")
    return declared.kind


def read_image(path: Path, *, bayer: str | None = None) -> np.ndarray:
    """A frame file as a read-only 2-D uint8/uint16 array: grey as stored, colour as its BT.601
    luminance, 16-bit kept 16-bit, a raw mosaic of pattern ``bayer`` demosaiced. Raises
    :class:`FrameError` naming the file and what is wrong when it is missing (or a folder, a
    symlink loop…), empty, truncated, corrupt, too large or of a pixel type no frame can have."""
    path = Path(path)
    name = str(path)
    kind = check_frame_file(path)
    try:
        image = cv2.imread(name, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # OpenCV 5 raises where 4 returned None
        reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else "error"
        raise FrameError(f"{name}: corrupt image (a {kind} file OpenCV cannot decode: "
                         f"{reason})") from None
    if image is None:
        raise FrameError(f"{name}: corrupt image (a {kind} file OpenCV cannot decode)")
    if is_colour(image) and bayer is None and path.parent not in _colour_reported:
        _colour_reported.add(path.parent)
        log.info("%s: colour frames (%d channels); taken as their BT.601 luminance",
                 path.parent, image.shape[2])
    image = to_luminance(image, name, bayer=bayer, copy=False)
    image.flags.writeable = False  # Frame.image must not be written to once returned
    return image

"""Pixels: whatever a camera or a recording decodes, as the 2-D luminance a frame's image holds.

A :class:`~dropwatch.types.Frame`'s ``image`` is a 2-D uint8 or uint16 array. Cameras and files
give more: BGR or BGRA colour (OpenCV's channel order), a single channel in a third axis, or a
raw Bayer mosaic. :func:`to_luminance` turns each of these into that array, and refuses anything
else (float, 4-D, empty…) with a :class:`FrameError` naming where it came from. Pure functions of
arrays: no files, no devices.

- Colour becomes its ITU-R BT.601 luminance, as ``cv2.cvtColor`` computes it (an image whose
  channels are equal comes out exactly as that grey), or one chosen channel.
- A Bayer mosaic (one channel, the colour filter pattern named by its first two pixels in
  reading order, as GenICam's ``BayerRG8`` … ``BayerGR16`` name it) is demosaiced by OpenCV and
  its luminance taken.
- 16-bit frames stay 16-bit, and a 12-bit sensor's values in a 16-bit container stay as they are:
  nothing is ever scaled to 8 bits, so no grey level is lost.
"""

from __future__ import annotations

import cv2
import numpy as np

CHANNELS = ("luminance", "red", "green", "blue")
_CHANNEL_INDEX = {"blue": 0, "green": 1, "red": 2}  # OpenCV decodes colour as BGR(A)

# The patterns by the first two pixels of the first row (GenICam's names) -> OpenCV's code.
# OpenCV names a pattern by the second row's pixels 2 and 3, so its "BG" is the sensor's "RG".
BAYER_PATTERNS = ("RG", "BG", "GB", "GR")
_BAYER_CODES = {"RG": cv2.COLOR_BayerBG2GRAY, "BG": cv2.COLOR_BayerRG2GRAY,
                "GB": cv2.COLOR_BayerGR2GRAY, "GR": cv2.COLOR_BayerGB2GRAY}


class FrameError(Exception):
    """One frame cannot be used (missing, truncated, corrupt, of a pixel type no frame can have);
    the message names the file or the camera's frame."""


def to_luminance(raw: np.ndarray, where: str, *, channel: str = "luminance",
                 bayer: str | None = None, copy: bool = True) -> np.ndarray:
    """``raw`` (a decoded image) as a 2-D uint8/uint16 array of the same depth.

    ``channel``: ``luminance`` (BT.601, as ``cv2.cvtColor``) or ``red``/``green``/``blue`` for
    colour; ``bayer``: the mosaic's pattern (:data:`BAYER_PATTERNS`) when ``raw`` is a raw sensor
    image, demosaiced to luminance. A grey image is returned as it is, copied unless ``copy`` is
    False (a capture backend may decode the next frame into the same buffer; a file just read
    is nobody else's). Raises :class:`FrameError` starting with ``where`` for anything that is
    not an 8- or 16-bit image.
    """
    if not isinstance(raw, np.ndarray):
        raise FrameError(f"{where}: decoded frame is a {type(raw).__name__}, not an array")
    if raw.size == 0:
        raise FrameError(f"{where}: empty image (shape {raw.shape})")
    if raw.dtype not in (np.uint8, np.uint16):
        raise FrameError(f"{where}: {raw.dtype} pixels; frames must be 8- or 16-bit integers")
    if channel not in CHANNELS:
        raise FrameError(f"{where}: channel {channel!r} is not one of {', '.join(CHANNELS)}")
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[:, :, 0]
    if bayer is not None:
        code = _BAYER_CODES.get(str(bayer).upper())
        if code is None:
            raise FrameError(f"{where}: Bayer pattern {bayer!r} is not one of "
                             f"{', '.join(BAYER_PATTERNS)}")
        if raw.ndim != 2:
            raise FrameError(f"{where}: a Bayer mosaic has one channel; this frame has shape "
                             f"{raw.shape}")
        if raw.shape[0] < 2 or raw.shape[1] < 2:
            raise FrameError(f"{where}: a {raw.shape[1]}×{raw.shape[0]} px frame is too small "
                             "for a Bayer mosaic")
        return cv2.cvtColor(np.ascontiguousarray(raw), code)
    if raw.ndim == 2:
        return raw.copy() if copy else raw
    if raw.ndim != 3 or raw.shape[2] not in (3, 4):
        raise FrameError(f"{where}: decoded frame has shape {raw.shape}; a frame is a 2-D "
                         "grey image or 3- or 4-channel colour")
    if channel == "luminance":
        code = cv2.COLOR_BGR2GRAY if raw.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return cv2.cvtColor(np.ascontiguousarray(raw), code)
    return np.ascontiguousarray(raw[:, :, _CHANNEL_INDEX[channel]])


def is_colour(raw: np.ndarray) -> bool:
    """Whether a decoded image has colour channels (3 or 4) that :func:`to_luminance` folds."""
    return raw.ndim == 3 and raw.shape[2] in (3, 4)

"""The drop-formation filmstrip: one composite image, a strip around the trajectory per strobe
delay, both views side by side, each delay labelled above its pair. Pure numpy and OpenCV
drawing; the caller writes the PNG.

A strip is the column of each view around the trajectory: centred on the trajectory's image
(the nozzle tip's and the landing point's projections), from just above the tip to just below
the landing point, clipped to the view.
"""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

STRIP_WIDTH_PX = 72
MARGIN_PX = 12  # above the tip and below the landing point
LABEL_PX = 18  # the band above each pair that holds its delay
GAP_PX = 2  # between a delay's two views
SPACE_PX = 8  # between delays


def _grey8(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype == np.uint8:
        return img
    top = float(np.iinfo(img.dtype).max) if img.dtype.kind in "ui" else float(img.max() or 1)
    return np.clip(np.rint(img.astype(np.float64) * (255.0 / top)), 0, 255).astype(np.uint8)


def strip_box(rect, tip_px, landing_px, width_px: int = STRIP_WIDTH_PX
              ) -> tuple[slice, slice]:
    """The rows and columns of the view ``rect`` its strip (``width_px`` wide) covers."""
    u = 0.5 * (float(tip_px[0]) + float(landing_px[0]))
    top = min(float(tip_px[1]), float(landing_px[1])) - MARGIN_PX
    bottom = max(float(tip_px[1]), float(landing_px[1])) + MARGIN_PX
    width_px = min(int(width_px), rect.w_px)
    c0 = int(round(u)) - width_px // 2
    c0 = min(max(c0, rect.x_px), rect.x_px + rect.w_px - width_px)
    r0 = max(int(np.floor(top)), rect.y_px)
    r1 = min(int(np.ceil(bottom)) + 1, rect.y_px + rect.h_px)
    c1 = min(c0 + width_px, rect.x_px + rect.w_px)
    return slice(r0, max(r1, r0 + 1)), slice(max(c0, rect.x_px), c1)


def filmstrip(frames: Sequence[tuple[float | str, np.ndarray]], views, cal, tip_um,
              landing_um, *, width_px: int = STRIP_WIDTH_PX) -> np.ndarray:
    """The composite (uint8 grey, 2-D) of ``frames`` ((delay µs or a label, image) pairs, in
    order) over the ``views`` (real first), the trajectory from ``tip_um`` to ``landing_um``
    (stage µm), each view's strip ``width_px`` wide."""
    if not frames:
        raise ValueError("filmstrip: no frames")
    boxes = [strip_box(v, cal.project(v.name, np.asarray(tip_um, float)),
                       cal.project(v.name, np.asarray(landing_um, float)), width_px)
             for v in views]
    height = max(b[0].stop - b[0].start for b in boxes)
    widths = [b[1].stop - b[1].start for b in boxes]
    pair_w = sum(widths) + GAP_PX * (len(views) - 1)
    total_w = len(frames) * pair_w + (len(frames) - 1) * SPACE_PX
    out = np.full((LABEL_PX + height, total_w), 255, np.uint8)
    for k, (step, image) in enumerate(frames):
        grey = _grey8(image)
        x = k * (pair_w + SPACE_PX)
        label = step if isinstance(step, str) else f"{step:g} us"
        scale = 0.38
        (tw, _), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        cv2.putText(out, label, (x + max((pair_w - tw) // 2, 0), LABEL_PX - 5),
                    cv2.FONT_HERSHEY_SIMPLEX, scale, 0, 1, cv2.LINE_AA)
        for (rows, cols), w in zip(boxes, widths):
            crop = grey[rows, cols]
            out[LABEL_PX:LABEL_PX + crop.shape[0], x:x + crop.shape[1]] = crop
            x += w + GAP_PX
    return out


def png_bytes(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("filmstrip: the PNG could not be encoded")
    return data.tobytes()

"""A large view searched coarse to fine, so that a 2048×1536 sensor costs about what a 1024×768
one does: the paper cut on the view reduced by an integer factor (``cv2.INTER_AREA``) finds the
droplet, then the detector's own pipeline measures it at full resolution in a sub-view around it.

The reduced pass only locates: it sees the whole view (the nozzle, the satellites, a second
droplet: ``none`` and ``several`` are its word, and its satellite count stands), but the
neighbour-bias test and the centre are left to the full-resolution pass, which judges the
droplet it was pointed at. The sub-view reaches three droplet radii (at least
:data:`MIN_HALF_PX`) around the droplet: ground enough for the background fit and the ring of the
local plane; a ligament or the nozzle that crosses its border is seen as entering from there.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from dropwatch.api import DetectStatus, Polarity, ViewRect, ViewResult

from . import blobs

MIN_HALF_PX = 64  # least half-width of the full-resolution sub-view
MIN_SATELLITE_PX = 3  # least satellite in the reduced view: one or two pixels there are noise


def factor(view: ViewRect, above_px: int) -> int:
    """The reduction for a view whose longer side exceeds ``above_px`` (1: none)."""
    if above_px <= 0:
        return 1
    return max(1, math.ceil(max(view.w_px, view.h_px) / above_px))


def coarse_settings(settings, paper_settings: type, k: int, min_diameter_px: float,
                    max_diameter_px: float):
    """The ``paper_settings`` (the paper detector's model) for the view reduced k times, from any
    detector's settings that extend them: pixel sizes divided by k, no coarse search of its own,
    and the neighbour-bias test left to the fine pass."""
    values = {f: getattr(settings, f) for f in paper_settings.model_fields}
    values.update(sigma_px=settings.sigma_px / k, min_diameter_px=min_diameter_px / k,
                  max_diameter_px=max_diameter_px / k,
                  min_satellite_area_px=max(MIN_SATELLITE_PX, round(
                      settings.min_satellite_area_px / k**2)),
                  max_neighbour_bias_px=1e9, coarse_search_above_px=0)
    return paper_settings.model_validate(values)


def coarse_to_fine(coarse, fine, image: np.ndarray, view: ViewRect, polarity: Polarity,
                   k: int) -> ViewResult:
    """``coarse``: a paper detector for the reduced view; ``fine(image, sub_view, polarity)``:
    the detector's own full-resolution pass."""
    crop, x_off, y_off = blobs.crop_view(np.asarray(image), view)
    h, w = crop.shape[:2]
    small = cv2.resize(crop, (w // k, h // k), interpolation=cv2.INTER_AREA)
    found = coarse.detect_view(small, ViewRect(view.name, 0, 0, w // k, h // k), polarity)
    if found.status not in (DetectStatus.OK, DetectStatus.EDGE):
        return found
    # pixel i of the small image covers full pixels k·i … k·i + k − 1
    cu, cv = k * found.u_px + (k - 1) / 2, k * found.v_px + (k - 1) / 2
    half = max(1.5 * k * found.diameter_px, MIN_HALF_PX)
    x0, y0 = max(0, int(cu - half)), max(0, int(cv - half))
    x1, y1 = min(w, int(math.ceil(cu + half)) + 1), min(h, int(math.ceil(cv + half)) + 1)
    sub = ViewRect(view.name, x_off + x0, y_off + y0, x1 - x0, y1 - y0)
    res = fine(image, sub, polarity)
    if res.status is DetectStatus.EDGE and (x0 > 0 or y0 > 0 or x1 < w or y1 < h):
        # the droplet reaches the sub-view's border, not necessarily the view's
        at_view = (res.u_px - res.diameter_px / 2 <= x_off + 1 or
                   res.v_px - res.diameter_px / 2 <= y_off + 1 or
                   res.u_px + res.diameter_px / 2 >= x_off + w - 2 or
                   res.v_px + res.diameter_px / 2 >= y_off + h - 2)
        if not at_view:
            return dataclasses.replace(res, status=DetectStatus.SEVERAL, message=(
                "the droplet's cut reaches beyond the region the coarse search found it in"))
    return dataclasses.replace(res, satellites=max(res.satellites, found.satellites))

"""The ``hough`` detector: ``cv2.HoughCircles`` on the background-flattened contrast image.

The baseline the paper tried and rejected as too slow (0.3 s per 640×480 frame in Matlab). Per
view: the same contrast image as the paper detector (:func:`blobs.contrast_image`), scaled to
8 bits (HoughCircles takes 8-bit images only), then HoughCircles. Circles whose centre lies on the
nozzle (a blob touching the view's top edge) or whose centre's contrast is below the minimum are
dropped; the strongest remaining circle is the droplet. Its diameter is the circle's; circularity
and contrast come from the pixels of the blob under it (cut at 50 % of its peak); satellites are
the other blobs off the nozzle at half the minimum contrast (one merged into the droplet's skirt
is not counted). The centre is quantized to the accumulator grid (``dp`` pixels), so expect
errors up to about half of ``dp`` (0.4 px mean on the simulated rig, against 0.01 for ``paper``).
HoughCircles itself takes under a millisecond per view here; most of the time is the background
and contrast step shared with ``paper``.
"""

from __future__ import annotations

import math
from typing import Literal, Sequence

import cv2
import numpy as np
from pydantic import Field

from dropwatch.api import (DetectStatus, Polarity, Registration, RigContext, ViewRect,
                           ViewResult, hookimpl)

from . import blobs, shapes, sizes
from .per_view import detect_each_view

MAX_RING_OCCUPIED = 0.2  # of the ring around a droplet that a ligament or satellites may fill
METHODS = {"gradient": cv2.HOUGH_GRADIENT, "gradient_alt": cv2.HOUGH_GRADIENT_ALT}


class HoughDetectorSettings(sizes.PixelSizes):
    method: Literal["gradient", "gradient_alt"] = Field(
        "gradient", description="OpenCV's Hough method: HOUGH_GRADIENT or HOUGH_GRADIENT_ALT.")
    dp: float = Field(
        1.0, ge=1, le=4, description="Inverse accumulator resolution (1: one cell per pixel).")
    min_dist_px: float = Field(
        20.0, gt=0, description="Smallest distance between the centres of two circles, pixels.")
    canny_high: float = Field(
        100.0, gt=0,
        description="Upper Canny threshold (param1) on the contrast image scaled to 0–255.")
    accumulator: float = Field(
        15.0, gt=0,
        description="Accumulator threshold (param2): votes for 'gradient', perfectness 0–1 for "
                    "'gradient_alt' (use ~0.8 there).")
    min_diameter_um: float = Field(
        30.0, gt=0, description="Smallest circle searched, diameter in µm (at the rig's "
        "scene.um_per_px).")
    max_diameter_um: float = Field(
        130.0, gt=0, description="Largest circle searched, diameter in µm.")
    sigma_px: float = Field(
        1.5, ge=0, le=20, description="Gaussian filter of the contrast image, pixels (0: none).")
    min_contrast_grey: float = Field(
        8.0, ge=0,
        description="The contrast at a circle's centre must reach this many grey levels…")
    min_contrast_noise: float = Field(
        6.0, ge=0, description="…and this many times the view's pixel noise (robust sigma).")
    several_radius_ratio: float = Field(
        0.7, gt=0, le=1,
        description="Status 'several' when a second, separate circle has more than this fraction "
                    "of the droplet's radius.")
    min_satellite_area_px: int = Field(
        4, ge=1, description="Smallest blob (pixels) counted as a satellite.")
    edge_margin_px: int = Field(
        1, ge=0, description="Status 'edge' when the circle comes within this many pixels of the "
                             "view's border.")
    normalize_background: bool = Field(
        True, description="Divide the contrast by the local background level (as 'paper').")


class HoughDetector:
    def __init__(self, settings: HoughDetectorSettings | None = None,
                 context: RigContext | None = None) -> None:
        self.settings = settings or HoughDetectorSettings()
        self.min_diameter_px, self.max_diameter_px = sizes.diameter_range_px(self.settings,
                                                                             context)

    def detect(self, image: np.ndarray, views: Sequence[ViewRect],
               polarity: Polarity) -> list[ViewResult]:
        return detect_each_view(self.detect_view, image, views, polarity, "hough")

    def detect_view(self, image: np.ndarray, view: ViewRect, polarity: Polarity) -> ViewResult:
        s = self.settings
        arr = np.asarray(image)
        if arr.ndim not in (2, 3) or arr.size == 0:
            return ViewResult(view.name, DetectStatus.NONE, message=f"not an image: {arr.shape}")
        crop, x_off, y_off = blobs.crop_view(arr, view)
        h, w = crop.shape[:2]
        if h < 8 or w < 8:
            return ViewResult(view.name, DetectStatus.NONE, message=f"view too small: {w}×{h} px")
        dark = Polarity(polarity) is Polarity.DARK
        contrast, bg, noise = blobs.contrast_image(crop, dark, s.sigma_px, s.normalize_background)
        accept = max(s.min_contrast_grey, s.min_contrast_noise * noise, 1e-6)
        top = float(contrast.max())
        if top < accept:
            return ViewResult(view.name, DetectStatus.NONE, contrast=top,
                              message=f"nothing reaches the minimum contrast {accept:.1f}")
        found, labels = blobs.find_blobs(contrast, 0.5 * accept, s.min_satellite_area_px)
        # A backlit droplet's lensing spot is inside it: filled, it neither draws a circle of its
        # own nor leaves the droplet's centre without contrast.
        solid = shapes.fill_holes(labels > 0) & (labels == 0)
        filled = np.where(solid, top, contrast)
        img8 = np.clip(filled * (255.0 / top), 0, 255).astype(np.uint8)
        circles = cv2.HoughCircles(img8, METHODS[s.method], s.dp, s.min_dist_px,
                                   param1=s.canny_high, param2=s.accumulator,
                                   minRadius=max(1, int(self.min_diameter_px / 2)),
                                   maxRadius=int(math.ceil(self.max_diameter_px / 2)))
        kept = []
        for cx, cy, r in ([] if circles is None else circles.reshape(-1, 3)):  # loop over circles
            ix, iy = int(round(cx)), int(round(cy))
            if not (0 <= ix < w and 0 <= iy < h) or filled[iy, ix] < accept:
                continue
            inner, ring = _disk_and_ring(h, w, float(cx), float(cy), float(r))
            if not inner.any() or not ring.any():
                continue
            # a droplet stands apart: the ring around it is ground, but for a ligament or a
            # satellite; a circle on the nozzle, or on a droplet still on it, is not apart
            level = float(filled[inner].mean())  # the ring is cut where the droplet's edge is
            if (filled[ring] >= 0.5 * level).mean() > MAX_RING_OCCUPIED:
                continue
            kept.append((float(cx), float(cy), float(r), level))
        if kept:  # the droplets of a view are as dark as each other; vignetting is not
            darkest = max(k[3] for k in kept)
            kept = sorted((k[:3] for k in kept if k[3] >= shapes.DARK_AS * darkest),
                          key=lambda k: -k[2])
        nozzle = {b.label for b in found if "top" in b.touches}
        if not kept:
            return ViewResult(view.name, DetectStatus.NONE, contrast=top,
                              message="no circle apart from the nozzle with enough contrast")
        cx, cy, r = kept[0]
        ix, iy = int(round(cx)), int(round(cy))
        others = [c for c in kept[1:] if np.hypot(c[0] - cx, c[1] - cy) > max(r, c[2])]
        inner, _ = _disk_and_ring(h, w, cx, cy, r)
        under = labels[inner]
        under = under[under > 0]  # the droplet's blob: most of the disk (its spot is a hole)
        label = int(np.bincount(under).argmax()) if under.size else 0
        own = next((b for b in found if b.label == label), None)
        area, dark = (own.area_px, own.peak) if own is not None else (math.inf, 0.0)
        satellites = sum(1 for b in found if b.label not in nozzle and b.label != label
                         and b.area_px < area and b.peak >= shapes.FAINTEST_SATELLITE * dark)
        if own is not None:  # and those touching the droplet: its blob's round pieces outside it
            yy, xx = np.ogrid[:h, :w]
            cut = (labels == label) & (filled >= 0.5 * float(filled[inner].mean()))
            beyond = cut & ((xx - cx) ** 2 + (yy - cy) ** 2 > (r + 3) ** 2)
            satellites += shapes.satellite_pieces(beyond, s.min_satellite_area_px)
        if any(c[2] > s.several_radius_ratio * r for c in others):
            return ViewResult(view.name, DetectStatus.SEVERAL, contrast=top, satellites=satellites,
                              message=f"{1 + len(others)} separate circles")
        # circularity and contrast from the blob under the circle, cut at half its peak
        circularity, peak = float("nan"), float(contrast[iy, ix])
        blob = next((b for b in found if b.label == label), None)
        if blob is not None:
            peak = blob.peak
            region = shapes.fill_holes(blobs.region_at((labels == label) & (contrast >= 0.5 * peak),
                                                      blob.peak_xy))
            circularity = blobs.shape_of(region)[2]
            peak = blobs.grey_at(bg, *blob.peak_xy, peak, s.normalize_background)
        m = s.edge_margin_px
        edge = cx - r <= m or cy - r <= m or cx + r >= w - 1 - m or cy + r >= h - 1 - m
        return ViewResult(view.name, DetectStatus.EDGE if edge else DetectStatus.OK,
                          u_px=x_off + cx, v_px=y_off + cy, diameter_px=2 * r,
                          circularity=circularity, contrast=peak, satellites=satellites,
                          message="the circle touches the view's border" if edge else "")


def _disk_and_ring(h: int, w: int, cx: float, cy: float,
                   r: float) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the circle's disk (to 0.8 r) and of the ring 1.15–1.5 r around it."""
    yy, xx = np.ogrid[:h, :w]
    d2 = (xx - cx) ** 2 + (yy - cy) ** 2
    return d2 <= (0.8 * r) ** 2, (d2 >= (1.15 * r) ** 2) & (d2 <= (1.5 * r) ** 2)


@hookimpl
def dropwatch_detectors():
    yield Registration("hough", HoughDetector, HoughDetectorSettings,
                       "cv2.HoughCircles baseline (the paper found it too slow).")

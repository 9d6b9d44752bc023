"""Subpixel variants of the ``paper`` detector: ``weighted`` and ``fit``.

Both are the :class:`~.paper.PaperDetector` (same contrast image, blob cut, nozzle, satellite,
``none``/``several``/``edge`` logic and every reported field) with only the droplet's final centre
replaced:

* ``weighted``: intensity-weighted centroid of the droplet's (plane-corrected) contrast above a
  low fraction (``weight_fraction``) of its peak, over the connected region at that level that
  holds the droplet, with the other blobs (nozzle, satellites) and a margin around them left out.
  Weights fall to zero at the window's border, so its pixelated outline does not pull the centre.
* ``fit``: maximum-likelihood fit of the droplet's image to the raw pixels
  (:func:`.disk_fit.fit_disk`): a disk swept along the columns by its fall during the flash,
  integrated over the pixels and blurred by a Gaussian, on the view's own background shading
  (from its smooth background fit, so vignetting and the darker mirror view are modelled, not
  normalised away), each pixel weighted by its noise (shot noise ∝ signal plus a read-noise
  floor, ``noise_floor_grey``). The window reaches ``fit_window_sigma`` edge sigmas beyond the
  droplet's radius, the other blobs and their skirts masked out; it starts from the paper
  detector's centroid and cut radius and from the edge blur of the contrast. It reaches the
  Cramér–Rao bound of the simulated rig (σ within ~10 % of it in both views and polarities), and
  reports its own standard error (``sigma_px``, from the Fisher matrix and the residuals). Status
  ``ok`` only when the fit converged to a sane disk (centre within ``max_shift_px`` of the start,
  R > 0, contrast of the polarity's sign); otherwise the paper centroid is reported with status
  ``error`` and the reason (``edge`` stays ``edge``).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
from pydantic import Field

from dropwatch.api import DetectStatus, Polarity, Registration, ViewRect, hookimpl

from . import blobs, disk_fit
from .paper import PaperDetector, PaperDetectorSettings


def _edge_sigma(contrast: np.ndarray, drop, smoothing_px: float) -> float:
    """The droplet's own edge blur, px, a start value for the fit: that of the (Gaussian-filtered)
    contrast around its cut, with the filter's σ and the pixel's width (1/12 px²) taken out in
    quadrature.

    :func:`blobs.edge_sigma_px` takes the slope from central differences, which on an erfc edge
    of σ give ``erf(1/(√2·σ))/2`` per unit step rather than ``1/(√(2π)·σ)``: inverted here, which
    turns a 60 % overestimate of an in-focus edge's σ (and two more iterations) into ~3 %."""
    b = drop.blob
    measured = blobs.edge_sigma_px(contrast[b.y0:b.y1, b.x0:b.x1], drop.mask, drop.peak)
    if not np.isfinite(measured):
        return 1.0
    total = _central_difference_sigma(float(measured))
    return float(np.clip(np.sqrt(max(total**2 - smoothing_px**2 - 1.0 / 12.0, 0.0)), 0.3, 20.0))


def _central_difference_sigma(measured_px: float) -> float:
    """The σ of an erfc edge whose central-difference slope reads as σ = ``measured_px``: the root
    of erf(1/(√2·σ)) = c, c = 2/(√(2π)·measured), by Newton's method on x = 1/(√2·σ)."""
    c = 2.0 / (math.sqrt(2.0 * math.pi) * max(measured_px, 1e-6))
    if c >= 1.0:  # steeper than a step across two pixels can read: the edge is sharp
        return 0.0
    x = c * math.sqrt(math.pi) / 2.0  # erf(x) ≈ 2x/√π for small x: the start
    for _ in range(20):  # erf is concave for x > 0, so Newton from below never overshoots
        dx = (math.erf(x) - c) / (2.0 / math.sqrt(math.pi) * math.exp(-x * x))
        x -= dx
        if abs(dx) < 1e-12:
            break
    return 1.0 / (math.sqrt(2.0) * x)


def _masked_out(neighbours: np.ndarray, grow_px: int) -> np.ndarray:
    """The other blobs grown by ``grow_px``: pixels left out of the window."""
    if not neighbours.any():
        return neighbours
    k = np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8)
    return cv2.dilate(neighbours.astype(np.uint8), k).astype(bool)


class WeightedDetectorSettings(PaperDetectorSettings):
    weight_fraction: float = Field(
        0.1, ge=0, lt=1,
        description="Pixels weigh their contrast above this fraction of the droplet's peak, over "
                    "the connected region at that level holding the droplet ('centroid' is not "
                    "used).")
    neighbour_margin_px: int = Field(
        4, ge=0,
        description="Pixels within this distance of another blob (nozzle, satellite) are left "
                    "out of the weights, pixels.")


class WeightedDetector(PaperDetector):
    """The paper detector with an intensity-weighted centroid of the whole droplet."""

    name = "weighted"

    def __init__(self, settings: WeightedDetectorSettings | None = None, context=None) -> None:
        super().__init__(settings or WeightedDetectorSettings(), context)

    def detect(self, image, views, polarity):
        from .per_view import detect_each_view
        return detect_each_view(self.detect_view, image, views, polarity, self.name)

    def _centre(self, corrected, region, threshold, peak, neighbours):
        s = self.settings
        low = s.weight_fraction * peak
        out = _masked_out(neighbours(), s.neighbour_margin_px) & ~region
        ys, xs = np.nonzero(region)
        window = blobs.region_at((corrected > low) & ~out, (int(xs[0]), int(ys[0])))
        if not window.any():  # cannot happen (the cut is above `low`), but never raise
            window = region
        u, v = blobs.centroid(corrected, window | region, low, "weighted")
        if not (np.isfinite(u) and np.isfinite(v)):
            u, v = blobs.centroid(corrected, region, threshold, "area")
            return u, v, "no positive weight around the droplet; the 50 % cut centroid is given"
        return u, v, ""


class FitDetectorSettings(PaperDetectorSettings):
    fit_window_sigma: float = Field(
        4.0, gt=0,
        description="The fit window reaches this many edge sigmas (at least 3 px) beyond the "
                    "droplet's radius: the whole blurred edge, which carries the position.")
    neighbour_margin_px: int = Field(
        4, ge=0,
        description="Pixels within this distance (plus twice the droplet's edge sigma, for the "
                    "blurred skirts) of another blob (nozzle, satellite) are left out of the "
                    "fit, pixels.")
    noise_floor_grey: float = Field(
        7.0, gt=0,
        description="Each pixel's noise variance is taken ∝ max(grey − black_level_grey, 0) + "
                    "this: the read noise and quantisation in grey levels of shot-noise variance, "
                    "σ_read²/gain + 1/12 (the input's own scale: ×257 for 16-bit). Only its ratio "
                    "to the signal matters, and weakly; the default is the simulated camera's "
                    "(12 e⁻ read noise at 39 e⁻ per grey level).")
    black_level_grey: float = Field(
        2.0, ge=0,
        description="Grey level of no light (the camera's offset; the input's own scale): the "
                    "droplet's contrast scales with the light above it, so the ground's shading "
                    "is applied to the droplet without it. Wrong by 2 grey levels, it biases a "
                    "blurred front-lit droplet by ~0.004 px. The default is the simulated "
                    "camera's; take a real one's from a dark frame.")
    tolerance_px: float = Field(
        1e-4, gt=0,
        description="The fit has converged when a Gauss–Newton step moves the centre by less "
                    "than this, pixels (≪ the centre's noise, ~0.002 px at best).")
    max_shift_px: float = Field(
        2.0, gt=0,
        description="The fit counts as converged only if its centre is within this distance of "
                    "the paper centroid it started from, pixels.")
    max_evaluations: int = Field(
        50, ge=1, description="Most model evaluations of the fit (the start takes one, each "
                              "iteration one, and one more per halving of its step; 4–6 in all "
                              "is usual).")


class FitDetector(PaperDetector):
    """The paper detector with a maximum-likelihood blurred-disk fit to the raw pixels for the
    centre (:func:`.disk_fit.fit_disk`)."""

    name = "fit"

    def __init__(self, settings: FitDetectorSettings | None = None, context=None) -> None:
        super().__init__(settings or FitDetectorSettings(), context)

    def detect(self, image, views, polarity):
        from .per_view import detect_each_view
        return detect_each_view(self.detect_view, image, views, polarity, self.name)

    def detect_view(self, image, view, polarity):
        # The fit is written in the raw pixels, which paper's pipeline does not hand to its last
        # step; a pass bound to this frame carries them there and leaves the detector stateless.
        return _FitPass(self.settings, image, polarity, self.context).detect_view(image, view,
                                                                                  polarity)


class _FitPass(PaperDetector):
    """One view of :class:`FitDetector`: paper's pipeline, whose refinement also fits the disk
    to the raw frame ``image``."""

    def __init__(self, settings: FitDetectorSettings, image: np.ndarray,
                 polarity: Polarity, context=None) -> None:
        super().__init__(settings, context)
        self._image = image
        self._dark = Polarity(polarity) is Polarity.DARK
        self._excluded: tuple[np.ndarray, tuple[int, int]] | None = None

    def _not_droplet(self, mask, origin):
        self._excluded = (mask, origin)

    def _refine(self, view, contrast, bg, labels, drop, others, satellites, x_off, y_off):
        res = super()._refine(view, contrast, bg, labels, drop, others, satellites, x_off, y_off)
        if res.status not in (DetectStatus.OK, DetectStatus.EDGE):
            return res
        u, v, sigma, failure = self._fit(view, contrast, bg, labels, drop, others,
                                         res.u_px - x_off, res.v_px - y_off, res.diameter_px / 2)
        if failure:
            failure += "; the paper centroid is given"
            if res.status is DetectStatus.EDGE:
                return dataclasses.replace(res, message="; ".join(t for t in (res.message,
                                                                             failure) if t))
            return dataclasses.replace(res, status=DetectStatus.ERROR, message=failure)
        return dataclasses.replace(res, u_px=x_off + u, v_px=y_off + v, sigma_px=sigma)

    def _fit(self, view: ViewRect, contrast: np.ndarray, bg: np.ndarray, labels: np.ndarray,
             drop, others, u0: float, v0: float, r0: float) -> tuple[float, float, float, str]:
        """The ML centre ``(u, v)`` in view pixels and its standard error, started from paper's
        centroid ``(u0, v0)`` and cut radius ``r0``; or paper's centroid and a failure message.
        ``bg`` is the view's smooth background: its shape is the light's shading S."""
        s = self.settings
        h, w = contrast.shape
        sigma0 = _edge_sigma(contrast, drop, s.sigma_px)
        # The cut at half the peak of a blurred disk lies inside its edge by ≈ σ²/2R (the
        # curvature), σ here the blur of the filtered contrast the cut was made in.
        r0 = r0 + (sigma0**2 + s.sigma_px**2 + 1.0 / 12.0) / (2.0 * max(r0, 1.0))
        reach = r0 + max(s.fit_window_sigma * sigma0, 3.0)
        xa, xb = max(0, int(np.floor(u0 - reach))), min(w, int(np.ceil(u0 + reach)) + 1)
        ya, yb = max(0, int(np.floor(v0 - reach))), min(h, int(np.ceil(v0 + reach)) + 1)
        gy, gx = np.mgrid[ya:yb, xa:xb]
        box = (slice(ya, yb), slice(xa, xb))
        near = (labels[box] > 0) & (labels[box] != drop.blob.label)
        for r in others:  # loop over the other regions (a satellite cut out of the same blob)
            near |= r.in_view((h, w))[box]
        use = (np.hypot(gx - u0, gy - v0) <= reach) & ~_masked_out(
            near, s.neighbour_margin_px + int(np.ceil(2.0 * sigma0)))
        if self._excluded is not None:  # its ligament and lensing spot: its own, so no margin
            mask, (oy, ox) = self._excluded  # beyond their blur
            full = np.zeros((h, w), bool)
            full[oy:oy + mask.shape[0], ox:ox + mask.shape[1]] = mask
            use &= ~_masked_out(full[box], int(np.ceil(2.0 * sigma0)) + 1)
        if use.sum() < 12:
            return u0, v0, float("nan"), "too few pixels to fit"
        crop, _, _ = blobs.crop_view(np.asarray(self._image), view)
        raw = blobs.to_float(crop[box])
        light = np.asarray(bg[box], dtype=np.float64) - s.black_level_grey
        ref = float(light[min(max(int(round(v0)) - ya, 0), yb - ya - 1),
                          min(max(int(round(u0)) - xa, 0), xb - xa - 1)])
        if not ref > 0:
            return u0, v0, float("nan"), "no light at the droplet (background ≤ black level)"
        try:
            fit = disk_fit.fit_disk(raw, use, np.maximum(light / ref, 1e-3),
                                    (u0 - xa, v0 - ya, r0, sigma0),
                                    black_grey=s.black_level_grey, floor_grey=s.noise_floor_grey,
                                    tolerance_px=s.tolerance_px,
                                    max_evaluations=s.max_evaluations)
        except (np.linalg.LinAlgError, ValueError) as exc:
            return u0, v0, float("nan"), f"fit failed: {type(exc).__name__}: {exc}"
        if not fit.converged:
            return u0, v0, float("nan"), f"fit did not converge ({fit.message})"
        u, v = xa + fit.x_px, ya + fit.y_px
        shift = float(np.hypot(u - u0, v - v0))
        dark = self._dark
        sane = (np.isfinite([u, v, fit.radius_px, fit.sigma_px, fit.sweep_px,
                             fit.contrast]).all()
                and fit.radius_px > 0 and shift <= s.max_shift_px
                and ((-1.0 < fit.contrast < 0.0) if dark else fit.contrast > 0.0))
        if not sane:
            return u0, v0, float("nan"), (
                f"fit converged to no sane disk (centre moved {shift:.2f} px, "
                f"R {fit.radius_px:.1f}, σ {fit.sigma_px:.2f}, sweep {fit.sweep_px:.2f}, "
                f"contrast {fit.contrast:.2f})")
        return u, v, fit.sigma_centre_px, ""


@hookimpl
def dropwatch_detectors():
    yield Registration(
        "weighted", WeightedDetector, WeightedDetectorSettings,
        "The paper detector with an intensity-weighted centroid of the whole droplet.")
    yield Registration(
        "fit", FitDetector, FitDetectorSettings,
        "The paper detector with a maximum-likelihood blurred-disk fit to the raw pixels for the "
        "centre.")

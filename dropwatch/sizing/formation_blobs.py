"""The blobs of one view for drop formation: the background, the regions that stand out of it,
each one's integrated contrast (its area, whatever its blur) and the thread joining a droplet
to the nozzle. Pure functions of arrays; scipy.ndimage does the labelling.

Background: the view's grey level without droplets, a quadratic in (u, v) fitted robustly to
the view's pixels (vignetting is quadratic in the radius; the mirror's reflectance a constant
factor of the view), and the droplets measured relative to it. A constant background would
not do: the integrated contrast of a 6 px satellite sums ~900 pixels of its blur's reach,
and a vignetting slope of 0.1 grey/px over 30 px is ~3 grey there, ~20 px² of false area.

Blur invariance: a blob's image is its coverage (0..1) convolved with a normalised point-spread
function, times the contrast; its sum over the blur's reach is the coverage's sum, the blob's
area in px², whatever the blur. Each pixel near several blobs counts for the nearest one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dropwatch.types import Polarity

MIN_AREA_PX = 3  # a smaller region above the threshold is noise, not a droplet
DETECT_FRACTION = 0.25  # of the main droplet's contrast: see find_blobs
BACKGROUND_STEP_PX = 4  # the background fit samples every 4th pixel each way
BACKGROUND_CLIP_SIGMA = 4.0  # pixels further than this from the fit are droplets, not ground
THREAD_LEVEL = 0.5  # of the main droplet's contrast: where a thread's or droplet's edge is
RING_PX = 10  # the ring beyond a blob's reach that gives its local background level


@dataclass(frozen=True)
class Blob:
    """One region of a view above the threshold: its label in :attr:`ViewBlobs.labels`, its
    pixel count above the threshold, the contrast-weighted centre (u, v; full-frame px), its
    integrated contrast as an area (px², blur-invariant) with that area's noise σ (px²), and
    whether it touches the view's border (then part of it is outside and its area is low)."""

    label: int
    pixels: int
    u_px: float
    v_px: float
    area_px2: float
    area_sigma_px2: float
    at_border: bool


@dataclass(frozen=True)
class ViewBlobs:
    """The blobs of one view: ``signal`` its :func:`relative_signal` (the view's rectangle),
    ``labels`` its regions above ``threshold`` (a fraction of the main droplet's ``contrast``),
    ``origin`` the rectangle's (x, y) in the frame,
    ``noise`` the signal's robust σ."""

    signal: np.ndarray
    labels: np.ndarray
    contrast: float
    threshold: float
    origin: tuple[int, int]
    noise: float
    blobs: tuple[Blob, ...]
    owner: np.ndarray | None = None  # each pixel's blob within its reach (0: none)
    background: np.ndarray | None = None  # the view's fitted background, grey levels

    def label_at(self, u_px: float, v_px: float, reach_px: int = 2) -> int:
        """The label at a full-frame pixel, or the commonest one within ``reach_px`` of it
        (0: none there)."""
        c, r = int(round(u_px)) - self.origin[0], int(round(v_px)) - self.origin[1]
        h, w = self.labels.shape
        box = self.labels[max(r - reach_px, 0):max(min(r + reach_px + 1, h), 0),
                          max(c - reach_px, 0):max(min(c + reach_px + 1, w), 0)]
        found = box[box > 0]
        return int(np.bincount(found).argmax()) if found.size else 0


def background(patch: np.ndarray) -> tuple[np.ndarray, float]:
    """A quadratic background fitted to ``patch`` (2-D float) by iterated clipping of what lies
    BACKGROUND_CLIP_SIGMA robust σ from it (droplets, the capillary), and that σ."""
    h, w = patch.shape
    ys, xs = np.mgrid[0:h:BACKGROUND_STEP_PX, 0:w:BACKGROUND_STEP_PX]
    z = patch[ys, xs].ravel()
    u, v = xs.ravel() / max(w, 1), ys.ravel() / max(h, 1)
    design = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=1)
    keep = np.ones(z.size, bool)
    coef = np.zeros(6)
    sigma = 0.0
    for _ in range(4):
        a = design[keep]
        coef = np.linalg.solve(a.T @ a, a.T @ z[keep])  # the normal equations: 6×6
        resid = z - design @ coef
        sigma = 1.4826 * float(np.median(np.abs(resid[keep] - np.median(resid[keep]))))
        new = np.abs(resid) <= BACKGROUND_CLIP_SIGMA * max(sigma, 1e-9 * max(abs(coef[0]), 1))
        if new.sum() < 12 or np.array_equal(new, keep):
            break
        keep = new
    yy, xx = np.mgrid[0:h, 0:w]
    uu, vv = xx / max(w, 1), yy / max(h, 1)
    fit = (coef[0] + coef[1] * uu + coef[2] * vv + coef[3] * uu * uu + coef[4] * uu * vv
           + coef[5] * vv * vv)
    return fit, sigma


def relative_signal(patch: np.ndarray,
                    polarity: Polarity) -> tuple[np.ndarray, float, np.ndarray]:
    """The view's droplets as fractions of its local background (positive whatever the
    polarity: a shadow's depth, a bright droplet's gain), that signal's robust noise σ, and
    the background (grey levels of ``patch``).

    Relative, because a droplet's contrast scales with the light where it is: a backlit
    shadow blocks a fraction of the backlight, and vignetting dims the backlight by 1.5 %
    between a droplet and its satellite 60 px above it, which a contrast in grey levels would
    read as 1.5 % less satellite area."""
    fit, noise = background(patch)
    floor = 1e-6 * max(float(np.abs(fit).max()), 1e-12)
    fit = np.maximum(fit, floor)
    sign = -1.0 if Polarity(polarity) is Polarity.DARK else 1.0
    return sign * (patch - fit) / fit, noise / float(np.median(fit)), fit


def find_blobs(signal: np.ndarray, noise: float, rect, contrast: float, reach_px: int, *,
               fraction: float = DETECT_FRACTION, background=None) -> ViewBlobs:
    """The blobs of the view ``rect`` (a ViewRect) from its :func:`relative_signal`: the
    regions of the signal, smoothed over 3×3 px, above ``fraction`` of the main droplet's
    ``contrast`` (in the signal's units, > 0), of MIN_AREA_PX pixels or more; each one's area
    integrated over the pixels within ``reach_px`` (the blur's reach) that are nearer it than
    any other. ``background``: the grey levels the signal is relative to, kept for painting.

    The threshold is a quarter, not half, of the main droplet's contrast: a 6 px satellite
    blurred by σ = 3 px (the defocused mirror view) peaks at 39 % of the contrast and would be
    lost at half."""
    from scipy import ndimage

    threshold = fraction * contrast
    labels, n = ndimage.label(ndimage.uniform_filter(signal, 3) > threshold)
    counts = np.bincount(labels.ravel(), minlength=n + 1)
    small = np.flatnonzero(counts < MIN_AREA_PX)
    small = small[small > 0]
    if small.size:
        labels[np.isin(labels, small)] = 0
    blobs, owner = [], np.zeros_like(labels)
    if labels.any():
        distance, (iy, ix) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
        owner = np.where(distance <= reach_px, labels[iy, ix], 0)
        blobs = _measure(signal, labels, owner, contrast, noise, rect, reach_px)
    return ViewBlobs(signal, labels, contrast, threshold, (rect.x_px, rect.y_px), noise,
                     tuple(blobs), owner, background)


def _measure(signal, labels, owner, contrast, noise, rect, reach_px) -> list[Blob]:
    from scipy import ndimage

    h, w = labels.shape
    n = int(labels.max()) + 1
    ids = [int(k) for k in np.flatnonzero(np.bincount(labels.ravel(), minlength=n)) if k > 0]
    yy, xx = np.mgrid[0:h, 0:w]
    weight = np.clip(signal, 0.0, None).ravel()
    own, lab = owner.ravel(), labels.ravel()

    def per_label(keys, values=None):
        return np.bincount(keys, weights=values, minlength=n)[ids]

    sums, counts = per_label(own, signal.ravel()), per_label(own)
    # The centre from the blob's own pixels: its reach is lopsided beside a neighbour, and the
    # clipped noise over it would pull the centre away from the neighbour (0.6 px, measured).
    wsum = per_label(lab, weight)
    usum, vsum = per_label(lab, weight * xx.ravel()), per_label(lab, weight * yy.ravel())
    above = per_label(lab)
    slices = ndimage.find_objects(labels)
    free = owner == 0
    out = []
    for k, label in enumerate(ids):
        box = slices[label - 1]
        border = box[0].start == 0 or box[1].start == 0 or box[0].stop == h or box[1].stop == w
        level = _local_level(signal, free, box, reach_px)
        out.append(Blob(label, int(above[k]), float(usum[k] / wsum[k]) + rect.x_px,
                        float(vsum[k] / wsum[k]) + rect.y_px,
                        float((sums[k] - level * counts[k]) / contrast),
                        float(noise * math.sqrt(counts[k]) / contrast), bool(border)))
    return out


def _local_level(signal, free, box, reach_px: int) -> float:
    """What is left of the background around a blob: the mean signal of the pixels just
    beyond its reach that no blob owns (0 when there are too few). The quadratic background
    is fitted to the whole view; over a satellite's ~900 pixels of reach, 0.1 % of it left
    over would be 1 px², 3 % of a 6 px satellite's area."""
    pad = reach_px + RING_PX
    h, w = signal.shape
    rows = slice(max(box[0].start - pad, 0), min(box[0].stop + pad, h))
    cols = slice(max(box[1].start - pad, 0), min(box[1].stop + pad, w))
    ring = signal[rows, cols][free[rows, cols]]
    return float(ring.mean()) if ring.size >= 16 else 0.0


def thread_px(vb: ViewBlobs, start_uv, toward_uv, step_px: float = 0.25,
              level: float = THREAD_LEVEL) -> float:
    """How far (px) the signal stays above ``level`` of the main droplet's contrast walking
    from ``start_uv`` (full-frame px, inside a blob) straight toward ``toward_uv``: the length
    of a thread (a ligament) and the droplet it hangs from, up to ``toward_uv`` at most.

    The signal is sampled bilinearly (not smoothed) and the crossing interpolated: a sharp
    edge's half-contrast point is the edge itself (within σ²/2r of a blurred disk's), where
    the smoothed quarter-contrast blobs reach ~0.75 px beyond it."""
    from scipy import ndimage

    a = np.asarray(start_uv, dtype=float) - vb.origin
    b = np.asarray(toward_uv, dtype=float) - vb.origin
    length = float(np.hypot(*(b - a)))
    if length == 0:
        return 0.0
    s = np.arange(0.0, length + step_px / 2, step_px)
    pts = a[None, :] + (b - a)[None, :] * (s / length)[:, None]
    values = ndimage.map_coordinates(vb.signal, [pts[:, 1], pts[:, 0]], order=1, cval=0.0)
    cut = level * vb.contrast
    below = np.flatnonzero(values < cut)
    if below.size == 0:
        return length
    k = int(below[0])
    if k == 0:
        return 0.0
    f = (values[k - 1] - cut) / (values[k - 1] - values[k])
    return float(s[k - 1] + f * (s[k] - s[k - 1]))

"""Pure image functions the droplet detectors share: background, noise, contrast, blobs, centroid.

Everything here is a function of arrays and numbers only (no settings objects, no plugin types),
so the paper detector, the Hough baseline and a future tracking detector can use the same steps.
Images are 2-D; coordinates follow OpenCV: ``x`` (column) to the right, ``y`` (row) down, pixel
centres at integer coordinates. No Python loop runs over pixels: loops, where any, run over blobs.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from dropwatch.api import ViewRect

MAD_TO_SIGMA = 1.4826  # sigma of a normal distribution per median absolute deviation


def crop_view(image: np.ndarray, view: ViewRect) -> tuple[np.ndarray, int, int]:
    """The part of ``view`` inside ``image`` (a numpy view, not a copy) and its top-left corner in
    full-frame pixels."""
    h, w = image.shape[:2]
    x0, y0 = min(max(view.x_px, 0), w), min(max(view.y_px, 0), h)
    x1, y1 = min(max(view.x_px + view.w_px, x0), w), min(max(view.y_px + view.h_px, y0), h)
    return image[y0:y1, x0:x1], x0, y0


def to_float(image: np.ndarray) -> np.ndarray:
    """A float32 copy of a 2-D grey image of any numeric dtype (colour is averaged to grey; NaN and
    infinities become 0). The input is never written to."""
    a = np.asarray(image)
    if a.ndim == 3:
        a = a.mean(axis=2)
    out = a.astype(np.float32, copy=True)
    if out.dtype.kind == "f" and not np.isfinite(out).all():
        np.nan_to_num(out, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    return out


@functools.lru_cache(maxsize=32)
def _design(h: int, w: int, bh: int, bw: int, degree: int):
    """Design matrix of the background fit over the block centres, and the full-grid Vandermonde
    factors, for one view size (cached: every frame of a rig has the same views)."""
    xs = ((np.arange(bw) + 0.5) * (w / bw) - 0.5) / max(w - 1, 1) * 2 - 1
    ys = ((np.arange(bh) + 0.5) * (h / bh) - 0.5) / max(h - 1, 1) * 2 - 1
    gx, gy = (g.ravel() for g in np.meshgrid(xs, ys))
    powers = [(i, j) for i in range(degree + 1) for j in range(degree + 1 - i)]
    a = np.stack([gx**i * gy**j for i, j in powers], axis=1)
    xf = np.arange(w) / max(w - 1, 1) * 2 - 1
    yf = np.arange(h) / max(h - 1, 1) * 2 - 1
    vx = np.stack([xf**i for i in range(degree + 1)], axis=1)
    vy = np.stack([yf**j for j in range(degree + 1)], axis=1)
    for m in (a, vx, vy):
        m.setflags(write=False)
    return a, vx, vy, powers


def estimate_background(
    image: np.ndarray,
    block_px: int = 8,
    degree: int = 4,
    clip_sigma: float = 2.5,
    iterations: int = 6,
) -> np.ndarray:
    """Smooth background of one view, robust to the blobs in front of it.

    The view is averaged over ``block_px`` blocks, and a 2-D polynomial of ``degree`` (in
    coordinates scaled to [-1, 1]) is fitted to the block means by least squares, up to
    ``iterations`` times, each time leaving out the blocks more than ``clip_sigma`` robust standard
    deviations from the last fit (the droplet, satellites and nozzle, which a smooth surface cannot
    follow). The result follows smooth vignetting and the view's overall level (such as a mirror's
    lower reflectance), but not a step inside the view. Returns a float32 array of the view's
    shape.
    """
    img = np.asarray(image, dtype=np.float32)
    h, w = img.shape
    if h == 0 or w == 0:
        return np.zeros((h, w), np.float32)
    block = max(1, int(block_px))
    bw, bh = max(1, w // block), max(1, h // block)
    small = cv2.resize(img, (bw, bh), interpolation=cv2.INTER_AREA)
    deg = int(max(0, min(degree, min(bw, bh) // 3)))  # few blocks: fewer terms
    a, vx, vy, powers = _design(h, w, bh, bw, deg)
    z = small.ravel().astype(np.float64)
    # start from the blocks near the median level: the nozzle and droplet are far off it
    med = float(np.median(z))
    spread = MAD_TO_SIGMA * float(np.median(np.abs(z - med)))
    keep = np.abs(z - med) <= max(3.0 * spread, 1e-6 * (abs(med) + 1.0))
    if keep.sum() < a.shape[1] * 2:
        keep = np.ones(z.size, bool)
    coef = np.zeros(a.shape[1])
    coef[0] = med
    for _ in range(max(1, iterations)):
        if keep.sum() < a.shape[1] * 2:
            break
        ak = a[keep]
        coef = np.linalg.solve(ak.T @ ak + 1e-9 * np.eye(a.shape[1]), ak.T @ z[keep])
        res = z - a @ coef
        rk = res[keep]
        sigma = MAD_TO_SIGMA * float(np.median(np.abs(rk - np.median(rk))))
        new_keep = np.abs(res) <= clip_sigma * max(sigma, 1e-6 * (abs(coef[0]) + 1.0))
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    c = np.zeros((deg + 1, deg + 1))
    for k, (i, j) in enumerate(powers):
        c[j, i] = coef[k]
    return (vy @ c @ vx.T).astype(np.float32)  # the full grid as Vy·C·Vxᵀ


def noise_sigma(image: np.ndarray) -> float:
    """Robust standard deviation of the pixel noise, from neighbouring-pixel differences along rows
    (smooth shading and the few edge pixels of blobs hardly move the median). 0 for a view of
    fewer than two columns or a noiseless one."""
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2 or img.shape[1] < 2 or img.size < 4:
        return 0.0
    d = np.abs(np.diff(img[::4], axis=1))  # every fourth row is plenty
    return float(MAD_TO_SIGMA * np.median(d) / np.sqrt(2.0))


def signed_contrast(
    image: np.ndarray, background: np.ndarray, dark: bool, normalize: bool = True
) -> np.ndarray:
    """Contrast of the image against its background, positive where a droplet is.

    ``dark``: the droplet is darker than the ground (backlit), so contrast = background − image;
    else image − background. ``normalize`` divides by the local background level and scales back
    by the view's median background, so the result stays in grey levels but a multiplicative
    shading (vignetting, the mirror's reflectance) no longer tilts a blob; the background is
    floored at a tenth of its median (and at 1 grey level) so a black ground does not blow up.
    """
    img = np.asarray(image, dtype=np.float32)
    bg = np.asarray(background, dtype=np.float32)
    c = bg - img if dark else img - bg
    if normalize and bg.size:
        ref = float(np.median(bg[::8, ::8]))
        floor = max(0.1 * abs(ref), 1.0)
        if ref > floor:
            c = c * (ref / np.maximum(bg, floor))
    return c.astype(np.float32, copy=False)


def smooth(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian filter (borders replicated); the image itself if ``sigma_px`` <= 0."""
    img = np.asarray(image, dtype=np.float32)
    if sigma_px <= 0 or img.size == 0:
        return img
    return cv2.GaussianBlur(img, (0, 0), sigmaX=float(sigma_px), sigmaY=float(sigma_px),
                            borderType=cv2.BORDER_REPLICATE)


def contrast_image(
    view_image: np.ndarray,
    dark: bool,
    sigma_px: float,
    normalize: bool = True,
    block_px: int = 8,
    degree: int = 4,
) -> tuple[np.ndarray, np.ndarray, float]:
    """The first steps of every detector, on one view: float copy → robust background → signed
    contrast (positive where the droplet is) → Gaussian filter. Returns ``(contrast, background,
    noise)``: the filtered contrast (float32, grey levels), the background fit and the robust
    pixel noise sigma of the raw view."""
    f = to_float(view_image)
    bg = estimate_background(f, block_px, degree)
    contrast = smooth(signed_contrast(f, bg, dark, normalize), sigma_px)
    return contrast, bg, noise_sigma(f)


def grey_at(background: np.ndarray, x: int, y: int, value: float, normalize: bool) -> float:
    """A contrast ``value`` of :func:`signed_contrast` at pixel ``(x, y)`` in plain grey levels of
    the local background (undoes the normalization; the value itself when not normalized)."""
    if not normalize:
        return float(value)
    ref = float(np.median(background[::8, ::8]))
    floor = max(0.1 * abs(ref), 1.0)
    if ref <= floor:
        return float(value)
    return float(value * max(float(background[y, x]), floor) / ref)


@dataclass(frozen=True)
class Blob:
    """One connected region of a thresholded image, in the coordinates of that image."""

    label: int
    x0: int  # bounding box, inclusive-exclusive
    y0: int
    x1: int
    y1: int
    area_px: int
    peak: float  # highest value inside
    peak_xy: tuple[int, int]
    touches: frozenset[str]  # borders of the image it touches: "top", "bottom", "left", "right"

    @property
    def equivalent_diameter_px(self) -> float:
        return float(2.0 * np.sqrt(self.area_px / np.pi))


def find_blobs(values: np.ndarray, threshold: float, min_area_px: int = 1,
               max_blobs: int = 64) -> tuple[list[Blob], np.ndarray]:
    """Connected regions (8-connected) of ``values > threshold`` with at least ``min_area_px``
    pixels, largest first, at most ``max_blobs``; and the label image (0 = none)."""
    v = np.asarray(values, dtype=np.float32)
    if v.size == 0:
        return [], np.zeros(v.shape, np.int32)
    mask = (v > threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    h, w = v.shape
    order = [i for i in np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1
             if stats[i, cv2.CC_STAT_AREA] >= min_area_px][:max_blobs]
    blobs = []
    for i in order:  # a loop over blobs, not pixels
        x0, y0 = int(stats[i, cv2.CC_STAT_LEFT]), int(stats[i, cv2.CC_STAT_TOP])
        x1, y1 = x0 + int(stats[i, cv2.CC_STAT_WIDTH]), y0 + int(stats[i, cv2.CC_STAT_HEIGHT])
        sub = np.where(labels[y0:y1, x0:x1] == i, v[y0:y1, x0:x1], -np.inf)
        py, px = np.unravel_index(int(np.argmax(sub)), sub.shape)
        touches = frozenset(name for name, hit in
                            (("top", y0 == 0), ("bottom", y1 == h), ("left", x0 == 0),
                             ("right", x1 == w)) if hit)
        blobs.append(Blob(int(i), x0, y0, x1, y1, int(stats[i, cv2.CC_STAT_AREA]),
                          float(sub[py, px]), (x0 + int(px), y0 + int(py)), touches))
    return blobs, labels


def fit_plane(values: np.ndarray, mask: np.ndarray) -> tuple[float, float, float] | None:
    """Least-squares plane ``a + b·x + c·y`` through ``values`` where ``mask`` is true (x, y in
    the array's own pixel coordinates); None if the mask has too few or too collinear pixels."""
    ys, xs = np.nonzero(mask)
    if xs.size < 12 or np.ptp(xs) < 3 or np.ptp(ys) < 3:
        return None
    a = np.stack([np.ones(xs.size), xs, ys], axis=1).astype(np.float64)
    coef, *_ = np.linalg.lstsq(a, values[ys, xs].astype(np.float64), rcond=None)
    return float(coef[0]), float(coef[1]), float(coef[2])


def plane(shape: tuple[int, int], coef: tuple[float, float, float]) -> np.ndarray:
    """The plane ``a + b·x + c·y`` evaluated over an array of ``shape``."""
    h, w = shape
    a, b, c = coef
    return (a + b * np.arange(w, dtype=np.float32)[None, :]
            + c * np.arange(h, dtype=np.float32)[:, None]).astype(np.float32)


def region_at(mask: np.ndarray, seed_xy: tuple[int, int]) -> np.ndarray:
    """The 8-connected region of a boolean ``mask`` containing ``seed_xy`` (all false if the seed is
    outside the mask)."""
    m = np.asarray(mask, dtype=np.uint8)
    x, y = seed_xy
    if not (0 <= y < m.shape[0] and 0 <= x < m.shape[1]) or not m[y, x]:
        return np.zeros(m.shape, bool)
    _, labels = cv2.connectedComponents(m, connectivity=8, ltype=cv2.CV_32S)
    return labels == labels[y, x]


def centroid(values: np.ndarray, region: np.ndarray, threshold: float,
             mode: str = "area") -> tuple[float, float]:
    """Subpixel centre ``(x, y)`` of the cross-section of ``values`` at ``threshold`` whose
    pixels are ``region`` (array pixel coordinates); NaN for an empty region.

    ``mode``:

    * ``"area"``: centroid of the cross-section itself, each pixel weighted by the fraction of it
      inside the threshold contour (:func:`coverage`); the subpixel form of the binary centroid,
      and like it blind to a tilt of the blob's top (vignetting that normalizing does not remove);
    * ``"weighted"``: each pixel of the region weighs ``values − threshold`` (centre of mass of
      the intensity above the cross-section);
    * ``"binary"``: every pixel of the region weighs 1 (moves in whole-pixel steps of its edge).
    """
    if mode == "area":
        cov = coverage(values, region, threshold)
        ys, xs = np.nonzero(cov)
        wts = cov[ys, xs].astype(np.float64)
    else:
        ys, xs = np.nonzero(region)
        wts = (np.maximum(values[ys, xs].astype(np.float64) - threshold, 0.0)
               if mode == "weighted" else np.ones(xs.size))
    total = wts.sum()
    if xs.size == 0 or total <= 0:
        return float("nan"), float("nan")
    return float((wts * xs).sum() / total), float((wts * ys).sum() / total)


def coverage(values: np.ndarray, region: np.ndarray, threshold: float) -> np.ndarray:
    """Subpixel cross-section of ``values`` at ``threshold`` around ``region``: for each pixel the
    fraction of its square where the linearly interpolated values exceed the threshold,
    ``clip(0.5 + (value − threshold) / |gradient|, 0, 1)``, over the region grown by one pixel
    (so pixels just outside it that the contour crosses count their part); 0 elsewhere."""
    v = np.asarray(values, dtype=np.float32)
    gy, gx = np.gradient(v)
    grad = np.maximum(np.hypot(gx, gy), 1e-6)
    cov = np.clip(0.5 + (v - np.float32(threshold)) / grad, 0.0, 1.0)
    grown = cv2.dilate(np.asarray(region, dtype=np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return np.where(grown, cov, 0.0).astype(np.float32)


def edge_sigma_px(values: np.ndarray, region: np.ndarray, peak: float) -> float:
    """The blur of a blob's edge, as the sigma of a Gaussian-blurred step of height ``peak``
    with the gradient found where the cut contour at ``peak / 2`` crosses pixels (those only
    partly inside, by :func:`coverage`): ``peak / (√(2π)·|∇|)``. NaN when there is no edge."""
    v = np.asarray(values, dtype=np.float32)
    cov = coverage(v, region, 0.5 * peak)
    rim = (cov > 0.05) & (cov < 0.95)
    if not rim.any():
        return float("nan")
    gy, gx = np.gradient(v)
    g = float(np.median(np.hypot(gx, gy)[rim]))
    return float(peak / (np.sqrt(2 * np.pi) * g)) if g > 0 else float("nan")


def skirt_bias_px(gap_px: float, sigma_px: float, neighbour_peak: float, peak: float) -> float:
    """How far a neighbour's blurred skirt can pull a blob's cut centroid, pixels (an upper
    estimate): the neighbour's edge, ``gap_px`` beyond the blob's cut contour and as blurred
    (``sigma_px``), adds ``neighbour_peak·½·erfc(gap/(√2·σ))`` there; over the blob's edge slope
    ``peak/(√(2π)·σ)`` that moves the near side of the contour out, and the centroid by half."""
    if not (sigma_px > 0 and peak > 0):
        return float("inf")
    lift = max(neighbour_peak, 0.0) * 0.5 * math.erfc(max(gap_px, 0.0) / (math.sqrt(2) * sigma_px))
    return 0.5 * lift * math.sqrt(2 * math.pi) * sigma_px / peak


def shape_of(region: np.ndarray) -> tuple[float, float, float]:
    """``(area_px, equivalent_diameter_px, circularity)`` of a boolean region.

    The area is the pixel count, the equivalent diameter that of the disk of that area, and the
    circularity 4π·area/perimeter² (at most 1). The perimeter is the length of the outer contour
    through the boundary pixel centres (OpenCV, 8-connected), times 0.948 (Kulpa's correction of
    the diagonal steps' overestimate) plus π (the half pixel outside the boundary centres), so a
    digital disk of radius ≥ 4 px comes out at 0.96–1. 0 for an empty region.
    """
    m = np.asarray(region, dtype=np.uint8)
    area = float(m.sum())
    if area == 0:
        return 0.0, 0.0, 0.0
    diameter = float(2.0 * np.sqrt(area / np.pi))
    contours, _ = cv2.findContours(np.pad(m, 1), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    perimeter = sum(0.948 * cv2.arcLength(c, True) + np.pi for c in contours)
    if perimeter <= 0:
        return area, diameter, 0.0
    return area, diameter, float(min(1.0, 4.0 * np.pi * area / perimeter**2))


"""Silhouettes: one view's droplet outline measured from its image patch, corrected for blur.

A droplet's image is a sharp shape blurred by the view's point-spread function, a Gaussian of
σ px (the mirror view is often strongly defocused), and integrated over each pixel. The 50 %
contour of that image is not the shape's edge: it lies inside a disk of radius r by about
σ²/(2r) (exactly: the r₅₀ where ``ncx2.cdf(r²/σ², 2, r₅₀²/σ²) = ½``), 18 % of the diameter at
r = 10 px, σ = 6 px. :func:`measure_silhouette` therefore fits the image itself: an
axis-aligned ellipse (centre, semi-axes) blurred by σ and pixel-integrated, over a background
and a contrast, by a bounded Levenberg–Marquardt fit with an exact Jacobian
(:mod:`dropwatch.sizing.silhouette_fit_model`). σ is estimated from the image, never
assumed. The fitted model is evaluated exactly up to quadrature: the blur of each horizontal
chord is a difference of two Gaussian CDFs, integrated over the pixel's width in closed form,
and the chords are summed over the ellipse's height with the rows' own Gaussian weights.

Per-row widths (what a volume integral needs) are each row's own 50 % crossings, interpolated
to sub-pixel, each corrected by the fitted model's bias at that row (its true chord minus its
own 50 % crossings, measured the same way): exact for an ellipse, and for a droplet that is not
one (a tail, an oscillation) the correction is still the local blur-and-curvature shift.

A patch that cannot be measured returns a :class:`Silhouette` whose ``status`` says why (the
droplet touches the window's border, no contrast, clipped pixels, several blobs, no fit) and
whose numbers are NaN. Pure functions of arrays; a wrong argument (not a 2-D image, a window
under 8 px, a centroid that is not finite) raises a one-line :class:`ValueError`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

import numpy as np

# scipy is imported where it is used: this module is imported by every plugin (dropwatch.api),
# and scipy.ndimage and scipy.optimize add ~0.7 s to its import that most plugins never use.

from dropwatch.sizing.silhouette_fit_model import (SIGMA_MIN_PX, blurred_ellipse,  # noqa: F401
                                       ellipse_and_jacobian, fit_bounded, n_nodes)
from dropwatch.types import Polarity

MIN_WINDOW_PX = 8
NOISE_CONTRAST_RATIO = 6.0  # a droplet fainter than this many noise σ is not measured
CLIPPED_FRACTION = 0.01  # more clipped pixels than this in the fit region: saturated
MIN_BLOB_AREA_PX = 3  # a smaller second blob above half contrast is noise, not a droplet


class SilhouetteStatus(str, enum.Enum):
    """Whether the silhouette was measured, and if not, why."""

    OK = "ok"
    BORDER = "border"  # the droplet (above half contrast) touches the window's border
    NO_CONTRAST = "no_contrast"  # no droplet stands out of the background noise
    SATURATED = "saturated"  # too many pixels at the sensor's top code or at zero
    SEVERAL = "several"  # more than one blob above half contrast
    NO_FIT = "no_fit"  # the blurred-ellipse fit did not converge to a shape inside the window


@dataclass(frozen=True)
class Silhouette:
    """One view's droplet outline. Lengths in px of the image; ``u_px``, ``v_px`` the fitted
    centre in the image's coordinates (pixel centres at integers). ``width_px``/``height_px``
    are the shape's true extents (blur removed), ``blur_px`` the Gaussian σ of the edge,
    ``naive_width_px``/``naive_height_px`` the uncorrected 50 %-contour extents beside them.
    ``row_heights_px`` are pixel rows' heights relative to ``v_px`` (down positive, as v), and
    ``row_widths_px`` the blur-corrected width at each; rows near the poles whose profile never
    reaches half contrast are left out. ``background``/``contrast`` are grey levels of the
    input (contrast > 0 whatever the polarity: the droplet's full step from the background),
    ``noise`` the robust (MAD) σ of the window's border pixels, in grey levels too."""

    status: SilhouetteStatus
    why: str
    u_px: float = math.nan
    v_px: float = math.nan
    width_px: float = math.nan
    height_px: float = math.nan
    blur_px: float = math.nan
    naive_width_px: float = math.nan
    naive_height_px: float = math.nan
    row_heights_px: tuple[float, ...] = ()
    row_widths_px: tuple[float, ...] = ()
    background: float = math.nan
    contrast: float = math.nan
    noise: float = math.nan

    @property
    def ok(self) -> bool:
        return self.status is SilhouetteStatus.OK


def measure_silhouette(image: np.ndarray, u_px: float, v_px: float, polarity: Polarity,
                       window_px: int = 96, contrast_ratio: float | None = None) -> Silhouette:
    """The blur-corrected silhouette of the droplet near (``u_px``, ``v_px``) in a 2-D grey
    ``image`` (uint8, uint16 or float), from a ``window_px`` square around it.

    ``contrast_ratio``, for a dark droplet, holds the fit's contrast at that fraction of the
    background: a droplet blurred until no pixel reaches its full shadow (σ over ~0.4 of its
    radius) lets contrast, size and blur trade against each other, and a sharper view of the
    same droplet, which blocks the same fraction of the light, knows the contrast."""
    img = np.asarray(image)
    if img.ndim != 2 or img.size == 0:
        raise ValueError(f"silhouette: image must be a non-empty 2-D grey array, got shape "
                         f"{img.shape}")
    if not (img.dtype.kind in "uif"):
        raise ValueError(f"silhouette: image must be integer or float, got {img.dtype}")
    if not (math.isfinite(u_px) and math.isfinite(v_px)):
        raise ValueError(f"silhouette: centroid ({u_px}, {v_px}) is not finite")
    if int(window_px) != window_px or window_px < MIN_WINDOW_PX:
        raise ValueError(f"silhouette: window_px {window_px} must be an integer >= "
                         f"{MIN_WINDOW_PX}")
    polarity = Polarity(polarity)
    half = int(window_px) // 2
    c0, r0 = int(round(u_px)) - half, int(round(v_px)) - half
    rows = slice(max(r0, 0), max(min(r0 + int(window_px), img.shape[0]), 0))
    cols = slice(max(c0, 0), max(min(c0 + int(window_px), img.shape[1]), 0))
    patch = img[rows, cols].astype(np.float64)
    if patch.shape[0] < MIN_WINDOW_PX or patch.shape[1] < MIN_WINDOW_PX:
        return Silhouette(SilhouetteStatus.BORDER, "the window lies outside the image")
    if contrast_ratio is not None and not (polarity is Polarity.DARK
                                           and 0.0 < contrast_ratio <= 1.0):
        raise ValueError(f"silhouette: contrast_ratio {contrast_ratio} needs a dark droplet and "
                         "0 < ratio <= 1")
    sil = _measure_patch(patch, u_px - cols.start, v_px - rows.start, polarity, _top_code(img),
                         contrast_ratio)
    if not sil.ok:
        return sil
    return _shift(sil, cols.start, rows.start)


def _top_code(img: np.ndarray) -> float | None:
    return float(np.iinfo(img.dtype).max) if img.dtype.kind in "ui" else None


def _measure_patch(patch, u0, v0, polarity, top, contrast_ratio=None) -> Silhouette:
    from scipy import ndimage

    sign = -1.0 if polarity is Polarity.DARK else 1.0
    ring = np.concatenate([patch[0], patch[-1], patch[1:-1, 0], patch[1:-1, -1]])
    bg0 = float(np.median(ring))
    noise = 1.4826 * float(np.median(np.abs(ring - bg0)))
    signal = sign * (patch - bg0)
    smooth = ndimage.uniform_filter(signal, 3)
    peak = float(smooth.max())
    if not peak > max(NOISE_CONTRAST_RATIO * noise, 1e-9 * max(abs(bg0), 1.0)):
        return Silhouette(SilhouetteStatus.NO_CONTRAST,
                          f"peak contrast {peak:.3g} is within {NOISE_CONTRAST_RATIO:g} noise σ "
                          f"({noise:.3g}) of the background")
    labels, n = ndimage.label(smooth > 0.5 * peak)
    areas = np.bincount(labels.ravel())[1:]
    iv, iu = int(round(min(max(v0, 0), patch.shape[0] - 1))), int(
        round(min(max(u0, 0), patch.shape[1] - 1)))
    main = labels[iv, iu] or 1 + int(np.argmax(areas))
    others = [k + 1 for k in range(n) if k + 1 != main and areas[k] >= MIN_BLOB_AREA_PX]
    if others:
        return Silhouette(SilhouetteStatus.SEVERAL, f"{len(others) + 1} blobs above half "
                          "contrast in the window")
    vs, us = np.nonzero(labels == main)
    h, w = patch.shape
    if vs.min() == 0 or us.min() == 0 or vs.max() == h - 1 or us.max() == w - 1:
        return Silhouette(SilhouetteStatus.BORDER, "the droplet touches the window's border")
    if top is not None:
        clipped = float(np.mean((patch >= top) | (patch <= 0)))
        if clipped > CLIPPED_FRACTION:
            return Silhouette(SilhouetteStatus.SATURATED,
                              f"{100 * clipped:.1f} % of the window's pixels are clipped")
    # Start: the half-contrast blob's centre and extents; σ from the band between the 25 % and
    # 75 % contours (its area is the perimeter times 1.349 σ for a Gaussian edge).
    uc, vc = float(us.mean()), float(vs.mean())
    a0 = max(0.5 * (us.max() - us.min() + 1), 1.0)
    b0 = max(0.5 * (vs.max() - vs.min() + 1), 1.0)
    band = float(np.count_nonzero((smooth > 0.25 * peak) & (smooth <= 0.75 * peak)))
    sigma0 = min(max(band / (2 * math.pi * math.sqrt(a0 * b0) * 1.349), 0.3), 0.2 * min(a0, b0)
                 + 3.0)
    # Fit on the droplet's neighbourhood only: its blob, its blur's reach and a margin.
    reach = int(math.ceil(4 * sigma0)) + 3
    fr = slice(max(vs.min() - reach, 0), min(vs.max() + reach + 1, h))
    fc = slice(max(us.min() - reach, 0), min(us.max() + reach + 1, w))
    sub = patch[fr, fc]
    x0 = np.array([uc - fc.start, vc - fr.start, a0, b0, sigma0, bg0, peak])
    sh, sw = sub.shape
    lo = np.array([0.0, 0.0, 0.3, 0.3, SIGMA_MIN_PX, -np.inf, 0.0])
    hi = np.array([sw - 1.0, sh - 1.0, float(sw), float(sh), 0.25 * min(w, h), np.inf, np.inf])
    if contrast_ratio is not None:  # the contrast known: held at it (a bound on both sides)
        x0[6] = lo[6] = hi[6] = contrast_ratio * bg0
    yy, xx = np.arange(sh, dtype=np.float64), np.arange(sw, dtype=np.float64)

    try:
        # The quadrature is fixed for a fit (from the start's b and a σ under the start's);
        # when the fitted shape needs more nodes, the fit goes on from there with them.
        nodes = n_nodes(1.1 * b0 + 1, 0.7 * sigma0)
        for _ in range(3):
            fitted = _Residual(xx, yy, sub, sign, nodes)
            x, success, _ = fit_bounded(fitted.both, x0, lo, hi)
            need = n_nodes(x[3], x[4])
            if need <= 1.1 * nodes:  # 10 % fewer nodes than asked: still converged
                break
            nodes, x0 = need, x
    except (ValueError, np.linalg.LinAlgError) as exc:
        return Silhouette(SilhouetteStatus.NO_FIT, f"the blurred-ellipse fit failed: {exc}")
    uf, vf, a, b, sigma, bg, amp = (float(t) for t in x)
    uf, vf = uf + fc.start, vf + fr.start
    yy, xx = np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64)
    if not success or amp <= 0 or a > min(uf, w - 1 - uf) + 1 or b > min(vf, h - 1 - vf) + 1:
        return Silhouette(SilhouetteStatus.NO_FIT, "the blurred-ellipse fit left the window or "
                          "did not converge")
    measured = sign * (patch - bg) / amp
    model = blurred_ellipse(xx, yy, uf, vf, a, b, sigma)
    heights, widths = _row_widths(measured, model, uf, vf, a, b)
    naive_w, naive_h = _naive_extents(measured, uf, vf)
    return Silhouette(SilhouetteStatus.OK, "", uf, vf, 2 * a, 2 * b, sigma, naive_w, naive_h,
                      heights, widths, bg, amp, noise)


class _Residual:
    """The fit's residual and its analytic Jacobian, sharing one evaluation of the model
    (least_squares asks for both at each accepted point)."""

    def __init__(self, xx, yy, sub, sign, nodes):
        self.xx, self.yy, self.sub, self.sign, self.nodes = xx, yy, sub, sign, nodes
        self._p = None

    def _eval(self, p):
        if self._p is None or not np.array_equal(p, self._p):
            self._model, self._jac = ellipse_and_jacobian(self.xx, self.yy, *p[:5],
                                                             nodes=self.nodes)
            self._p = np.array(p, dtype=np.float64)
        return self._model, self._jac

    def both(self, p):
        return self.residual(p), self.jacobian(p)

    def residual(self, p):
        model, _ = self._eval(p)
        return (p[5] + self.sign * p[6] * model - self.sub).ravel()

    def jacobian(self, p):
        model, jac = self._eval(p)
        out = np.empty((model.size, 7))
        out[:, :5] = (self.sign * p[6]) * jac.reshape(5, -1).T
        out[:, 5] = 1.0
        out[:, 6] = self.sign * model.ravel()
        return out


def _crossings(profile: np.ndarray, centre: float) -> tuple[float, float] | None:
    """The 50 % crossings left and right of ``centre`` in a normalised 1-D profile, linearly
    interpolated; None when the profile is under half at the centre."""
    k = int(round(centre))
    if k < 0 or k >= profile.size or profile[k] < 0.5:
        return None
    below = profile < 0.5
    left = np.nonzero(below[:k])[0]
    right = np.nonzero(below[k:])[0]
    if left.size == 0 or right.size == 0:
        return None
    i = left[-1]  # profile[i] < 0.5 <= profile[i + 1]
    xl = i + (0.5 - profile[i]) / (profile[i + 1] - profile[i])
    j = k + right[0]  # profile[j - 1] >= 0.5 > profile[j]
    xr = j - 1 + (profile[j - 1] - 0.5) / (profile[j - 1] - profile[j])
    return float(xl), float(xr)


def _row_widths(measured, model, u0, v0, a, b):
    heights, widths = [], []
    for i in range(measured.shape[0]):
        h = i - v0
        if abs(h) >= b:
            continue
        got, ref = _crossings(measured[i], u0), _crossings(model[i], u0)
        if got is None or ref is None:
            continue
        true = 2 * a * math.sqrt(1 - (h / b) ** 2)
        widths.append((got[1] - got[0]) + (true - (ref[1] - ref[0])))
        heights.append(h)
    return tuple(heights), tuple(widths)


def _naive_extents(measured, u0, v0) -> tuple[float, float]:
    """The 50 % contour's width through the centre row and height through the centre column."""
    row = _crossings(measured[int(round(v0))], u0)
    col = _crossings(measured[:, int(round(u0))], v0)
    width = row[1] - row[0] if row else math.nan
    height = col[1] - col[0] if col else math.nan
    return width, height


def _shift(sil: Silhouette, du: float, dv: float) -> Silhouette:
    return replace(sil, u_px=sil.u_px + du, v_px=sil.v_px + dv)

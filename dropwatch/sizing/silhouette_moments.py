"""Silhouette moments: one view's droplet size from its image's moments, blur-invariant, in
microseconds: the hot path's size (:class:`dropwatch.sizing.droplet_sizer.DropletSizer`).

A droplet's image is its shape's coverage blurred by the view's point-spread function and
integrated over each pixel. Both keep the coverage's integral, so the droplet's area (px²) is
its integrated contrast over the full step, whatever the blur; and both add the same variance
to every direction (σ² + 1/12 px² for a Gaussian blur and square pixels), so the difference of
the horizontal and vertical second moments is the shape's own: for an axis-aligned ellipse of
semi-axes a (along u) and b (along v), area π·a·b and Var_u − Var_v = (a² − b²)/4. Two
equations, two unknowns: a and b in closed form, no fit and no model of the blur. (The blur's
σ² is what is left: Var_u − a²/4 − 1/12.)

The moments come from one pass over a square window around the tracked pixel, in integers
(:func:`window_sums`: each pixel is added to its row's and its column's sums). The inner square
holds the droplet and its blur; the frame around it gives the background, a plane (vignetting,
a lamp's gradient): the frame's mean is the plane's level at the centre and its first moments
its slopes, exactly, since the frame is symmetric. A curved background is left in: the
simulated rig's vignetting curvature is ~0.2 % of a mirror view's area.

The area's noise is exact (it is linear in the pixels): σ_A = σ_n·√(n_in·(1 + n_in/n_ring)) /
step, with n_in the inner square's pixels and n_ring the frame's. The second moments' is the
same sum weighted by x⁴ (their correlation left out: σ(a² − b²) is an upper bound).

What it needs from elsewhere: the full step (``contrast``) of the droplet's dark (or bright)
level from the background, which the blur-aware fit (:mod:`.silhouette_fit`) measures on
a sample of droplets: the moments alone cannot tell a fainter droplet from a smaller one. Pure
functions of arrays; a window that leaves the image or holds no droplet gives NaN numbers and a
reason, never an exception.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dropwatch.types import Polarity

PIXEL_VARIANCE_PX2 = 1.0 / 12.0  # a uniform pixel's variance: pixel integration adds it


@dataclass(frozen=True)
class MomentWindow:
    """A window geometry: the inner square of ``2·inner_px + 1`` px that holds the droplet and
    its blur, and the frame ``ring_px`` wide around it that gives the background (the window is
    ``2·half_px + 1`` square, half = inner + ring). Its sums over those pixels (``geometry``,
    for the kernel) and its noise gains (for the standard errors) are computed once here."""

    inner_px: int
    ring_px: int

    def __post_init__(self) -> None:
        if not (int(self.ring_px) >= 1 and int(self.inner_px) >= 1):
            raise ValueError(f"moments window: need inner_px >= 1 and ring_px >= 1, got "
                             f"{self.inner_px}, {self.ring_px}")
        half = int(self.inner_px) + int(self.ring_px)
        x_all = np.arange(-half, half + 1.0)
        x_in = np.arange(-float(self.inner_px), self.inner_px + 1.0)
        side, n_side_in = x_all.size, x_in.size
        n_in = n_side_in ** 2
        n_ring = side ** 2 - n_in
        sx2_in = n_side_in * float(np.sum(x_in ** 2))  # Σ x² over the inner square
        sx4_in = n_side_in * float(np.sum(x_in ** 4))
        sx2_ring = side * float(np.sum(x_all ** 2)) - sx2_in
        geometry = np.array([n_in, n_ring, sx2_in, sx2_ring], dtype=np.float64)
        area_gain = math.sqrt(n_in + n_in * n_in / n_ring)
        second_gain = math.sqrt(sx4_in + sx2_in * sx2_in / n_ring)
        for name, value in (("half_px", half), ("geometry", geometry),
                            ("area_gain", area_gain), ("second_gain", second_gain)):
            object.__setattr__(self, name, value)

    @classmethod
    def around(cls, radius_px: float, ring_px: int) -> "MomentWindow":
        """The window whose inner square holds a disk of ``radius_px``."""
        return cls(int(math.ceil(radius_px)), int(ring_px))


@dataclass(frozen=True)
class Moments:
    """One view's blur-free silhouette from its moments, px: ``width_px``/``height_px`` the
    ellipse's full axes, ``area_px2`` its area and ``area_se_px2`` that area's standard error
    from the pixel noise given, ``d_se_px2`` that of a² − b², ``blur_px`` the blur σ that the
    moments leave (NaN when the second moments put it below zero, which noise does for a sharp
    view), ``u_px``/``v_px`` the centroid, ``background`` the background at the window's
    centre and ``step`` the droplet's full step used (grey levels). ``why`` is "" when
    measured, else why the numbers are NaN."""

    why: str
    u_px: float = math.nan
    v_px: float = math.nan
    width_px: float = math.nan
    height_px: float = math.nan
    area_px2: float = math.nan
    area_se_px2: float = math.nan
    d_se_px2: float = math.nan
    blur_px: float = math.nan
    background: float = math.nan
    step: float = math.nan

    @property
    def ok(self) -> bool:
        return not self.why


_INT_SUM = np.zeros(1, np.int32)
_FLOAT_SUM = np.zeros(1, np.float64)


def accumulator(image: np.ndarray) -> np.ndarray:
    """:func:`window_sums`'s ``zero`` for ``image``: int32 sums for 8- and 16-bit frames,
    float64 for anything else."""
    return _INT_SUM if image.dtype.kind in "ui" and image.dtype.itemsize <= 2 else _FLOAT_SUM


@njit(cache=True, nogil=True)
def window_sums(image, iv, iu, inner, ring, geometry, zero):
    """The background-subtracted sums of one window around pixel (``iu``, ``iv``) (offsets x
    along u, y along v): (Σs, Σx·s, Σy·s, Σx²·s, Σy²·s, background), s = pixel − background,
    over the inner square, the background a plane fitted to the frame around it (its level the
    frame's mean, its slopes from the frame's first moments: both exact for a plane, since the
    frame is symmetric). ``zero`` is a 1-element array of the sums' type: int32 for integer
    images (exact, and vectorised), float64 for float ones."""
    # Sums in the pixels' own kind (integers for a camera's frame), each loop over a
    # contiguous run of one row (the compiler vectorises them): 3.5× faster than one loop doing
    # all the sums per pixel. int32 holds a column of 32 000 px of 16 bits.
    half = inner + ring
    side = 2 * half + 1
    col_band = np.zeros(side, zero.dtype)  # columns over the inner square's rows
    col_out = np.zeros(side, zero.dtype)  # over the frame's rows
    row_all = np.zeros(side, zero.dtype)
    row_in = np.zeros(side, zero.dtype)  # over the inner square's columns
    c0 = iu - half
    for i in range(side):
        line = image[iv - half + i, c0:c0 + side]
        col = col_band if ring <= i < side - ring else col_out
        for j in range(side):
            col[j] += line[j]
        acc = zero[0]
        for j in range(side):
            acc += line[j]
        row_all[i] = acc
        edge = zero[0]
        for j in range(ring):
            edge += line[j] + line[side - 1 - j]
        row_in[i] = acc - edge
    s0_all = s0_in = 0.0
    sx_all = sx_in = sy_all = sy_in = 0.0
    sxx_in = syy_in = 0.0
    for k in range(side):
        x = float(k - half)
        inside = ring <= k < side - ring
        ca = float(col_band[k] + col_out[k])
        ci = float(col_band[k]) if inside else 0.0
        s0_all += ca
        s0_in += ci
        sx_all += x * ca
        sx_in += x * ci
        sxx_in += x * x * ci
        ra = float(row_all[k])
        ri = float(row_in[k]) if inside else 0.0
        sy_all += x * ra
        sy_in += x * ri
        syy_in += x * x * ri
    n_in, n_ring, sx2_in, sx2_ring = geometry[0], geometry[1], geometry[2], geometry[3]
    level = (s0_all - s0_in) / n_ring
    slope_u = (sx_all - sx_in) / sx2_ring
    slope_v = (sy_all - sy_in) / sx2_ring
    return (s0_in - level * n_in, sx_in - slope_u * sx2_in, sy_in - slope_v * sx2_in,
            sxx_in - level * sx2_in, syy_in - level * sx2_in, level)


def measure_moments(image: np.ndarray, u_px: float, v_px: float, window: MomentWindow,
                    polarity: Polarity, contrast: float | None = None,
                    contrast_ratio: float | None = None, noise: float = math.nan) -> Moments:
    """The silhouette of the droplet near (``u_px``, ``v_px``) in the 2-D ``image`` from
    ``window``, centred on the nearest pixel. The full step is ``contrast`` (grey levels), or
    ``contrast_ratio`` × the background (a dark droplet blocks a fraction of the light: the
    step follows the lamp and the vignetting); ``noise`` the pixel noise σ (grey levels) for
    the standard errors (NaN: unknown)."""
    half = window.half_px
    iu, iv = int(round(u_px)), int(round(v_px))
    if not (half <= iu < image.shape[1] - half and half <= iv < image.shape[0] - half):
        return Moments("the moments' window leaves the image")
    sums = window_sums(image, iv, iu, window.inner_px, window.ring_px, window.geometry,
                       accumulator(image))
    background = float(sums[5])
    step = contrast if contrast is not None else (
        contrast_ratio * background if contrast_ratio is not None else math.nan)
    if not (step > 0.0):
        return Moments(f"no droplet contrast to scale the moments by ({step})")
    sign = -1.0 if polarity is Polarity.DARK or polarity == "dark" else 1.0
    area, du, dv, a, b, blur2 = _ellipse(sums, float(step), sign)
    if not area > 1.0:
        return Moments(f"the window holds no droplet (area {area:.3g} px²)")
    return Moments("", iu + du, iv + dv, 2.0 * a, 2.0 * b, area,
                   noise * window.area_gain / step,
                   4.0 * math.sqrt(2.0) * noise * window.second_gain / (step * area),
                   math.sqrt(blur2) if blur2 >= 0.0 else math.nan, background, float(step))


@njit(cache=True, nogil=True)
def _ellipse(sums, step, sign):
    """(area px², du, dv px, a, b px, blur σ² px²) of a window's :func:`window_sums` with the
    droplet's full ``step`` (grey levels) and ``sign`` (−1 dark, +1 bright): the closed form
    of the module's docstring. An area not over 1 px² is no droplet (the rest then 0)."""
    scale = sign / step
    area = sums[0] * scale
    if not area > 1.0:
        return area, 0.0, 0.0, 0.0, 0.0, 0.0
    du, dv = sums[1] * scale / area, sums[2] * scale / area
    var_u = sums[3] * scale / area - du * du
    var_v = sums[4] * scale / area - dv * dv
    ab = area / math.pi
    d = 4.0 * (var_u - var_v)  # a² − b²
    a2 = 0.5 * (d + math.sqrt(d * d + 4.0 * ab * ab))
    a = math.sqrt(a2)
    return area, du, dv, a, ab / a, var_u - a2 / 4.0 - PIXEL_VARIANCE_PX2


def ring_noise(image: np.ndarray, u_px: float, v_px: float, window: MomentWindow) -> float:
    """The pixel noise σ (grey levels) of the window's background frame around (``u_px``,
    ``v_px``): the RMS residual of a plane fitted to them (NaN when the window leaves the
    image). Not for the hot path: numpy, once per blur-aware fit."""
    half, inner = window.half_px, window.inner_px
    iu, iv = int(round(u_px)), int(round(v_px))
    if not (half <= iu < image.shape[1] - half and half <= iv < image.shape[0] - half):
        return math.nan
    patch = np.asarray(image, dtype=np.float64)[iv - half:iv + half + 1, iu - half:iu + half + 1]
    yy, xx = np.mgrid[-half:half + 1, -half:half + 1]
    outer = (np.abs(xx) > inner) | (np.abs(yy) > inner)
    p = patch[outer]
    basis = np.stack([np.ones_like(p), xx[outer].astype(float), yy[outer].astype(float)], axis=1)
    resid = p - basis @ np.linalg.lstsq(basis, p, rcond=None)[0]
    return float(math.sqrt(resid @ resid / max(p.size - 3, 1)))


@njit(cache=True, nogil=True)
def _axes(sums, sign, contrast, contrast_ratio, inner):
    # (area, a, b, step) in px from one window's sums; area NaN when there is no step or no
    # droplet, and −1 when the droplet and its blur's reach (3 σ) outgrew the inner square.
    step = contrast if contrast > 0.0 else contrast_ratio * sums[5]
    if not step > 0.0:
        return math.nan, 0.0, 0.0, step
    area, _, _, a, b, blur2 = _ellipse(sums, step, sign)
    if not area > 1.0:
        return math.nan, 0.0, 0.0, step
    blur = math.sqrt(max(blur2, 0.0))
    if max(a, b) + 3.0 * blur > inner + 1.0:
        return -1.0, a, b, step
    return area, a, b, step


@njit(cache=True, nogil=True)
def two_view_ellipsoid(image, sign, iv0, iu0, iv1, iu1, params):
    """The hot path's whole size of one droplet in one compiled call, for an 8- or 16-bit
    ``image``: both views' windows, view k centred on pixel (iu_k, iv_k) with ``params[k]``
    = (inner px, ring px, contrast or −1, contrast ratio or NaN, µm/px along u, along v, area
    noise gain × σ_n, second-moment noise gain × σ_n, window geometry × 4), and the ellipsoid
    they span: (volume µm³, variance of its log, status) with status 0 when measured, k + 1
    when view k failed (its window holds no droplet or no step; :func:`measure_moments` says
    why), k + 3 when view k's droplet outgrew its window. The caller checks that each window
    lies inside its view."""
    zero = _INT_SUM  # a camera's 8- or 16-bit frame: integer sums (a global numba freezes in)
    f0, f1 = params[0], params[1]
    w0, w1 = int(f0[0]), int(f1[0])
    s0 = window_sums(image, iv0, iu0, w0, int(f0[1]), f0[8:12], zero)
    area0, a0, b0, step0 = _axes(s0, sign, f0[2], f0[3], w0)
    if not area0 > 0.0:
        return math.nan, math.nan, 3 if area0 == -1.0 else 1
    s1 = window_sums(image, iv1, iu1, w1, int(f1[1]), f1[8:12], zero)
    area1, a1, b1, step1 = _axes(s1, sign, f1[2], f1[3], w1)
    if not area1 > 0.0:
        return math.nan, math.nan, 4 if area1 == -1.0 else 2
    # The views share the droplet's vertical axis: each gives it (b, from its area and the
    # difference of its second moments), the one with the smaller window and blur far more
    # surely (a small droplet's second moments in a blurred view's wide window are mostly
    # noise), so b is their inverse-variance mean, σ_b = σ_D/(4b) px each; the volume is then
    # the ellipsoid's 4/3·A_real·A_mirror/(π·b), both areas in µm².
    sd_b0 = 4.0 * math.sqrt(2.0) * f0[7] / (step0 * area0) / (4.0 * b0) * f0[5]
    sd_b1 = 4.0 * math.sqrt(2.0) * f1[7] / (step1 * area1) / (4.0 * b1) * f1[5]
    b_um0, b_um1 = b0 * f0[5], b1 * f1[5]
    if sd_b0 > 0.0 and sd_b1 > 0.0:
        w0_, w1_ = 1.0 / (sd_b0 * sd_b0), 1.0 / (sd_b1 * sd_b1)
        b_um = (w0_ * b_um0 + w1_ * b_um1) / (w0_ + w1_)
        var_b = 1.0 / (w0_ + w1_)
    else:  # no noise estimate: the plain mean, its error unknown
        b_um = 0.5 * (b_um0 + b_um1)
        var_b = math.nan
    area_um0 = area0 * f0[4] * f0[5]
    area_um1 = area1 * f1[4] * f1[5]
    volume = 4.0 / 3.0 * area_um0 * area_um1 / (math.pi * b_um)
    rel0 = f0[6] / step0 / area0
    rel1 = f1[6] / step1 / area1
    var = rel0 * rel0 + rel1 * rel1 + var_b / (b_um * b_um)
    return volume, var, 0

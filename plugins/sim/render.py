"""Render one strobed frame from a scene description: pure, deterministic given the generator.

The frame is built in electrons: a static layer (backlight or dark ground, vignetting, mirror
reflectance, ambient light, dark mount outside the views) computed once per :class:`Renderer`,
then small patches for the nozzle capillary and the droplets, each blurred by its own defocus,
then shot and read noise and quantisation over the whole frame. Content of a view is clipped to
that view's rectangle (the mirror's edge is the boundary between the views).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import cv2
import numpy as np

from dropwatch.api import Polarity, ViewRect

# Below this many electrons shot noise is drawn exactly from a Poisson law; above it, from the
# normal law N(λ, λ), whose skew 1/√λ is then under 10 %: a third of the cost on a bright frame.
POISSON_EXACT_BELOW_E = 100.0
SUPERSAMPLE = 4  # sub-pixels per axis for the droplet disk: centroid error ~0.001 px at r=12 px
BLUR_MIN_SIGMA_PX = 0.05  # narrower Gaussian blurs are skipped


@dataclass(frozen=True)
class Ligament:
    """The tail joining a droplet to the nozzle before break-off: a straight bar from the nozzle
    tip (``top``) to a point inside the droplet (``bottom``), its width interpolated linearly
    between the two ends, flat-ended (the top end meets the capillary's tip edge). It is drawn
    where it is at mid-flash, not swept with the droplet (its lower end moves, its top not)."""

    top_u_px: float
    top_v_px: float
    bottom_u_px: float
    bottom_v_px: float
    top_width_px: float
    bottom_width_px: float


@dataclass(frozen=True)
class Disk:
    """A droplet's (or satellite's) image: centre, radius and blur in pixels. ``smear_px`` is the
    image motion during the flash; the disk is swept along it, centred on (u, v).

    ``shape`` (2×2, dimensionless, rows) makes it an ellipse, the image of the unit disk under
    ``radius_px·shape``: a spheroid seen through the local projection and the lens's Jacobian.
    None is the round disk (drawn by the original code path, so its pixels never change).
    ``tail``: a :class:`Ligament` drawn with it, as one silhouette (their union), blurred by
    ``sigma_px``."""

    u_px: float
    v_px: float
    radius_px: float
    sigma_px: float
    smear_px: tuple[float, float] = (0.0, 0.0)
    shape: tuple[tuple[float, float], tuple[float, float]] | None = None
    tail: Ligament | None = None

    @property
    def area_px2(self) -> float:
        """The outline's area, px² (without the tail)."""
        (a, b), (c, d) = self.shape or ((1.0, 0.0), (0.0, 1.0))
        return math.pi * self.radius_px**2 * abs(a * d - b * c)

    @property
    def extent_px(self) -> tuple[float, float]:
        """Full width (along u) and height (along v) of the outline, px."""
        (a, b), (c, d) = self.shape or ((1.0, 0.0), (0.0, 1.0))
        return 2.0 * self.radius_px * math.hypot(a, b), 2.0 * self.radius_px * math.hypot(c, d)


@dataclass(frozen=True)
class Capillary:
    """The nozzle's glass capillary: from the tip at (u, v) up along unit image vector ``axis``
    to beyond the top of the view, ``tip_width_px`` wide at the tip and ``widening`` px wider
    per px along the axis."""

    tip_u_px: float
    tip_v_px: float
    axis: tuple[float, float]
    tip_width_px: float
    widening: float
    sigma_px: float


@dataclass(frozen=True)
class ViewContent:
    view: str
    disks: tuple[Disk, ...] = ()
    capillaries: tuple[Capillary, ...] = ()


@dataclass(frozen=True)
class Look:
    """Sensor and lighting. Grey levels are on the 8-bit scale whatever the bit depth."""

    width_px: int = 640
    height_px: int = 480
    bit_depth: int = 8
    polarity: Polarity = Polarity.DARK
    background_grey: float = 200.0  # DARK: backlight at the frame centre, direct view
    ground_grey: float = 10.0  # BRIGHT: unlit ground
    droplet_contrast: float = 0.85  # DARK: fraction of light blocked; BRIGHT: × background_grey
    nozzle_contrast: float = 0.9  # DARK: fraction of light the capillary blocks
    nozzle_glint: float = 0.12  # BRIGHT: capillary brightness, × background_grey
    vignetting: float = 0.25  # fractional fall-off at the frame corners
    ambient_grey: float = 0.0  # stray light inside the views, not strobed
    full_well_e: float = 10000.0  # electrons at grey 255
    read_noise_e: float = 12.0
    black_level_grey: float = 2.0  # offset added by the ADC


class Renderer:
    """Renders frames for fixed sensor, lighting and view rectangles."""

    def __init__(self, look: Look, views: Sequence[ViewRect], gains: Mapping[str, float]):
        self.look = look
        self.views = {v.name: v for v in views}
        self._e_per_grey = look.full_well_e / 255.0
        self._max_code = (1 << look.bit_depth) - 1
        self._dtype = np.uint8 if look.bit_depth == 8 else np.uint16
        h, w = look.height_px, look.width_px
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        rho2 = ((xx - (w - 1) / 2) ** 2 + (yy - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 +
                                                                        ((h - 1) / 2) ** 2)
        vignette = (1.0 - look.vignetting * rho2).astype(np.float32)
        # Light reaching each pixel per unit scene radiance: vignetting × mirror reflectance,
        # zero on the dark mount outside the views.
        self._throughput = np.zeros((h, w), np.float32)
        self._ambient = np.zeros((h, w), np.float32)
        for v in views:
            rows, cols = v.slices()
            self._throughput[rows, cols] = vignette[rows, cols] * gains.get(v.name, 1.0)
            self._ambient[rows, cols] = look.ambient_grey * self._e_per_grey
        ground = look.background_grey if look.polarity is Polarity.DARK else look.ground_grey
        self._base = self._throughput * (ground * self._e_per_grey) + self._ambient
        self._capillary_layer: tuple[tuple, np.ndarray] | None = None

    def render(self, contents: Sequence[ViewContent], rng: np.random.Generator) -> np.ndarray:
        """A new frame (uint8 or uint16) with noise."""
        return self.quantise(self.add_noise(self.render_electrons(contents), rng))

    def render_electrons(self, contents: Sequence[ViewContent]) -> np.ndarray:
        """The noiseless expected signal in electrons, float32."""
        img = self._with_capillaries(contents).copy()
        for content in contents:
            rect = self.views.get(content.view)
            if rect is None:
                continue
            for disk in content.disks:
                if not _may_reach(disk, rect):  # it would be clipped away whole
                    continue
                patch = disk_coverage(disk)
                if patch is not None:
                    self._composite(img, rect, *patch, is_nozzle=False)
        return img

    def _with_capillaries(self, contents: Sequence[ViewContent]) -> np.ndarray:
        """The static layer with every view's capillaries composited, kept for the next
        frame: they move only when the stage does, and a head has many (the same operations
        in the same order as drawing them afresh, so the frame is the same to the bit)."""
        key = tuple((c.view, c.capillaries) for c in contents if c.view in self.views)
        if self._capillary_layer is not None and self._capillary_layer[0] == key:
            return self._capillary_layer[1]
        img = self._base.copy()
        for content in contents:
            rect = self.views.get(content.view)
            if rect is None:
                continue
            for cap in content.capillaries:
                patch = capillary_coverage(cap, rect)
                if patch is not None:
                    self._composite(img, rect, *patch, is_nozzle=True)
        self._capillary_layer = (key, img)
        return img

    def _composite(self, img: np.ndarray, rect: ViewRect, row0: int, col0: int,
                   cov: np.ndarray, *, is_nozzle: bool) -> None:
        """Apply a coverage patch, clipped to the view rectangle."""
        r0, c0 = max(row0, rect.y_px, 0), max(col0, rect.x_px, 0)
        r1 = min(row0 + cov.shape[0], rect.y_px + rect.h_px, img.shape[0])
        c1 = min(col0 + cov.shape[1], rect.x_px + rect.w_px, img.shape[1])
        if r0 >= r1 or c0 >= c1:
            return
        c = cov[r0 - row0:r1 - row0, c0 - col0:c1 - col0]
        target = img[r0:r1, c0:c1]
        look = self.look
        if look.polarity is Polarity.DARK:
            # A shadow scales the strobed light down; ambient light is not shadowed.
            amb = self._ambient[r0:r1, c0:c1]
            contrast = look.nozzle_contrast if is_nozzle else look.droplet_contrast
            target[...] = amb + (target - amb) * (1.0 - contrast * c)
        else:
            level = look.nozzle_glint if is_nozzle else look.droplet_contrast
            target += self._throughput[r0:r1, c0:c1] * (level * look.background_grey *
                                                         self._e_per_grey) * c

    def add_noise(self, electrons: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Shot noise (Poisson in electrons, normal approximation when bright) plus read noise."""
        z = rng.standard_normal(electrons.shape, dtype=np.float32)
        read2 = np.float32(self.look.read_noise_e**2)
        noisy = electrons + np.sqrt(electrons + read2) * z
        dim = electrons < POISSON_EXACT_BELOW_E
        if dim.any():
            lam = electrons[dim]
            noisy[dim] = rng.poisson(lam).astype(np.float32) + np.float32(
                self.look.read_noise_e) * z[dim]
        return noisy

    def quantise(self, electrons: np.ndarray) -> np.ndarray:
        """Electrons to digital numbers: full well = the top code, plus the black level."""
        scale = np.float32(self._max_code / self.look.full_well_e)
        offset = np.float32(self.look.black_level_grey * self._max_code / 255.0)
        code = np.rint(electrons * scale + offset)
        np.clip(code, 0, self._max_code, out=code)
        return code.astype(self._dtype)


def _blur(cov: np.ndarray, sigma_px: float) -> np.ndarray:
    if sigma_px < BLUR_MIN_SIGMA_PX:
        return cov
    # Patches are padded with zeros beyond the kernel, so the border mode never matters and the
    # symmetric, normalised kernel keeps the centroid.
    return cv2.GaussianBlur(cov, (0, 0), sigmaX=sigma_px, sigmaY=sigma_px,
                            borderType=cv2.BORDER_CONSTANT)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _may_reach(disk: Disk, rect: ViewRect) -> bool:
    """Whether any of the disk's patch (:func:`disk_coverage`) can fall inside ``rect``: a
    bound that never excludes a disk that would be drawn (the shape's largest semi-axis is
    at most its Frobenius norm × the radius), so skipping the others changes no pixel."""
    if disk.tail is not None or not _finite(disk.u_px, disk.v_px, disk.radius_px,
                                            disk.sigma_px, *disk.smear_px):
        return True  # a ligament reaches up to its nozzle: leave it to the exact clip
    (a, b), (c, d) = disk.shape or ((1.0, 0.0), (0.0, 1.0))
    reach = (disk.radius_px * math.sqrt(a * a + b * b + c * c + d * d)
             + 0.5 * math.hypot(*disk.smear_px) + 4.0 * disk.sigma_px + 8.0)
    return (disk.u_px + reach > rect.x_px and disk.u_px - reach < rect.x_px + rect.w_px
            and disk.v_px + reach > rect.y_px and disk.v_px - reach < rect.y_px + rect.h_px)


def disk_coverage(disk: Disk) -> tuple[int, int, np.ndarray] | None:
    """(row0, col0, patch) of the blurred, antialiased, swept disk (or ellipse) and its tail, in
    full-frame coordinates."""
    du, dv = disk.smear_px
    if not _finite(disk.u_px, disk.v_px, disk.radius_px, disk.sigma_px, du, dv):
        return None
    if disk.radius_px <= 0 or abs(disk.u_px) > 1e6 or abs(disk.v_px) > 1e6:
        return None
    inverse, extent = None, disk.radius_px
    if disk.shape is not None:
        (a, b), (c, d) = disk.shape
        r = disk.radius_px
        # Σ = (r·S)(r·S)ᵀ, the outline's quadratic form yᵀΣ⁻¹y = 1, in closed form (2×2).
        s00, s01, s11 = r * r * (a * a + b * b), r * r * (a * c + b * d), r * r * (c * c + d * d)
        det = s00 * s11 - s01 * s01
        if not (_finite(s00, s01, s11) and det > 1e-24):
            return None
        inverse = np.array([[s11, -s01], [-s01, s00]]) / det
        # The farthest the outline reaches from its centre: its largest semi-axis.
        extent = math.sqrt((s00 + s11) / 2.0 + math.hypot((s00 - s11) / 2.0, s01))
    pad = int(math.ceil(4.0 * disk.sigma_px)) + 2
    reach = extent + 0.5 * math.hypot(du, dv) + 1.0
    col0 = int(math.floor(disk.u_px - reach)) - pad
    row0 = int(math.floor(disk.v_px - reach)) - pad
    col1 = int(math.ceil(disk.u_px + reach)) + pad + 1
    row1 = int(math.ceil(disk.v_px + reach)) + pad + 1
    # Sub-pixel sample grid over the patch interior (the pad stays zero until the blur).
    n = SUPERSAMPLE
    inner_r0, inner_c0 = row0 + pad, col0 + pad
    inner_h, inner_w = row1 - row0 - 2 * pad, col1 - col0 - 2 * pad
    offs = ((np.arange(n) + 0.5) / n - 0.5).astype(np.float64)
    ys = (np.arange(inner_h)[:, None] + offs[None, :]).reshape(-1) + inner_r0
    xs = (np.arange(inner_w)[:, None] + offs[None, :]).reshape(-1) + inner_c0
    steps = max(1, int(math.ceil(math.hypot(du, dv) / 0.5)))
    acc = np.zeros((ys.size, xs.size), np.float64)
    for k in range(steps):
        f = (k + 0.5) / steps - 0.5
        cu, cv = disk.u_px + f * du, disk.v_px + f * dv
        if inverse is None:
            d = np.sqrt((xs[None, :] - cu) ** 2 + (ys[:, None] - cv) ** 2)
            # Linear antialiasing at the sub-pixel scale: coverage ramps over one sub-pixel.
            acc += np.clip((disk.radius_px - d) * n + 0.5, 0.0, 1.0)
        else:
            acc += _ellipse_coverage(xs - cu, ys - cv, inverse, disk.radius_px, n)
    inner = acc.reshape(inner_h, n, inner_w, n).mean(axis=(1, 3)) / steps
    t = disk.tail
    if t is not None and _finite(t.top_u_px, t.top_v_px, t.bottom_u_px, t.bottom_v_px,
                                 t.top_width_px, t.bottom_width_px):
        return _with_tail(disk, row0, col0, inner, pad)
    cov = np.zeros((row1 - row0, col1 - col0), np.float32)
    cov[pad:pad + inner_h, pad:pad + inner_w] = inner
    return row0, col0, _blur(cov, disk.sigma_px)


def _ellipse_coverage(dx: np.ndarray, dy: np.ndarray, inverse: np.ndarray, radius_px: float,
                      n: int) -> np.ndarray:
    """Antialiased coverage of the ellipse yᵀ·inverse·y ≤ 1 at the offsets (dy rows × dx
    columns): clip((1 − q)·radius_px·n + 0.5) with q = √(yᵀ·inverse·y). For a circle of that
    radius it is the round disk's ramp (over one sub-pixel of signed distance); for an ellipse
    the ramp stays symmetric about the outline in q, its width varying with the direction by
    the axis ratio, so the area covered is the ellipse's exactly (the normalised ellipse is a
    circle with a symmetric ramp), at about the round disk's cost (in place, no temporaries)."""
    w00, w01, w11 = float(inverse[0, 0]), float(inverse[0, 1]), float(inverse[1, 1])
    cov = np.add.outer(w11 * dy * dy, w00 * dx * dx)
    cov += np.multiply.outer(2.0 * w01 * dy, dx)
    np.sqrt(cov, out=cov)
    cov *= -radius_px * n
    cov += radius_px * n + 0.5
    return np.clip(cov, 0.0, 1.0, out=cov)


def _with_tail(disk: Disk, row0: int, col0: int, inner: np.ndarray, pad: int,
               ) -> tuple[int, int, np.ndarray]:
    """The disk's coverage (its patch interior ``inner`` at row0 + pad, col0 + pad) united with
    its ligament's on one patch, then blurred once: one silhouette, not two overlapping
    shadows."""
    t = disk.tail
    half = max(t.top_width_px, t.bottom_width_px) / 2.0 + 1.0
    us, vs = (t.top_u_px, t.bottom_u_px), (t.top_v_px, t.bottom_v_px)
    r0 = min(row0, int(math.floor(min(vs) - half)) - pad)
    c0 = min(col0, int(math.floor(min(us) - half)) - pad)
    r1 = max(row0 + inner.shape[0] + 2 * pad, int(math.ceil(max(vs) + half)) + pad + 1)
    c1 = max(col0 + inner.shape[1] + 2 * pad, int(math.ceil(max(us) + half)) + pad + 1)
    cov = np.zeros((r1 - r0, c1 - c0), np.float32)
    ir, ic = row0 + pad - r0, col0 + pad - c0
    cov[ir:ir + inner.shape[0], ic:ic + inner.shape[1]] = inner
    au, av = t.bottom_u_px - t.top_u_px, t.bottom_v_px - t.top_v_px
    length = math.hypot(au, av)
    if length > 0 and t.top_width_px >= 0 and t.bottom_width_px >= 0:
        au, av = au / length, av / length
        yy, xx = np.mgrid[r0:r1, c0:c1].astype(np.float32)
        pu, pv = xx - t.top_u_px, yy - t.top_v_px
        s = pu * au + pv * av  # distance along the bar from its top
        across = pu * av - pv * au
        frac = np.clip(s / length, 0.0, 1.0)
        half_w = (t.top_width_px + (t.bottom_width_px - t.top_width_px) * frac) / 2.0
        outside = np.maximum(np.abs(across) - half_w, np.maximum(-s, s - length))
        np.maximum(cov, np.clip(0.5 - outside, 0.0, 1.0), out=cov)
    return r0, c0, _blur(cov, disk.sigma_px)


def capillary_coverage(cap: Capillary, rect: ViewRect) -> tuple[int, int, np.ndarray] | None:
    """(row0, col0, patch) of the blurred capillary from the view's top edge down to its tip."""
    if not _finite(cap.tip_u_px, cap.tip_v_px, cap.tip_width_px, cap.sigma_px, *cap.axis):
        return None
    au, av = cap.axis
    if av >= -1e-6:  # the capillary must point up in the image
        return None
    pad = int(math.ceil(4.0 * cap.sigma_px)) + 2
    top = rect.y_px - pad  # extend above the view so the blur does not fade the bar there
    bottom = min(rect.y_px + rect.h_px + pad, int(math.ceil(cap.tip_v_px)) + pad + 1)
    if cap.tip_v_px < top - pad or bottom <= top:
        return None
    # Length along the axis from the tip to the patch's top row, and the widths at both ends.
    s_top = (cap.tip_v_px - top) / -av
    half_tip = cap.tip_width_px / 2.0
    half_top = half_tip + cap.widening * s_top / 2.0
    u_top = cap.tip_u_px + au * s_top
    col0 = int(math.floor(min(cap.tip_u_px - half_tip, u_top - half_top))) - pad - 1
    col1 = int(math.ceil(max(cap.tip_u_px + half_tip, u_top + half_top))) + pad + 2
    col0 = max(col0, rect.x_px - pad)
    col1 = min(col1, rect.x_px + rect.w_px + pad)
    if col1 <= col0:
        return None
    yy, xx = np.mgrid[top:bottom, col0:col1].astype(np.float32)
    pu, pv = xx - cap.tip_u_px, yy - cap.tip_v_px
    s = pu * au + pv * av  # distance up the axis from the tip
    t = pu * av - pv * au  # distance across the axis
    half = half_tip + cap.widening * np.maximum(s, 0.0) / 2.0
    outside = np.maximum(np.abs(t) - half, -s)  # ≈ signed distance to the bar's outline
    cov = np.clip(0.5 - outside, 0.0, 1.0).astype(np.float32)
    return top, col0, _blur(cov, cap.sigma_px)

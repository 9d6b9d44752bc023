"""A located droplet's size from one frame: each view's blur-corrected silhouette at its
centroid, scaled to µm by that view's local scale at the triangulated point, and the volume of
the solid the two silhouettes span.

:func:`droplet_size` (the blur-aware fit, 10–40 ms a droplet) is what the offline commands use;
:class:`DropletSizer` is the loop's, the fit on a sample and the moments of
:mod:`dropwatch.silhouette_moments` on every droplet. Nothing here raises for a frame that cannot
be measured: the result's ``why`` says what stopped it, and its numbers are NaN.

Profile completion: the silhouette leaves out the rows near the poles whose blurred profile never
reaches half contrast (two of ~16 rows of a 40 µm droplet in a mirror view blurred by σ = 3 px),
and the volume integral would lose those caps: −1.7 % in diameter there, measured on the
simulated rig. :func:`completed_profile` puts the silhouette's own fitted ellipse's chord at each
left-out row inside the ellipse and width 0 at its poles (mean diameter error then −0.5 %, the
local scale's own share; see the tests).

Width uncertainty (the volume's standard error): a model from the image noise, since the
silhouette fit reports no covariance of its own. A row's width is two 50 % crossings; each
crossing moves by σ_noise / slope, where the slope of a Gaussian-blurred edge at its half point
is contrast / (σ_blur·√(2π)), and never steeper than the contrast over one pixel (a sharp edge
is spread over the pixel it falls in). So σ_width = √2 · σ_noise · max(σ_blur·√(2π), 1 px) /
contrast, with σ_noise the silhouette's own ``noise`` (the MAD σ of its window's border).
Errors common to all rows (the scale, a misjudged blur) are not in it (see
:func:`dropwatch.geometry.droplet_size.droplet_volume`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Mapping, Sequence

import numpy as np

from dropwatch.geometry.droplet_size import UM3_PER_PL, calibration_scales, droplet_volume
from dropwatch.silhouette_moments import MomentWindow, Moments, measure_moments, ring_noise, \
    two_view_ellipsoid
from dropwatch.silhouettes import Silhouette, SilhouetteStatus, measure_silhouette
from dropwatch.types import Polarity, ViewRect, ViewResult

VIEWS = ("real", "mirror")
WINDOW_PX = 96  # the silhouette window: a 60 µm droplet is ~24 px, its blur reach ~15 px more
REFIT_EVERY = 20000  # droplets between the hot path's blur-aware fits (a fit costs ~4000 sizes)
MOMENT_SIZE_MARGIN = 0.1  # the moments' window holds a droplet 20 % wider than the fit saw
BLUR_REACH = 3.0  # blur σ beyond the droplet's edge inside the window
MIN_RING_PX, RING_FRACTION = 4, 0.2  # the background columns' width
SCALE_CACHE_SIZE = 4096
_NAN = math.nan
_NO_VIEWS: Mapping = MappingProxyType({})  # shared and read-only: no dict per droplet
_UINT8, _UINT16 = np.dtype(np.uint8), np.dtype(np.uint16)


@dataclass(frozen=True)
class DropletSize:
    """A droplet's size: ``diameter_um`` of the equivalent sphere, ``volume_pl`` and its
    standard error ``volume_se_pl``, the volume model (``method``: ``two_views`` from the
    silhouettes' profiles, ``two_views_moments`` from the moments' ellipses), and each view's
    silhouette (``silhouettes``) or moments (``moments``), in full-frame pixels (a view may be
    missing when it was not measured).
    ``why`` is "" when measured, else the reason the numbers are NaN."""

    why: str
    diameter_um: float = _NAN
    volume_pl: float = _NAN
    volume_se_pl: float = _NAN
    method: str = ""
    silhouettes: Mapping[str, Silhouette] = field(default_factory=dict)
    moments: Mapping[str, Moments] = field(default_factory=dict)

    def __init__(self, why: str, diameter_um: float = _NAN, volume_pl: float = _NAN,
                 volume_se_pl: float = _NAN, method: str = "",
                 silhouettes: Mapping[str, Silhouette] = _NO_VIEWS,
                 moments: Mapping[str, Moments] = _NO_VIEWS) -> None:
        # One write, as ViewResult: the loop makes one per droplet, and the frozen dataclass's
        # own __init__ (a setattr per field, two dict factories) costs a fifth of the moments.
        self.__dict__.update(why=why, diameter_um=diameter_um, volume_pl=volume_pl,
                             volume_se_pl=volume_se_pl, method=method,
                             silhouettes=silhouettes, moments=moments)

    @property
    def ok(self) -> bool:
        return not self.why

    def blur_px(self, view: str) -> float:
        """The view's fitted blur σ (px), NaN when its silhouette was not measured."""
        sil = self.silhouettes.get(view)
        if sil is not None and sil.ok:
            return sil.blur_px
        m = self.moments.get(view)
        return m.blur_px if m is not None and m.ok else _NAN


def view_silhouette(image: np.ndarray, view: ViewRect, result: ViewResult, polarity: Polarity,
                    window_px: int = WINDOW_PX) -> Silhouette:
    """The silhouette of ``result``'s droplet in ``view``: the frame cropped to the view (so
    the other view's droplet never enters the window), the centroid (full-frame px, as the
    detectors report it) moved into the crop, and the answer moved back to full-frame px."""
    if not (result.ok and math.isfinite(result.u_px) and math.isfinite(result.v_px)):
        return Silhouette(SilhouetteStatus.NO_CONTRAST, f"no centroid ({result.status.value})")
    patch = np.asarray(image)[view.slices()]
    sil = measure_silhouette(patch, result.u_px - view.x_px, result.v_px - view.y_px, polarity,
                             window_px)
    return replace(sil, u_px=sil.u_px + view.x_px, v_px=sil.v_px + view.y_px) if sil.ok else sil


def width_sigma_px(sil: Silhouette, noise: float) -> float:
    """One row width's σ (px) from the image noise: see the module's docstring."""
    spread_px = max(sil.blur_px * math.sqrt(2.0 * math.pi), 1.0)
    return math.sqrt(2.0) * noise * spread_px / sil.contrast


def completed_profile(sil: Silhouette) -> tuple[np.ndarray, np.ndarray]:
    """``sil``'s row heights and widths (px), with the fitted ellipse's chord at every pixel row
    inside the ellipse that the silhouette left out, and the poles (±height/2) at width 0: see
    the module's docstring. Heights are relative to ``sil.v_px``, increasing."""
    a, b = sil.width_px / 2.0, sil.height_px / 2.0
    rows = np.arange(math.ceil(sil.v_px - b), math.floor(sil.v_px + b) + 1) - sil.v_px
    rows = rows[np.abs(rows) < b]
    measured = dict(zip(np.round(sil.row_heights_px, 6), sil.row_widths_px))
    widths = [measured.get(round(float(h), 6), 2.0 * a * math.sqrt(1.0 - (h / b) ** 2))
              for h in rows]
    return (np.concatenate([[-b], rows, [b]]), np.concatenate([[0.0], widths, [0.0]]))


def droplet_size(image: np.ndarray, views: Sequence[ViewRect], results: Sequence[ViewResult],
                 polarity: Polarity, cal, position_um, *,
                 window_px: int = WINDOW_PX) -> DropletSize:
    """The size of the droplet at ``position_um`` (triangulated from ``results``, one per view
    of ``views``, ``real`` and ``mirror``) in the frame ``image``, with ``cal`` the calibration
    that located it. A view whose silhouette cannot be measured, or a position with no scale,
    gives a :class:`DropletSize` whose ``why`` names the view and the reason."""
    rects = {v.name: v for v in views}
    by_view = {r.view: r for r in results}
    missing = [name for name in VIEWS if name not in rects or name not in by_view]
    if missing:
        return DropletSize(f"size: no {' or '.join(missing)} view")
    if not np.isfinite(np.asarray(position_um, dtype=float)).all():
        return DropletSize("size: the droplet has no position")
    sils = {name: view_silhouette(image, rects[name], by_view[name], polarity, window_px)
            for name in VIEWS}
    bad = [f"{name} silhouette {s.status.value} ({s.why})" for name, s in sils.items()
           if not s.ok]
    if bad:
        return DropletSize("size: " + "; ".join(bad), silhouettes=sils)
    try:
        scales = calibration_scales(cal, position_um)
    except ValueError as exc:
        return DropletSize(f"size: {exc}", silhouettes=sils)
    profiles, sigmas = [], []
    for name in VIEWS:
        sil, scale = sils[name], scales[name]
        heights_px, widths_px = completed_profile(sil)
        profiles += [heights_px * scale.v_um_per_px, widths_px * scale.u_um_per_px]
        sigmas.append(width_sigma_px(sil, sil.noise) * scale.u_um_per_px)
    if not np.isfinite(sigmas).all():
        sigmas = [0.0, 0.0]  # no noise estimate: the SE is unknown, not zero, so NaN below
        unknown_se = True
    else:
        unknown_se = False
    try:
        est = droplet_volume(*profiles, width_sigma_um=sigmas)
    except ValueError as exc:
        return DropletSize(f"size: {exc}", silhouettes=sils)
    return DropletSize("", est.diameter_um, est.volume_pl,
                       _NAN if unknown_se else est.volume_se_pl, est.method, sils)



class DropletSizer:
    """Each located droplet's size in the monitoring loop, one call per droplet, in the hot
    path's budget.

    Two methods, one interface: :meth:`size` gives a :class:`DropletSize` for every droplet
    (NaN numbers and a ``why`` when it could not be measured) and never raises for a frame.
    - The blur-aware fit (:func:`droplet_size`, 10–40 ms) runs on the first droplet and then on
      one in ``refit_every``: it measures what the moments cannot, each view's full step from
      the background (``contrast``; for a dark droplet as a fraction of the background, so a
      dimming lamp or the vignetting does not read as a smaller droplet), its blur and size
      (which set the moments' window) and the pixel noise.
    - Every other droplet is sized from its views' moments
      (:mod:`dropwatch.silhouette_moments`, microseconds): blur-invariant area and axes with
      that contrast, at the view's local scale (cached per 4-px cell of the centroids, 10 µm
      at 2.5 µm/px: the scale changes by ~2e-5 per µm of depth), the solid the two ellipses
      span (an ellipsoid of semi-axes a_real, a_mirror and the views' shared vertical one).
    A view whose moments window leaves the view, or whose droplet outgrew the window the last
    fit set, is refitted on the next droplet.

    The moments' standard error is first order about a sphere: V ∝ (A_real·A_mirror)^¾ at
    fixed aspect, so σ(ln V)² = Σ (¾·σ_A/A)² + (σ_D/(8a²))² over the views, with σ_A and σ_D
    (of a² − b²) exact linear functions of the pixel noise (the masks' norms), the noise that
    of the ring in the fitted frame."""

    def __init__(self, polarity: Polarity, cal, *, window_px: int = WINDOW_PX,
                 refit_every: int = REFIT_EVERY) -> None:
        if int(refit_every) != refit_every or refit_every < 1:
            raise ValueError(f"size: refit_every must be a whole number >= 1, got "
                             f"{refit_every!r}")
        self.polarity = Polarity(polarity)
        self._sign = -1.0 if self.polarity is Polarity.DARK else 1.0
        self.cal = cal
        self.window_px = int(window_px)
        self.refit_every = int(refit_every)
        self._views: dict[str, _ViewState] = {}
        self._since_fit = 0
        self._refit = True
        self._prepared: dict[tuple, np.ndarray] = {}  # kernel parameters per scale cell
        self._hot: tuple = ()  # per view: the window centre's range in the view, its sizes
        self._bounds_for = None

    def size(self, image: np.ndarray, views: Sequence[ViewRect],
             results: Sequence[ViewResult], position_um) -> DropletSize:
        """The size of the droplet at ``position_um`` (see :func:`droplet_size`)."""
        try:
            if self._refit or self._since_fit >= self.refit_every:
                return self._fit(image, views, results, position_um)
            self._since_fit += 1
            return self._moments(image, views, results, position_um)
        except (ValueError, OverflowError) as exc:  # a centroid refused: this droplet only
            return DropletSize(f"size: {exc}")

    def _fit(self, image, views, results, position_um) -> DropletSize:
        full = droplet_size(image, views, results, self.polarity, self.cal, position_um,
                            window_px=self.window_px)
        if full.ok:
            self._views = {name: _ViewState.from_silhouette(sil, self.polarity, image)
                           for name, sil in full.silhouettes.items()}
            self._prepared.clear()
            self._bounds_for = None
            self._since_fit, self._refit = 0, False
        return full

    def _moments(self, image, views, results, position_um) -> DropletSize:
        # The hot path: a few attribute reads and one compiled call; the reasons for a
        # failure are worked out only when it fails.
        real = mirror = None
        for r in results:
            if r.view == "real":
                real = r
            elif r.view == "mirror":
                mirror = r
        if real is None or mirror is None or not (real.ok and mirror.ok):
            return DropletSize("size: no centroid in both views")
        if views is not self._bounds_for:
            self._hot = self._hot_state(views)
            self._bounds_for = views
        (x0, x1, y0, y1), (u0, u1, w0, w1) = self._hot
        if image.dtype is not _UINT8 and image.dtype is not _UINT16:
            return self._failed(image, views, results, f"a {image.dtype} frame (the hot path "
                                "takes the 8- and 16-bit frames cameras give)")
        iu0, iv0 = int(round(real.u_px)), int(round(real.v_px))
        iu1, iv1 = int(round(mirror.u_px)), int(round(mirror.v_px))
        if not (x0 <= iu0 < x1 and y0 <= iv0 < y1 and u0 <= iu1 < u1 and w0 <= iv1 < w1):
            return self._failed(image, views, results, "the moments' window crosses the "
                                "view's edge")
        # The scale's cache key: the centroids' pixels in cells of 4 px (10 µm at the sim's
        # 2.5 µm/px), which fix the position as well as it matters for a scale.
        key = (iu0 >> 2, iv0 >> 2, iu1 >> 2, iv1 >> 2)
        params = self._prepared.get(key)
        if params is None:
            params = self._params(key, position_um)
        volume_um3, lnv_var, status = two_view_ellipsoid(image, self._sign, iv0, iu0, iv1,
                                                         iu1, params)
        if status:
            return self._failed(image, views, results, "the droplet outgrew the window"
                                if status >= 3 else "")
        volume_pl = volume_um3 / UM3_PER_PL
        return DropletSize("", (6.0 * volume_um3 / math.pi) ** (1.0 / 3.0), volume_pl,
                           volume_pl * math.sqrt(lnv_var), "two_views_moments")

    def _hot_state(self, views) -> tuple:
        """Per view (real, mirror): the pixel range a window centre may take inside the view
        (u from, u to, v from, v to; empty when the view is missing)."""
        rects = {v.name: v for v in views}
        out = []
        for name in VIEWS:
            half, rect = self._views[name].window.half_px, rects.get(name)
            out.append((0, 0, 0, 0) if rect is None else (
                rect.x_px + half, rect.x_px + rect.w_px - half, rect.y_px + half,
                rect.y_px + rect.h_px - half))
        return tuple(out)

    def _failed(self, image, views, results, why: str) -> DropletSize:
        """The next droplet is fitted again; this one's reason, with each view's moments."""
        self._refit = True
        rects = {v.name: v for v in views}
        by_view = {r.view: r for r in results}
        got = {name: self._views[name].measure(image, rects[name], by_view[name].u_px,
                                               by_view[name].v_px, self.polarity)
               for name in VIEWS}
        bad = [f"{name} {m.why}" for name, m in got.items() if not m.ok]
        return DropletSize(f"size: moments: {why or '; '.join(bad) or 'no size'} (refitting)",
                           moments=got)

    def _params(self, key, position_um) -> np.ndarray:
        """Both views' kernel parameters at ``position_um`` (the fit's step and noise, the
        scale there), kept under ``key``."""
        if len(self._prepared) >= SCALE_CACHE_SIZE:
            self._prepared.clear()
        scales = calibration_scales(self.cal, tuple(float(t) for t in position_um[:3]))
        got = self._prepared[key] = np.stack([self._views[name].params(scales[name])
                                              for name in VIEWS])
        return got


@dataclass(frozen=True)
class _ViewState:
    """What the last fit told the moments of one view."""

    window: MomentWindow
    contrast: float | None  # a bright droplet's step, grey levels
    contrast_ratio: float | None  # a dark droplet's step ÷ the background
    noise: float

    @classmethod
    def from_silhouette(cls, sil: Silhouette, polarity: Polarity,
                        image: np.ndarray) -> "_ViewState":
        # The window: the droplet with a margin for its oscillation (the fit saw one phase of
        # it), its blur's reach (beyond 3 σ the edge's mass is 4e-4·σ per px of perimeter:
        # 0.02 % of a 60 µm droplet's area at σ = 3 px) and a pixel.
        inner = (0.5 + MOMENT_SIZE_MARGIN) * max(sil.width_px, sil.height_px) \
            + BLUR_REACH * sil.blur_px + 1.0
        window = MomentWindow.around(inner, max(MIN_RING_PX, round(RING_FRACTION * inner)))
        dark = Polarity(polarity) is Polarity.DARK
        # The noise of the moments' own outer columns (a plane's residual) in this frame: the
        # silhouette's border MAD sees the capillary and the vignetting too.
        noise = ring_noise(image, sil.u_px, sil.v_px, window)
        return cls(window, None if dark else sil.contrast,
                   sil.contrast / sil.background if dark else None,
                   noise if math.isfinite(noise) else sil.noise)

    def params(self, scale) -> np.ndarray:
        """The kernel's parameters of this view at ``scale`` (see ``two_view_ellipsoid``)."""
        return np.array([self.window.inner_px, self.window.ring_px,
                         -1.0 if self.contrast is None else self.contrast,
                         math.nan if self.contrast_ratio is None else self.contrast_ratio,
                         scale.u_um_per_px, scale.v_um_per_px,
                         self.noise * self.window.area_gain,
                         self.noise * self.window.second_gain, *self.window.geometry])

    def inside(self, rect: ViewRect | None, iu: int, iv: int) -> bool:
        half = self.window.half_px
        return rect is not None and (rect.x_px + half <= iu < rect.x_px + rect.w_px - half
                                     and rect.y_px + half <= iv < rect.y_px + rect.h_px - half)

    def measure(self, image, rect: ViewRect, u_px: float, v_px: float, polarity) -> Moments:
        if not self.inside(rect, int(round(u_px)), int(round(v_px))):
            return Moments("the moments' window crosses the view's edge")
        return measure_moments(image, u_px, v_px, self.window, polarity, self.contrast,
                               self.contrast_ratio, self.noise)

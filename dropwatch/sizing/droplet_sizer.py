"""The loop's size of every droplet, within the hot path's budget: :class:`DropletSizer`.

Two methods behind one call. The blur-aware fit (:func:`.fitted_size.droplet_size`, 10–40 ms)
measures what the moments cannot: each view's full step from the background (for a dark droplet
as a fraction of the background, so a dimming lamp or the vignetting does not read as a smaller
droplet), its blur and size (which set the moments' window) and the pixel noise. It runs on the
first droplet of each cell of the field (48-px cells of both views for a dark droplet, whose
blur changes with its depth; 16-px ones for a bright one, whose step is the light on the
droplet and follows the vignetting, which the dark ground does not show), then once in
``refit_every`` droplets (a refit moves the cell's step by an eighth of the way: an exponential
mean over its fits) and on the droplet after one the moments could not measure. Every other
droplet is sized from its views' moments (:mod:`.silhouette_moments`, microseconds): blur-
invariant area and axes with that step, at each view's local scale (cached per 4-px cell of the
centroids, 10 µm at 2.5 µm/px: the scale changes by ~2e-5 per µm of depth), the solid the two
ellipses span: an ellipsoid of volume 4/3·A_real·A_mirror/(π·b), both views' areas (µm²) and
their shared vertical semi-axis b, the inverse-variance mean of the two views' (in a blurred
view's wide window a small droplet's second moments are mostly noise: a 20 µm droplet's b from
the mirror alone scatters by ~9 %, from the direct view by under 1 %).

Its standard error: σ(ln V)² = (σ_A/A)²_real + (σ_A/A)²_mirror + (σ_b/b)², with σ_A and σ_D (of
a² − b², σ_b = σ_D/4b) exact linear functions of the pixel noise (the windows' gains; σ_D an
upper bound), the noise that of the window's background frame in the fitted frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from dropwatch.geometry.droplet_size import UM3_PER_PL, calibration_scales
from dropwatch.sizing.fitted_size import VIEWS, WINDOW_PX, DropletSize, droplet_size
from dropwatch.sizing.silhouette_moments import (MomentWindow, Moments, measure_moments,
                                                 ring_noise, two_view_ellipsoid)
from dropwatch.sizing.silhouette_fit import Silhouette
from dropwatch.types import Polarity, ViewRect, ViewResult

REFIT_EVERY = 20000  # droplets between blur-aware fits (a fit costs ~4000 moments)
MOMENT_SIZE_MARGIN = 0.05  # the moments' window holds a droplet 10 % wider than the fit saw
BLUR_REACH = 3.0  # blur σ beyond the droplet's edge inside the window
MIN_RING_PX, RING_FRACTION = 4, 0.2  # the background frame's width
# A fit serves the droplets of one cell of the field (by the direct view's pixel and the mirror
# view's column, which is the depth): a dark droplet's step is a fraction of the background,
# the same across the field, but its blur changes with its depth (the window it needs), 48 px
# at a time; a bright droplet's step follows the light on it, which the vignetting changes
# ~0.06 % per px at mid-field on the simulated rig: 16 px (< 0.5 %).
DARK_CELL_PX, BRIGHT_CELL_PX = 48, 16
CACHE_SIZE = 4096  # cells and scale cells kept before they are dropped and made again
# A refit moves the cell's step and noise this share of the way to its own (an exponential
# mean over the fits): one fit's own error (~0.1–0.3 % of the step) would otherwise jump every
# volume after it, and a nozzle's volume chart (subgroup means to ~0.03 %) would see a drift.
REFIT_SHARE = 0.125
_UINT8, _UINT16 = np.dtype(np.uint8), np.dtype(np.uint16)
# A satellite inside a moments window is summed into the droplet: a droplet the detector saw
# satellites beside is left unsized (never a volume with a satellite's in it); ``measure`` and
# ``sweep`` size it apart from them (sizing.formation_size).
SATELLITES_WHY = ("size: satellites beside the droplet (the loop's moments would sum them in; "
                  "measure and sweep size it apart from them)")


class DropletSizer:
    """Each located droplet's size, one :meth:`size` call per droplet: a
    :class:`DropletSize` for every droplet (NaN numbers and a ``why`` when it could not be
    measured), never an exception for a frame. See the module's docstring."""

    def __init__(self, polarity: Polarity, cal, *, window_px: int = WINDOW_PX,
                 refit_every: int = REFIT_EVERY) -> None:
        if int(refit_every) != refit_every or refit_every < 1:
            raise ValueError(f"size: refit_every must be a whole number >= 1, got "
                             f"{refit_every!r}")
        self.polarity = Polarity(polarity)
        self._sign = -1.0 if self.polarity is Polarity.DARK else 1.0
        self._cell_px = BRIGHT_CELL_PX if self.polarity is Polarity.BRIGHT else DARK_CELL_PX
        self.cal = cal
        self.window_px = int(window_px)
        self.refit_every = int(refit_every)
        self._cells: dict = {}  # cell key -> _Cell
        self._since_fit = 0

    def size(self, image: np.ndarray, views: Sequence[ViewRect],
             results: Sequence[ViewResult], position_um) -> DropletSize:
        """The size of the droplet at ``position_um`` (x, y, z µm, triangulated from
        ``results``) in ``image``, the frame whose ``views`` the results are of."""
        try:
            real = mirror = None
            for r in results:
                if r.view == "real":
                    real = r
                elif r.view == "mirror":
                    mirror = r
            if real is None or mirror is None or not (real.ok and mirror.ok):
                return DropletSize("size: no centroid in both views")
            if real.satellites or mirror.satellites:  # one in a window would be summed in
                return DropletSize(SATELLITES_WHY)
            iu0, iv0 = int(round(real.u_px)), int(round(real.v_px))
            iu1, iv1 = int(round(mirror.u_px)), int(round(mirror.v_px))
            # both views' pixels: points that differ in depth alone share the direct view's
            c = self._cell_px
            key = (iu0 // c, iv0 // c, iu1 // c)
            cell = self._cells.get(key)
            if cell is None or cell.refit or self._since_fit >= self.refit_every:
                return self._fit(key, cell, image, views, results, position_um)
            self._since_fit += 1
            return self._moments(cell, image, views, results, position_um, iu0, iv0, iu1, iv1)
        except (ValueError, OverflowError) as exc:  # a centroid refused: this droplet only
            return DropletSize(f"size: {exc}")

    def _fit(self, key, cell, image, views, results, position_um) -> DropletSize:
        full = droplet_size(image, views, results, self.polarity, self.cal, position_um,
                            window_px=self.window_px)
        self._since_fit = 0
        if full.ok:
            if len(self._cells) >= CACHE_SIZE:
                self._cells.clear()
            fitted = {name: _ViewState.from_silhouette(sil, self.polarity, image)
                      for name, sil in full.silhouettes.items()}
            if cell is not None and not cell.refit:  # a periodic refit: a share of the way
                fitted = {name: cell.views[name].blended(state, REFIT_SHARE)
                          for name, state in fitted.items()}
            self._cells[key] = _Cell(fitted, fits=1 if cell is None else cell.fits + 1)
        elif cell is not None:
            cell.refit = True  # the next droplet here tries again
        return full

    def _moments(self, cell: "_Cell", image, views, results, position_um, iu0, iv0, iu1,
                 iv1) -> DropletSize:
        # The hot path: a few attribute reads and one compiled call; the reasons for a
        # failure are worked out only when it fails.
        if views is not cell.bounds_for:
            cell.bounds = cell.view_bounds(views)
            cell.bounds_for = views
        (x0, x1, y0, y1), (u0, u1, w0, w1) = cell.bounds
        if image.dtype is not _UINT8 and image.dtype is not _UINT16:
            return self._failed(cell, image, views, results, f"a {image.dtype} frame (the "
                                "hot path takes the 8- and 16-bit frames cameras give)")
        if not (x0 <= iu0 < x1 and y0 <= iv0 < y1 and u0 <= iu1 < u1 and w0 <= iv1 < w1):
            return self._failed(cell, image, views, results, "the moments' window crosses "
                                "the view's edge")
        # The scale's cache key: the centroids' pixels in cells of 4 px (10 µm at the sim's
        # 2.5 µm/px), which fix the position as well as it matters for a scale.
        key = (iu0 >> 2, iv0 >> 2, iu1 >> 2, iv1 >> 2)
        params = cell.params.get(key)
        if params is None:
            params = cell.params_at(key, self.cal, position_um)
        volume_um3, lnv_var, status = two_view_ellipsoid(image, self._sign, iv0, iu0, iv1,
                                                         iu1, params)
        if status:
            return self._failed(cell, image, views, results, "the droplet outgrew the window"
                                if status >= 3 else "")
        volume_pl = volume_um3 / UM3_PER_PL
        return DropletSize("", (6.0 * volume_um3 / math.pi) ** (1.0 / 3.0), volume_pl,
                           volume_pl * math.sqrt(lnv_var), "two_views_moments")

    def _failed(self, cell, image, views, results, why: str) -> DropletSize:
        """The next droplet of the cell is fitted again; this one's reason, with each view's
        moments."""
        cell.refit = True
        rects = {v.name: v for v in views}
        by_view = {r.view: r for r in results}
        got = {name: cell.views[name].measure(image, rects.get(name), by_view[name].u_px,
                                              by_view[name].v_px, self.polarity)
               for name in VIEWS}
        bad = [f"{name} {m.why}" for name, m in got.items() if not m.ok]
        return DropletSize(f"size: moments: {why or '; '.join(bad) or 'no size'} (refitting)",
                           moments=got)


@dataclass
class _Cell:
    """What one fit told the moments, for the droplets of one cell of the field."""

    views: dict  # view name -> _ViewState
    fits: int = 1  # fits made here so far
    refit: bool = False
    bounds: tuple = ()  # per view: the window centre's pixel range inside the view
    bounds_for: object = None  # the views object ``bounds`` was made for
    params: dict = field(default_factory=dict)  # scale cell -> the kernel's parameters

    def view_bounds(self, views) -> tuple:
        """Per view (real, mirror): the pixel range a window centre may take inside the view
        (u from, u to, v from, v to; empty when the view is missing)."""
        rects = {v.name: v for v in views}
        out = []
        for name in VIEWS:
            half, rect = self.views[name].window.half_px, rects.get(name)
            out.append((0, 0, 0, 0) if rect is None else (
                rect.x_px + half, rect.x_px + rect.w_px - half, rect.y_px + half,
                rect.y_px + rect.h_px - half))
        return tuple(out)

    def params_at(self, key, cal, position_um) -> np.ndarray:
        """Both views' kernel parameters at ``position_um`` (the fit's step and noise, the
        scale there), kept under ``key``."""
        if len(self.params) >= CACHE_SIZE:
            self.params.clear()
        scales = calibration_scales(cal, tuple(float(t) for t in position_um[:3]))
        got = self.params[key] = np.stack([self.views[name].params(scales[name])
                                           for name in VIEWS])
        return got


@dataclass(frozen=True)
class _ViewState:
    """What the fit told the moments of one view."""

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
        # The noise of the moments' own background frame (a plane's residual) in this frame:
        # the silhouette's border MAD sees the capillary and the vignetting too.
        noise = ring_noise(image, sil.u_px, sil.v_px, window)
        return cls(window, None if dark else sil.contrast,
                   sil.contrast / sil.background if dark else None,
                   noise if math.isfinite(noise) else sil.noise)

    def blended(self, new: "_ViewState", share: float) -> "_ViewState":
        """This view's state moved ``share`` of the way to ``new`` (a periodic refit's): the
        step and the noise. The window is kept (another would size the same droplet from
        other pixels); a droplet that outgrows it is refitted from scratch."""
        def mix(old, fresh):
            if old is None or fresh is None or not math.isfinite(old):
                return fresh
            return old + share * (fresh - old)

        return _ViewState(self.window, mix(self.contrast, new.contrast),
                          mix(self.contrast_ratio, new.contrast_ratio),
                          mix(self.noise, new.noise))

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

    def measure(self, image, rect: ViewRect | None, u_px: float, v_px: float,
                polarity) -> Moments:
        """This view's moments with their reason (the diagnostic path)."""
        if not self.inside(rect, int(round(u_px)), int(round(v_px))):
            return Moments("the moments' window crosses the view's edge")
        return measure_moments(image, u_px, v_px, self.window, polarity, self.contrast,
                               self.contrast_ratio, self.noise)

"""A located droplet's size from one frame: each view's blur-corrected silhouette at its
centroid, scaled to µm by that view's local scale at the triangulated point, and the volume of
the solid the two silhouettes span.

:func:`droplet_size` (the blur-aware fit, 10–40 ms a droplet) is what the offline commands use;
:class:`dropwatch.sizing.droplet_sizer.DropletSizer` is the loop's: the fit on a sample, the
moments of :mod:`dropwatch.sizing.silhouette_moments` on every droplet. Nothing here raises for a
frame that cannot be measured: the result's ``why`` says what stopped it, and its numbers are
NaN.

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

from dropwatch.geometry.droplet_size import calibration_scales, droplet_volume
from dropwatch.sizing.silhouette_moments import Moments
from dropwatch.sizing.silhouette_fit import Silhouette, SilhouetteStatus, measure_silhouette
from dropwatch.types import Polarity, ViewRect, ViewResult

VIEWS = ("real", "mirror")
WINDOW_PX = 96  # the silhouette window: a 60 µm droplet is ~24 px, its blur reach ~15 px more
PLATEAU_BLUR = 0.4  # blur σ ÷ radius beyond which no pixel of a blurred disk sees its full step
_NAN = math.nan
_NO_VIEWS: Mapping = MappingProxyType({})  # shared and read-only: no dict per droplet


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
                    window_px: int = WINDOW_PX, contrast_ratio: float | None = None
                    ) -> Silhouette:
    """The silhouette of ``result``'s droplet in ``view``: the frame cropped to the view (so
    the other view's droplet never enters the window), the centroid (full-frame px, as the
    detectors report it) moved into the crop, and the answer moved back to full-frame px."""
    if not (result.ok and math.isfinite(result.u_px) and math.isfinite(result.v_px)):
        return Silhouette(SilhouetteStatus.NO_CONTRAST, f"no centroid ({result.status.value})")
    patch = np.asarray(image)[view.slices()]
    sil = measure_silhouette(patch, result.u_px - view.x_px, result.v_px - view.y_px, polarity,
                             window_px, contrast_ratio)
    return replace(sil, u_px=sil.u_px + view.x_px, v_px=sil.v_px + view.y_px) if sil.ok else sil


def _shared_contrast(image, rects, by_view, polarity, window_px, sils):
    """A dark droplet blurred past its plateau in one view (σ > ``PLATEAU_BLUR`` × its
    radius: no pixel reaches its full shadow) refitted with the contrast of the other,
    sharp view: the droplet blocks the same fraction of the light in both, and a fit that
    must find the contrast too trades it against the size (−7 % in volume for a 20 µm
    droplet at σ 3 px, measured on the simulated rig)."""
    if (Polarity(polarity) is not Polarity.DARK or len(sils) < 2
            or not all(s.ok for s in sils.values())):
        return sils
    spread = {name: s.blur_px / (0.5 * min(s.width_px, s.height_px)) for name, s in sils.items()}
    sharp = min(spread, key=spread.get)
    out = dict(sils)
    for name, ratio in spread.items():
        if name != sharp and ratio > PLATEAU_BLUR >= spread[sharp]:
            ref = sils[sharp]
            out[name] = view_silhouette(image, rects[name], by_view[name], polarity, window_px,
                                        ref.contrast / ref.background)
    return out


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
    gives a :class:`DropletSize` whose ``why`` names the view and the reason. Given one view
    alone (a single-view dataset, the position from elsewhere), the volume is that silhouette's
    solid of revolution, and ``method`` says ``revolution``."""
    rects = {v.name: v for v in views}
    by_view = {r.view: r for r in results}
    present = [name for name in VIEWS if name in rects and name in by_view]
    if not present:
        return DropletSize("size: no real or mirror view")
    if not np.isfinite(np.asarray(position_um, dtype=float)).all():
        return DropletSize("size: the droplet has no position")
    sils = {name: view_silhouette(image, rects[name], by_view[name], polarity, window_px)
            for name in present}
    sils = _shared_contrast(image, rects, by_view, polarity, window_px, sils)
    bad = [f"{name} silhouette {s.status.value} ({s.why})" for name, s in sils.items()
           if not s.ok]
    if bad:
        return DropletSize("size: " + "; ".join(bad), silhouettes=sils)
    try:
        scales = calibration_scales(cal, position_um)
    except ValueError as exc:
        return DropletSize(f"size: {exc}", silhouettes=sils)
    profiles, sigmas = [], []
    for name in present:
        sil, scale = sils[name], scales[name]
        heights_px, widths_px = completed_profile(sil)
        profiles += [heights_px * scale.v_um_per_px, widths_px * scale.u_um_per_px]
        sigmas.append(width_sigma_px(sil, sil.noise) * scale.u_um_per_px)
    if not np.isfinite(sigmas).all():
        sigmas = [0.0] * len(sigmas)  # no noise estimate: the SE is unknown, not zero: NaN
        unknown_se = True
    else:
        unknown_se = False
    if len(sigmas) == 1:
        sigmas = sigmas[0]
    try:
        est = droplet_volume(*profiles, width_sigma_um=sigmas)
    except ValueError as exc:
        return DropletSize(f"size: {exc}", silhouettes=sils)
    return DropletSize("", est.diameter_um, est.volume_pl,
                       _NAN if unknown_se else est.volume_se_pl, est.method, sils)

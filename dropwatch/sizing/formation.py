"""Drop formation in one frame: the satellites behind the main droplet (each one's 3-D position,
volume and distance behind), the satellite volume fraction, and whether the droplet still hangs
from the nozzle by its ligament, and how long that is.

Pure functions of arrays (the image, the views, the calibration, the main droplet's detection
and 3-D position, the nozzle tip's stage position); nothing here raises for a frame that cannot
be analysed: :attr:`Formation.why` says what stopped it and its numbers are NaN.

Per view (:mod:`.formation_blobs`): the regions above a quarter of the main droplet's contrast
(from its silhouette when that was measured, else the peak of its blob). The blob at the
detector's centroid is the main droplet; the blob at the nozzle tip (the capillary is dark too
in a backlit rig) is the capillary, and the main droplet is *attached* when it is that same
blob. The rest, away from the view's border, are satellite candidates.

Pairing: every real-view candidate with every mirror-view one, triangulated by the
calibration; pairs of the lowest reprojection residual first, each blob used once, up to
MAX_PAIR_RESIDUAL_PX. A candidate seen in one view only (merged with the main droplet in the
defocused other view) and lying on the trajectory is placed there by its own view's ray
(:mod:`.formation_one_view`) and sized by that view; one off the trajectory is counted in
``unpaired``, not measured.

Volume (blur-invariant): a blob's integrated contrast over the main droplet's contrast is its
area A in px², whatever its blur; its equivalent disk of diameter 2·√(A/π) px, scaled by the
view's local scale at the satellite's triangulated position (µm/px), is a sphere seen from that
view, and the two views are combined as the main droplet is (:func:`droplet_volume`: elliptic
sections of the two views' widths), exact for a sphere.

Distance behind: along the trajectory (from the nozzle tip to the main droplet), from the main
droplet's centre back to the satellite's, µm (positive: behind, upstream).

Ligament: in the sharper view, how much further the image stays above the threshold walking
from the main droplet's centre toward the nozzle tip than walking away from it, in µm; when
attached, the thread reaches the tip and the ligament is the whole gap down to the droplet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dropwatch.geometry.droplet_size import calibration_scales, droplet_volume
from dropwatch.sizing.formation_one_view import ray_point_nearest_line
from dropwatch.sizing.formation_blobs import ViewBlobs, find_blobs, relative_signal, thread_px
from dropwatch.types import Polarity, ViewRect, ViewResult

VIEWS = ("real", "mirror")
MAX_OFF_TRAJECTORY_UM = 20.0  # a one-view candidate further from the trajectory is not one
MAX_PAIR_RESIDUAL_PX = 3.0  # a satellite's centre in both views: ~0.1 px real, ~0.5 mirror
REACH_SIGMAS = 4.0  # a blob's blur reaches this many σ beyond its edge
DEFAULT_BLUR_PX = 3.0  # when the main droplet's silhouette gave no blur: the mirror's σ
MIN_LIGAMENT_PX = 2.0  # a thread shorter than this beyond the droplet's radius is its edge
PROFILE_ROWS = 64  # rows of a satellite's disk profile (volume error ~1/rows²)
_NAN = math.nan


@dataclass(frozen=True)
class Satellite:
    """One satellite: its triangulated position (stage µm), volume (pl) with its noise σ,
    distance behind the main droplet along the trajectory (µm), each view's equivalent
    diameter (µm) and centre (px), and the pair's reprojection residual (px). ``views``: the
    views that saw it; one alone (the other merged it with the main droplet), it is placed on
    the trajectory by that view's ray and sized by that view (a solid of revolution), with NaN
    for the other view's diameter and the residual."""

    position_um: tuple[float, float, float]
    volume_pl: float
    volume_se_pl: float
    distance_behind_um: float
    diameter_real_um: float
    diameter_mirror_um: float
    centres_px: dict
    residual_px: float
    views: tuple[str, ...] = VIEWS


@dataclass(frozen=True)
class Formation:
    """The formation of one droplet. ``attached``: still joined to the nozzle by its ligament
    (None: not known); ``ligament_length_um``: the thread above the droplet (0 when there is
    none, NaN when not measured); ``satellites`` nearest the main droplet first;
    ``satellite_volume_pl`` their total; ``satellite_volume_fraction`` that over the jetted
    volume (main droplet and satellites; NaN without the main's volume); ``unpaired`` the
    candidates seen in one view only. ``why`` is empty when analysed, else what stopped it."""

    why: str = ""
    attached: bool | None = None
    ligament_length_um: float = _NAN
    satellites: tuple[Satellite, ...] = ()
    satellite_volume_pl: float = _NAN
    satellite_volume_fraction: float = _NAN
    unpaired: int = 0

    @property
    def ok(self) -> bool:
        return not self.why

    @property
    def count(self) -> int:
        return len(self.satellites)


def _main_contrast(signal: np.ndarray, rect: ViewRect, result: ViewResult, silhouette) -> float:
    """The main droplet's contrast relative to its background: from its silhouette when that
    was measured, else the mean signal over the 5×5 px at the centroid (a droplet of 20 px or
    more is at full contrast there even blurred by σ = 3 px, 99.6 %; and a mean is not biased
    up by the noise as a peak is). No silhouette: a satellite in its window, or a droplet on
    the capillary."""
    if silhouette is not None and getattr(silhouette, "ok", False) and silhouette.background:
        return float(silhouette.contrast / abs(silhouette.background))
    c, r = int(round(result.u_px)) - rect.x_px, int(round(result.v_px)) - rect.y_px
    box = signal[max(r - 2, 0):max(r + 3, 0), max(c - 2, 0):max(c + 3, 0)]
    return float(box.mean()) if box.size else _NAN


def view_blobs(image, rect: ViewRect, result: ViewResult, polarity: Polarity,
               silhouette=None) -> tuple[ViewBlobs | None, str]:
    """The blobs of one view, thresholded at the main droplet's contrast there; None and why
    when there is no contrast to go by."""
    blur = getattr(silhouette, "blur_px", _NAN) if silhouette is not None else _NAN
    reach = int(math.ceil(REACH_SIGMAS * (blur if math.isfinite(blur) else DEFAULT_BLUR_PX)))
    rows, cols = rect.slices()
    signal, noise, fit = relative_signal(np.asarray(image, dtype=np.float64)[rows, cols],
                                         polarity)
    contrast = _main_contrast(signal, rect, result, silhouette)
    if not (math.isfinite(contrast) and contrast > 0):
        return None, f"{rect.name}: the main droplet has no contrast"
    return find_blobs(signal, noise, rect, contrast, reach + 2, background=fit), ""


def _trajectory(position_um, nozzle_um) -> np.ndarray:
    """The unit flight direction: from the nozzle tip to the droplet; straight down (−z)
    when the tip is not known."""
    if nozzle_um is None:
        return np.array([0.0, 0.0, -1.0])
    d = np.asarray(position_um, float) - np.asarray(nozzle_um, float)
    n = float(np.linalg.norm(d))
    return d / n if n > 0 else np.array([0.0, 0.0, -1.0])


def _sphere_profile(diameter_um: float):
    r = diameter_um / 2.0
    h = -r + (np.arange(PROFILE_ROWS) + 0.5) * (2.0 * r / PROFILE_ROWS)
    return h, 2.0 * np.sqrt(np.maximum(r * r - h * h, 0.0))


def satellite_volume(area_real_px2, area_mirror_px2, scales) -> tuple[float, float, float]:
    """(volume pl, diameter real µm, diameter mirror µm) of a blob of these areas (px²) in
    the two views, each view's local ``scales`` (LocalScale) at the satellite."""
    diam = []
    for view, area in (("real", area_real_px2), ("mirror", area_mirror_px2)):
        s = scales[view]
        diam.append(2.0 * math.sqrt(max(area, 0.0) / math.pi)
                    * math.sqrt(s.u_um_per_px * s.v_um_per_px))
    if min(diam) <= 0:
        return 0.0, diam[0], diam[1]
    est = droplet_volume(*_sphere_profile(diam[0]), *_sphere_profile(diam[1]),
                         width_sigma_um=0.0)
    return est.volume_pl, diam[0], diam[1]


def _candidates(vb: ViewBlobs, main: int, nozzle: set[int]):
    return [b for b in vb.blobs if b.label != main and b.label not in nozzle and not b.at_border]


def _pairs(real, mirror, pair):
    scored = []
    for i, a in enumerate(real):
        for j, b in enumerate(mirror):
            x, y, z, res = pair.triangulate_one(a.u_px, a.v_px, b.u_px, b.v_px)
            X, res = np.array([x, y, z], float), float(res)
            if math.isfinite(res) and res <= MAX_PAIR_RESIDUAL_PX:
                scored.append((res, i, j, X))
    scored.sort(key=lambda t: t[0])
    used_r, used_m, out = set(), set(), []
    for res, i, j, X in scored:
        if i in used_r or j in used_m:
            continue
        used_r.add(i)
        used_m.add(j)
        out.append((real[i], mirror[j], X, res))
    return out


def analyse_formation(image: np.ndarray, views: Sequence[ViewRect],
                      results: Sequence[ViewResult], polarity: Polarity, cal, position_um,
                      nozzle_um, *, size=None) -> Formation:
    """The formation of the main droplet at ``position_um`` (stage µm; detected as ``results``
    in ``views``) in ``image``, the nozzle tip at ``nozzle_um`` (in the calibration's frame, where
the droplet came from: a first position traced back along the velocity to the jetting pulse, as
the process does; None when not known: the capillary is then only the blob at the view's
border, the trajectory straight down, and ``attached`` and the ligament are not measured).
``size``:
    the droplet's :class:`~dropwatch.sizing.fitted_size.DropletSize` when measured (its
    silhouettes give each view's contrast and blur, its volume the volume fraction)."""
    rects = {v.name: v for v in views}
    by_view = {r.view: r for r in results}
    missing = [n for n in VIEWS if n not in rects or n not in by_view or not by_view[n].ok]
    if missing:
        return Formation(f"formation: the main droplet is not found in the {missing[0]} view")
    sils = getattr(size, "silhouettes", None) or {}
    blobs, mains, nozzles = {}, {}, {}
    for name in VIEWS:
        vb, why = view_blobs(image, rects[name], by_view[name], polarity, sils.get(name))
        if vb is None:
            return Formation(f"formation: {why}")
        blobs[name] = vb
        mains[name] = vb.label_at(by_view[name].u_px, by_view[name].v_px)
        nozzles[name] = set()
        if nozzle_um is not None:  # the capillary ends at the tip: its blob is just above it
            tip = cal.project(name, np.asarray(nozzle_um, float))
            nozzles[name] = {vb.label_at(tip[0], tip[1] - 3.0, reach_px=1)} - {0}
    sharp = _sharper(sils)
    attached, ligament = None, _NAN
    if nozzle_um is not None:
        attached = mains[sharp] in nozzles[sharp] and mains[sharp] != 0
        ligament = _ligament_um(blobs[sharp], by_view[sharp], sharp, cal, position_um,
                                nozzle_um, attached)
    real = _candidates(blobs["real"], mains["real"], nozzles["real"])
    mirror = _candidates(blobs["mirror"], mains["mirror"], nozzles["mirror"])
    paired = _pairs(real, mirror, cal.pair())
    direction = _trajectory(position_um, nozzle_um)
    sats = []
    for a, b, X, res in paired:
        try:
            scales = calibration_scales(cal, X)
        except ValueError:
            continue
        vol, d_r, d_m = satellite_volume(a.area_px2, b.area_px2, scales)
        rel = math.hypot(a.area_sigma_px2 / max(a.area_px2, 1e-9),
                         b.area_sigma_px2 / max(b.area_px2, 1e-9))
        behind = float((np.asarray(position_um, float) - X) @ direction)
        sats.append(Satellite(tuple(map(float, X)), vol, 0.75 * rel * vol, behind, d_r, d_m,
                              {"real": (a.u_px, a.v_px), "mirror": (b.u_px, b.v_px)}, res))
    for name, pool, used in (("real", real, {id(p[0]) for p in paired}),
                             ("mirror", mirror, {id(p[1]) for p in paired})):
        for blob in pool:
            if id(blob) not in used:
                sat = _one_view(name, blob, cal, position_um, direction)
                if sat is not None:
                    sats.append(sat)
    sats.sort(key=lambda s: abs(s.distance_behind_um))
    total = float(sum(s.volume_pl for s in sats))
    main_pl = float(getattr(size, "volume_pl", _NAN)) if size is not None else _NAN
    fraction = total / (main_pl + total) if math.isfinite(main_pl) and main_pl > 0 else _NAN
    unpaired = len(real) + len(mirror) - 2 * len(paired) - sum(len(t.views) == 1 for t in sats)
    return Formation("", attached, ligament, tuple(sats), total, fraction, unpaired)


def _one_view(view: str, blob, cal, position_um, direction) -> Satellite | None:
    """A candidate of one view alone, on the trajectory within MAX_OFF_TRAJECTORY_UM, as a
    satellite; None when it is off the trajectory (something else: dust, a stray droplet)."""
    M = cal.P if view == "real" else cal.Q
    ideal = cal.pair().ideal_px(view, (blob.u_px, blob.v_px))
    try:
        X, off_um = ray_point_nearest_line(M, ideal, position_um, direction)
        scale = calibration_scales(cal, X)[view]
    except ValueError:
        return None
    if off_um > MAX_OFF_TRAJECTORY_UM:
        return None
    d_um = 2.0 * math.sqrt(max(blob.area_px2, 0.0) / math.pi) * math.sqrt(
        scale.u_um_per_px * scale.v_um_per_px)
    if d_um <= 0:
        return None
    vol = droplet_volume(*_sphere_profile(d_um), width_sigma_um=0.0).volume_pl
    rel = blob.area_sigma_px2 / max(blob.area_px2, 1e-9)
    behind = float((np.asarray(position_um, float) - X) @ direction)
    diam = {"real": _NAN, "mirror": _NAN, view: d_um}
    return Satellite(tuple(map(float, X)), vol, 1.5 * rel * vol, behind, diam["real"],
                     diam["mirror"], {view: (blob.u_px, blob.v_px)}, _NAN, (view,))


def _sharper(sils) -> str:
    blur = {n: getattr(sils.get(n), "blur_px", _NAN) for n in VIEWS}
    if all(math.isfinite(b) for b in blur.values()):
        return min(VIEWS, key=lambda n: blur[n])
    return "real"


def _ligament_um(vb: ViewBlobs, result: ViewResult, view: str, cal, position_um, nozzle_um,
                 attached: bool) -> float:
    """The thread above the droplet in ``view``, µm. Walking from the droplet's centre toward
    the tip, the image stays above the threshold over the droplet's upper half and the thread;
    walking away from the tip, over its lower half alone. The difference is the thread: a
    spheroid's own height and the threshold's bias cancel in it. Attached, the thread is the
    whole gap from the tip to the droplet's upper pole."""
    X, tip3 = np.asarray(position_um, float), np.asarray(nozzle_um, float)
    gap_um = float(np.linalg.norm(X - tip3))
    tip = np.asarray(cal.project(view, tip3), float)
    centre = np.array([result.u_px, result.v_px], float)
    gap_px = float(np.hypot(*(tip - centre)))
    if not (gap_px > 0 and math.isfinite(gap_px)):
        return 0.0 if attached else _NAN
    um_per_px = gap_um / gap_px
    below_px = thread_px(vb, centre, 2.0 * centre - tip)
    if attached:
        return max(gap_um - below_px * um_per_px, 0.0)
    beyond_px = thread_px(vb, centre, tip) - below_px
    # A run a pixel or two past the lower half's is the droplet's own edge, not a thread.
    return beyond_px * um_per_px if beyond_px > MIN_LIGAMENT_PX else 0.0

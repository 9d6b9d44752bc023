"""What one flash shows: the view contents (capillaries, droplets, satellites, ligaments) and the
truth of the frame, for one nozzle or a head of many. Pure: the rig geometry and the droplets in,
the scene out.

Every image position goes through the lens distortion (``rig.image_px``). The droplet and
satellites are small, so each is drawn as the image of its spheroid under the first-order map
at its centre: the pinhole's Jacobian (the local scale and the obliquity off the axis) times
the lens's (:meth:`CatadioptricRig.image_jacobian`); what that neglects is second order in
size / distance (a few 1e-6 of the area, tests/plugins/sim/test_sim_size.py). A capillary is
drawn straight, through its distorted tip along the distorted direction at the tip, where a
detector looks at it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from dropwatch.api import TruthKey, ViewRect

from .batch_optics import ViewOptics
from .flight import DropletSample
from .optics import VIEWS, CatadioptricRig
from .render import Capillary, Disk, Ligament, ViewContent

NOZZLE_AXIS_PROBE_UM = 1000.0  # a point this far up the capillary gives its image direction
# A head's tips this far outside a view (besides the capillary's half width) are not drawn.
TIP_MARGIN_PX = 20.0


def capillary(rig: CatadioptricRig, view: str, tip_um: np.ndarray, od_um: float,
              taper_deg: float) -> Capillary:
    """The capillary whose tip is at ``tip_um``, as ``view`` images it."""
    cam = rig.camera(view)
    tip_ideal = cam.project(tip_um)
    up_ideal = cam.project(tip_um + np.array([0.0, 0.0, NOZZLE_AXIS_PROBE_UM]))
    tip_uv = rig.distort(tip_ideal)
    # The lens's Jacobian at the tip turns the pinhole axis into the distorted one (and is
    # exactly the identity without distortion, so that image is unchanged).
    up_dir = rig.distortion_jacobian(tip_ideal) @ (up_ideal - tip_ideal)
    axis = up_dir / np.linalg.norm(up_dir)
    return Capillary(tip_u_px=float(tip_uv[0]), tip_v_px=float(tip_uv[1]),
                     axis=(float(axis[0]), float(axis[1])),
                     tip_width_px=od_um * rig.scale_px_per_um(view, tip_um),
                     widening=2.0 * math.tan(math.radians(taper_deg)),
                     sigma_px=rig.blur_sigma_px(view, tip_um))


@dataclass(frozen=True)
class Seen:
    """One droplet as one view images it: its centre and motion smear (px), the scale (px per
    µm) and blur σ (px) at its depth, the observed-image Jacobian there (2×3), the scale at
    its nozzle's tip (for the ligament), and each satellite's (centre, σ, Jacobian)."""

    centre_px: np.ndarray
    smear_px: np.ndarray
    scale_px_per_um: float
    sigma_px: float
    jacobian: np.ndarray | None  # None when nothing is drawn (no droplet)
    tip_scale_px_per_um: float
    satellites: tuple[tuple[np.ndarray, float, np.ndarray], ...] = ()


def seen_one(rig: CatadioptricRig, view: str, nozzle_um: np.ndarray,
             droplet: DropletSample) -> Seen:
    """:class:`Seen` from the rig's pointwise optics (the one-nozzle frames' arithmetic)."""
    p = droplet.position_um
    return Seen(
        centre_px=rig.image_px(view, p),
        smear_px=rig.image_px(view, droplet.end_um) - rig.image_px(view, droplet.start_um),
        scale_px_per_um=rig.scale_px_per_um(view, p), sigma_px=rig.blur_sigma_px(view, p),
        jacobian=rig.image_jacobian(view, p) if droplet.present else None,
        tip_scale_px_per_um=rig.scale_px_per_um(view, nozzle_um),
        satellites=tuple((rig.image_px(view, sat), rig.blur_sigma_px(view, sat),
                          rig.image_jacobian(view, sat)) for sat in droplet.satellites_um))


def seen_many(rig: CatadioptricRig, view: str, nozzles_um: Sequence[np.ndarray],
              droplets: Sequence[DropletSample]) -> list[Seen]:
    """:class:`Seen` of many droplets from one array evaluation of the optics
    (:mod:`.batch_optics`): a head's jet. Each droplet's rows: centre, flash start, flash end,
    nozzle tip, then its satellites."""
    rows, starts = [], []
    for nozzle, d in zip(nozzles_um, droplets):
        starts.append(len(rows))
        rows.extend((d.position_um, d.start_um, d.end_um, nozzle, *d.satellites_um))
    optics = ViewOptics(rig, view, np.array(rows))
    uv, scale, sigma, jac = (optics.uv, optics.scale_px_per_um, optics.sigma_px,
                             optics.jacobian)
    out = []
    for i, d in zip(starts, droplets):
        sats = tuple((uv[j], float(sigma[j]), jac[j])
                     for j in range(i + 4, i + 4 + len(d.satellites_um)))
        out.append(Seen(centre_px=uv[i], smear_px=uv[i + 2] - uv[i + 1],
                        scale_px_per_um=float(scale[i]), sigma_px=float(sigma[i]),
                        jacobian=jac[i] if d.present else None,
                        tip_scale_px_per_um=float(scale[i + 3]), satellites=sats))
    return out


class DropletImage:
    """One droplet (with its satellites and ligament) in both views, and its truth, from how
    each view sees it (``seen``: view → :class:`Seen`)."""

    def __init__(self, nozzle_um: np.ndarray, droplet: DropletSample,
                 tips_px: Mapping[str, tuple[float, float]], seen: Mapping[str, Seen]) -> None:
        self.nozzle_um, self.droplet = nozzle_um, droplet
        self.disks: dict[str, list[Disk]] = {}
        centres, diameters, sigmas, areas, extents = {}, {}, {}, {}, {}
        half_width_um, half_height_um = droplet.semi_axes_um()
        _, ligament_um = droplet.ligament_um(nozzle_um)
        for view in VIEWS:
            look = seen[view]
            centre, smear, sigma = look.centre_px, look.smear_px, look.sigma_px
            diameter = droplet.diameter_um * look.scale_px_per_um
            disks = []
            if droplet.present:
                tail = None
                if ligament_um > 0:
                    # Down to the droplet's centre: the part inside it is hidden by the union.
                    width = droplet.ligament_diameter_um
                    tip_u, tip_v = tips_px[view]
                    tail = Ligament(tip_u, tip_v, float(centre[0]), float(centre[1]),
                                    width * look.tip_scale_px_per_um,
                                    width * look.scale_px_per_um)
                body = _body_disk(look.jacobian, centre, half_width_um, half_height_um, sigma,
                                  smear, tail)
                disks.append(body)
                areas[view], extents[view] = body.area_px2, body.extent_px
                r_sat = droplet.satellite_diameter_um / 2.0
                sat_smear = smear * droplet.satellite_smear_ratio
                for sat_px, sat_sigma, sat_jacobian in look.satellites:
                    disks.append(_body_disk(sat_jacobian, sat_px, r_sat, r_sat, sat_sigma,
                                            sat_smear))
            self.disks[view] = disks
            centres[view] = (float(centre[0]), float(centre[1]))
            diameters[view] = float(diameter)
            sigmas[view] = float(sigma)
        self.truth = {  # Frame.truth: the core's keys (TruthKey), then this simulator's own
            TruthKey.DROPLET_UM: _t3(droplet.position_um),
            TruthKey.STAGE_UM: _t3(nozzle_um),
            TruthKey.PRESENT: bool(droplet.present),
            TruthKey.CENTRES_PX: centres,
            TruthKey.DIAMETER_PX: diameters,
            TruthKey.SATELLITES: len(droplet.satellites_um),
            TruthKey.DROPLET_NUMBER: int(droplet.number),
            "blur_sigma_px": sigmas,
            "satellites_um": [_t3(p) for p in droplet.satellites_um],
            "nozzle_tip_px": dict(tips_px),
            "velocity_m_s": _t3(droplet.velocity_m_s),
            "delay_us": float(droplet.delay_us),
            # Size and formation (issue 16): the head droplet (merged satellites included; the
            # ligament's liquid is not its volume), its equivalent sphere, its shape, and the
            # area and full width × height (u, v) of its outline in each view, px.
            "volume_pl": float(droplet.volume_pl) if droplet.present else 0.0,
            "diameter_um": float(droplet.diameter_um) if droplet.present else 0.0,
            "aspect": float(droplet.aspect),
            "semi_axes_um": (float(half_width_um), float(half_height_um)),
            "droplet_area_px": areas,
            "droplet_extent_px": extents,
            "satellite_volumes_pl": [float(v) for v in droplet.satellite_volumes_pl],
            "attached": bool(droplet.attached),
            "ligament_length_um": float(ligament_um),
            "break_off_us": droplet.break_off_us,
        }


def one_nozzle_scene(rig: CatadioptricRig, nozzle_um: np.ndarray, droplet: DropletSample, *,
                     od_um: float, taper_deg: float) -> tuple[list[ViewContent], dict]:
    """The view contents and the truth of one nozzle's flash."""
    caps = {v: capillary(rig, v, nozzle_um, od_um, taper_deg) for v in VIEWS}
    tips = {v: (c.tip_u_px, c.tip_v_px) for v, c in caps.items()}
    image = DropletImage(nozzle_um, droplet, tips,
                         {v: seen_one(rig, v, nozzle_um, droplet) for v in VIEWS})
    contents = [ViewContent(v, tuple(image.disks[v]), (caps[v],)) for v in VIEWS]
    return contents, image.truth


# The per-nozzle entries of Frame.truth["nozzles"]: these keys of each droplet's own truth.
NOZZLE_TRUTH_KEYS = (TruthKey.PRESENT, TruthKey.DROPLET_UM, TruthKey.STAGE_UM,
                     TruthKey.CENTRES_PX, TruthKey.DIAMETER_PX, "velocity_m_s", "volume_pl",
                     "diameter_um", TruthKey.SATELLITES, "satellites_um", "nozzle_tip_px",
                     "blur_sigma_px", "attached", "ligament_length_um")


def head_capillaries(rig: CatadioptricRig, rects: Mapping[str, ViewRect],
                     all_tips_um: np.ndarray, *, od_um: float, taper_deg: float
                     ) -> dict[str, dict[int, Capillary]]:
    """view → {layout index: capillary} of every nozzle whose tip (``all_tips_um``, (N, 3) in
    layout order) can show in that view."""
    return {view: {i: capillary(rig, view, all_tips_um[i], od_um, taper_deg)
                   for i in _tips_in_view(rig, view, rects[view], all_tips_um, od_um)}
            for view in VIEWS}


def head_scene(rig: CatadioptricRig, caps: Mapping[str, Mapping[int, Capillary]],
               all_tips_um: np.ndarray, fired: Sequence[tuple[str, int, DropletSample]]
               ) -> tuple[list[ViewContent], dict]:
    """The view contents and the truth of a head's flash: the capillaries ``caps``
    (:func:`head_capillaries`) and the droplet of each fired nozzle (id, layout index,
    droplet). The top-level truth is the first fired nozzle's droplet's; ``truth["nozzles"]``
    has one entry per fired nozzle, in firing order."""
    images, entries = [], []
    tips_um = [all_tips_um[index] for _, index, _ in fired]
    droplets = [droplet for _, _, droplet in fired]
    seen = {v: seen_many(rig, v, tips_um, droplets) for v in VIEWS}
    for k, (nozzle_id, index, droplet) in enumerate(fired):
        tips = {}
        for view in VIEWS:  # a fired tip outside the view still has an image position
            cap = caps[view].get(index)
            tips[view] = ((cap.tip_u_px, cap.tip_v_px) if cap is not None
                          else tuple(float(x) for x in rig.image_px(view, tips_um[k])))
        image = DropletImage(tips_um[k], droplet, tips, {v: seen[v][k] for v in VIEWS})
        images.append(image)
        entry = {"nozzle": nozzle_id}
        entry.update({str(k): image.truth[k] for k in NOZZLE_TRUTH_KEYS})
        vx, vy, vz = droplet.velocity_m_s
        entry["angle_x_deg"] = math.degrees(math.atan(vx / abs(vz)))
        entry["angle_y_deg"] = math.degrees(math.atan(vy / abs(vz)))
        entries.append(entry)
    contents = [ViewContent(v, tuple(d for im in images for d in im.disks[v]),
                            tuple(caps[v].values())) for v in VIEWS]
    truth = dict(images[0].truth)
    truth[TruthKey.NOZZLES] = entries
    return contents, truth


def _tips_in_view(rig: CatadioptricRig, view: str, rect: ViewRect, tips_um: np.ndarray,
                  od_um: float) -> list[int]:
    """Layout indices of the tips whose capillary can reach into ``rect``: one projection of
    all of them (a head has hundreds), the per-capillary work only for those."""
    uv = rig.image_px(view, tips_um)
    half = od_um * rig.scale_px_per_um(view, tips_um.mean(axis=0)) + TIP_MARGIN_PX
    inside = ((uv[:, 0] > rect.x_px - half) & (uv[:, 0] < rect.x_px + rect.w_px + half)
              & (uv[:, 1] > rect.y_px - TIP_MARGIN_PX))
    return [int(i) for i in np.flatnonzero(inside)]


def _body_disk(jacobian: np.ndarray, centre_px, half_width_um: float, half_height_um: float,
               sigma_px: float, smear_px, tail=None) -> Disk:
    """The image of a spheroid (horizontal semi-axis ``half_width_um``, vertical axis
    ``half_height_um``) whose centre the view's observed-image Jacobian ``jacobian`` (2×3)
    maps: the ellipse J·diag(a, a, c)·(unit ball). Its radius is that of the circle of equal
    area, its shape the unimodular rest."""
    jm = jacobian * np.array([half_width_um, half_width_um, half_height_um])
    (s00, s01), (_, s11) = (jm @ jm.T).tolist()
    det = s00 * s11 - s01 * s01
    if not det > 0.0:  # nothing to draw (a zero size)
        return Disk(float(centre_px[0]), float(centre_px[1]), 0.0, sigma_px)
    # The symmetric square root of the 2×2 Σ = J·M²·Jᵀ: (Σ + √det·I)/√(tr + 2√det).
    root_det = math.sqrt(det)
    norm = math.sqrt(s00 + s11 + 2.0 * root_det)
    radius = math.sqrt(root_det)  # √|det √Σ|
    k = 1.0 / (norm * radius)
    return Disk(float(centre_px[0]), float(centre_px[1]), radius, sigma_px,
                (float(smear_px[0]), float(smear_px[1])),
                shape=(((s00 + root_det) * k, s01 * k), (s01 * k, (s11 + root_det) * k)),
                tail=tail)


def _t3(v) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])

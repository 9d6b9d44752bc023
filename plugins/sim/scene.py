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
from typing import Mapping, Sequence

import numpy as np

from dropwatch.api import TruthKey, ViewRect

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


class DropletImage:
    """One droplet (with its satellites and ligament) in both views, and its truth."""

    def __init__(self, rig: CatadioptricRig, nozzle_um: np.ndarray, droplet: DropletSample,
                 tips_px: Mapping[str, tuple[float, float]]) -> None:
        self.nozzle_um, self.droplet = nozzle_um, droplet
        self.disks: dict[str, list[Disk]] = {}
        centres, diameters, sigmas, areas, extents = {}, {}, {}, {}, {}
        half_width_um, half_height_um = droplet.semi_axes_um()
        _, ligament_um = droplet.ligament_um(nozzle_um)
        for view in VIEWS:
            centre = rig.image_px(view, droplet.position_um)
            smear = rig.image_px(view, droplet.end_um) - rig.image_px(view, droplet.start_um)
            diameter = droplet.diameter_um * rig.scale_px_per_um(view, droplet.position_um)
            sigma = rig.blur_sigma_px(view, droplet.position_um)
            disks = []
            if droplet.present:
                tail = None
                if ligament_um > 0:
                    # Down to the droplet's centre: the part inside it is hidden by the union.
                    width = droplet.ligament_diameter_um
                    tip_u, tip_v = tips_px[view]
                    tail = Ligament(tip_u, tip_v, float(centre[0]), float(centre[1]),
                                    width * rig.scale_px_per_um(view, nozzle_um),
                                    width * rig.scale_px_per_um(view, droplet.position_um))
                body = _body_disk(rig, view, droplet.position_um, centre, half_width_um,
                                  half_height_um, sigma, smear, tail)
                disks.append(body)
                areas[view], extents[view] = body.area_px2, body.extent_px
                r_sat = droplet.satellite_diameter_um / 2.0
                sat_smear = smear * droplet.satellite_smear_ratio
                for sat in droplet.satellites_um:
                    disks.append(_body_disk(rig, view, sat, rig.image_px(view, sat), r_sat, r_sat,
                                            rig.blur_sigma_px(view, sat), sat_smear))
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
    image = DropletImage(rig, nozzle_um, droplet, tips)
    contents = [ViewContent(v, tuple(image.disks[v]), (caps[v],)) for v in VIEWS]
    return contents, image.truth


# The per-nozzle entries of Frame.truth["nozzles"]: these keys of each droplet's own truth.
NOZZLE_TRUTH_KEYS = (TruthKey.PRESENT, TruthKey.DROPLET_UM, TruthKey.STAGE_UM,
                     TruthKey.CENTRES_PX, TruthKey.DIAMETER_PX, "velocity_m_s", "volume_pl",
                     "diameter_um", TruthKey.SATELLITES, "satellites_um", "nozzle_tip_px",
                     "blur_sigma_px")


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
    for nozzle_id, index, droplet in fired:
        tip_um = all_tips_um[index]
        tips = {}
        for view in VIEWS:  # a fired tip outside the view still has an image position
            cap = caps[view].get(index)
            tips[view] = ((cap.tip_u_px, cap.tip_v_px) if cap is not None
                          else tuple(float(x) for x in rig.image_px(view, tip_um)))
        image = DropletImage(rig, tip_um, droplet, tips)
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


def _body_disk(rig: CatadioptricRig, view: str, point_um, centre_px, half_width_um: float,
               half_height_um: float, sigma_px: float, smear_px, tail=None) -> Disk:
    """The image of a spheroid (horizontal semi-axis ``half_width_um``, vertical axis
    ``half_height_um``) at ``point_um``: the ellipse J·diag(a, a, c)·(unit ball), J the view's
    observed-image Jacobian there. Its radius is that of the circle of equal area, its shape
    the unimodular rest."""
    jm = rig.image_jacobian(view, point_um) * np.array([half_width_um, half_width_um,
                                                        half_height_um])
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

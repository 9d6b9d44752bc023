"""Every droplet of a view at once: the ``fast`` detector's ``detect_all``.

Several nozzles jet together, so a view holds a row of droplets (with their satellites) below
a row of nozzle tips. The search is the cold mode's (:mod:`.fast`): the view halved down to
1/decimation, its local contrast, the blobs above a fraction of the highest contrast (found,
classified and measured in two compiled calls per view, no Python per blob). Each blob is
then, by its box:

- a **nozzle** when it touches the view's top edge: never a droplet;
- a **droplet** when droplet-sized (``min_diameter_px`` across) and a disk's shape: measured
  by the window mode's kernel at full resolution around it, exactly as the single droplet's
  cold search does (the same subpixel centroid, diameter, ``edge`` for one the view's border
  cuts), all of a view's droplets in one compiled call (:func:`measure_droplets`);
- **several** droplets merged into one blob when larger than a droplet or not a disk's shape
  (as wide as high, filling the ellipse in its box), or when its measured weights are
  elongated (:data:`MAX_ELONGATION`): reported once, with the blob's rough centre and size,
  never as one centroid;
- a **satellite** otherwise, counted for the droplet right below it (within its half-width
  across, at most :data:`SATELLITE_REACH_DIAMETERS` of its diameters above).

Neighbours are near, so each droplet's ground strips (see :mod:`.fast_window`) are kept clear
of every other blob's box (grown by its blurred skirt): they stop short of a neighbour beside
the window and of one above or below the strips' span.
"""

from __future__ import annotations

import math

import numpy as np

from dropwatch.api import DetectStatus, ViewResult

from . import fast_window
from . import window_blobs
from .window_blobs import _jit

SATELLITE_REACH_DIAMETERS = 3.0  # how far above its droplet a satellite may trail
GROWTH = 1.5  # a droplet's window grows by this when its blob reaches beyond it (twice at most)
# A measured droplet whose weights' principal variances differ by more than this ratio is two
# merged (a round droplet gives 1.0-1.05 with noise; a spheroid of aspect 1.1 about 1.2; two
# droplets 0.3 diameters apart 1.35)
MAX_ELONGATION = 1.35


@_jit
def _clear_bounds(x0, y0, x1, y1, vx0, vy0, vx1, vy1, plan, nb, own, k, gap, ext):
    """Bounds (x0, y0, x1, y1) for the ground strips of the window [x0, x1) × [y0, y1) that
    keep them clear of the grown box of every blob of the ``plan`` (``nb`` rows) but ``own``:
    a box beside the window stops them short of it, one above or below shortens their span."""
    bx0, bx1 = vx0, vx1
    by0, by1 = max(vy0, y0 - ext), min(vy1, y1 + ext)
    for b in range(nb):
        if b == own:
            continue
        a0, c0 = int(plan[b, K_X0]), int(plan[b, K_Y0])
        a1, c1 = int(plan[b, K_X1]), int(plan[b, K_Y1])
        if c1 <= by0 or c0 >= by1 or a1 <= x0 - gap - k or a0 >= x1 + gap + k:
            continue  # beyond the strips' reach
        if a0 >= x0 and a1 <= x1:
            continue  # above or below the window itself: no strip there
        if c1 > y0 and c0 < y1:  # beside the window
            if a0 + a1 < x0 + x1:
                bx0 = max(bx0, a1)
            else:
                bx1 = min(bx1, a0)
        elif c1 <= y0:
            by0 = max(by0, c1)
        else:
            by1 = min(by1, c0)
    return bx0, by0, bx1, by1


# the plan of a view's blobs (float64 rows): kind, rough centre (full-frame px), size (the
# decimated box's longer side, px), the box grown by the skirt (full-frame [x0, x1) × [y0, y1)),
# satellites counted for it, the decimated box's sides
K_KIND, K_U, K_V, K_SIZE, K_X0, K_Y0, K_X1, K_Y1, K_SATS, K_W, K_H = range(11)
K_SIZE_COLS = 11
NOZZLE, DROPLET, MERGED, SATELLITE = 0.0, 1.0, 2.0, 3.0


@_jit
def plan_view(contrast, level, d, vx0, vy0, dmin, biggest, pad, runs, parent, blobs, row_ext,
              plan, drops):
    """The blobs of the decimated ``contrast`` above ``level`` (its runs above the level and the
    window mode's union–find, :mod:`.window_blobs`), each classified into ``plan`` (see K_*),
    the droplets' rows into ``drops``; returns the number of blobs, of droplets and of merged
    blobs, and the largest droplet's size. A blob touching the top edge is a nozzle; one larger
    than ``biggest`` (small px) or droplet-sized (``dmin`` px across) but no disk's shape is
    several droplets merged; a droplet-sized disk is a droplet; anything else a satellite,
    counted for the droplet right below it. Raises (ValueError) on scratch too short for the
    contrast image (:func:`.window_blobs.check_scratch`; ``row_ext`` a row per contrast row,
    ``plan`` and ``drops`` MAX_BLOBS rows). A disk's shape is :func:`.fast_window.disk_shaped`
    of its pixel count (the single droplet's search tests its contour's area the same way)."""
    h, w = contrast.shape
    window_blobs.check_scratch(h, w, runs, parent, blobs)
    if row_ext.shape[0] < h or plan.shape[0] < window_blobs.MAX_BLOBS \
            or plan.shape[1] < K_SIZE_COLS or drops.shape[0] < window_blobs.MAX_BLOBS:
        raise ValueError("plan_view: row_ext needs a row per contrast row, plan and drops "
                         "MAX_BLOBS rows")
    window_blobs.row_extremes_into(contrast, 0, 0, w, h, False, row_ext)
    nr = window_blobs.threshold_runs(contrast, level, row_ext, runs)
    nb = window_blobs.label_blobs(runs, nr, parent, blobs)
    for b in range(nb):
        x0, y0 = blobs[b, window_blobs.B_X0], blobs[b, window_blobs.B_Y0]
        x1, y1 = blobs[b, window_blobs.B_X1] + 1.0, blobs[b, window_blobs.B_Y1] + 1.0
        bw, bh = x1 - x0, y1 - y0
        hi = max(bw, bh)
        size = d * hi
        disk = fast_window.disk_shaped(bw, bh, blobs[b, window_blobs.B_N], bw * bh)
        if y0 == 0.0:
            kind = NOZZLE
        elif hi > biggest or (size >= dmin and not disk):
            kind = MERGED
        elif size >= dmin:
            kind = DROPLET
        else:
            kind = SATELLITE
        k = plan[b]
        k[K_KIND], k[K_SIZE], k[K_SATS], k[K_W], k[K_H] = kind, size, 0.0, bw, bh
        k[K_U], k[K_V] = vx0 + d * (x0 + 0.5 * bw) - 0.5, vy0 + d * (y0 + 0.5 * bh) - 0.5
        k[K_X0], k[K_Y0] = vx0 + d * x0 - pad, vy0 + d * y0 - pad
        k[K_X1], k[K_Y1] = vx0 + d * x1 + pad, vy0 + d * y1 + pad
    for s in range(nb):  # each satellite counts for the nearest droplet right below it
        if plan[s, K_KIND] != SATELLITE:
            continue
        best, which = math.inf, -1
        for t in range(nb):
            if plan[t, K_KIND] != DROPLET:
                continue
            dv = plan[t, K_V] - plan[s, K_V]
            if (abs(plan[s, K_U] - plan[t, K_U]) <= 0.5 * plan[t, K_SIZE] and dv > 0.0
                    and dv <= SATELLITE_REACH_DIAMETERS * plan[t, K_SIZE] and dv < best):
                best, which = dv, t
        if which >= 0:
            plan[which, K_SATS] += 1.0
    nd = nm = 0
    largest = 0.0
    for b in range(nb):
        if plan[b, K_KIND] == DROPLET:
            drops[nd] = b
            nd += 1
            largest = max(largest, plan[b, K_SIZE])
        elif plan[b, K_KIND] == MERGED:
            nm += 1
    return nb, nd, nm, largest


@_jit
def measure_droplets(image, plan, nb, drops, margin, view, sp, p, runs, parent, blobs, g, out):
    """Window mode around each droplet ``drops[t]`` of the ``plan`` (``nb`` rows) in one
    compiled call: its window is the square of half-side size/2 + ``margin`` about its rough
    centre inside ``view`` (x0, y0, x1, y1), GROWTH times as wide while its blob reaches
    beyond it, twice at most (the cold search doubles it once: a blurred mirror view's droplet
    usually needs less, and the window's area is the kernel's cost), its ground strips clear
    of every other blob's box;
    ``sp`` is (strip, gap, extend, rows) px, ``p`` the kernel's parameters (its seed and
    satellites set per droplet), ``g`` geometry scratch. ``out[t]`` =
    :func:`.fast_window.window_kernel`'s result, status -1 for a window the view's edge cuts
    below 8 px. Raises (ValueError) on arrays too short for what they index, a view beyond
    the frame, or scratch too small for a window (the kernel's own checks)."""
    ih, iw = image.shape
    if view.shape[0] < 4 or sp.shape[0] < 4 or g.shape[0] < fast_window.G_SIZE \
            or p.shape[0] < fast_window.P_SIZE or out.shape[0] < drops.shape[0] \
            or out.shape[1] < 8 or nb > plan.shape[0] or plan.shape[1] < K_SIZE_COLS:
        raise ValueError("measure_droplets: view, strips, geometry, parameters, plan or out "
                         "too short")
    vx0, vy0, vx1, vy1 = view[0], view[1], view[2], view[3]
    if not (0 <= vx0 <= vx1 <= iw and 0 <= vy0 <= vy1 <= ih):
        raise ValueError("measure_droplets: the view reaches beyond the frame")
    for t in range(drops.shape[0]):
        if not 0 <= drops[t] < nb:
            raise ValueError("measure_droplets: a droplet's row beyond the plan's blobs")
    for t in range(drops.shape[0]):
        b = drops[t]
        cx, cy = plan[b, K_U], plan[b, K_V]
        half = 0.5 * plan[b, K_SIZE] + margin
        p[fast_window.P_SEED_U], p[fast_window.P_SEED_V] = cx, cy
        p[fast_window.P_SATELLITES] = plan[b, K_SATS]
        for _ in range(3):
            wx0, wy0 = max(int(cx - half), vx0), max(int(cy - half), vy0)
            wx1 = min(int(math.ceil(cx + half)) + 1, vx1)
            wy1 = min(int(math.ceil(cy + half)) + 1, vy1)
            if wx1 - wx0 < 8 or wy1 - wy0 < 8:
                out[t, 0] = -1.0
                break
            bx0, by0, bx1, by1 = _clear_bounds(wx0, wy0, wx1, wy1, vx0, vy0, vx1, vy1, plan, nb,
                                               b, sp[0], sp[1], sp[2])
            fast_window.geometry_into(g, wx0, wy0, wx1, wy1, bx0, by0, bx1, by1, sp[0], sp[1],
                                      sp[2], sp[3], vx0, vy0, vx1, vy1)
            status, code, u, v, diameter, peak, sats, count = fast_window.window_kernel(
                image, g, p, runs, parent, blobs)
            o = out[t]
            o[0], o[1], o[2], o[3], o[4], o[5], o[6], o[7] = (status, code, u, v, diameter,
                                                              peak, sats, count)
            if status == fast_window.OK:
                o[7] = elongation(blobs, parent[0])
                if o[7] > MAX_ELONGATION:
                    o[0] = -2.0  # droplets merged into one round-enough blob
            if not (status == fast_window.EDGE and code == fast_window.M_BEYOND):
                break
            half *= GROWTH


@_jit
def elongation(blobs, i):
    """The ratio of the larger to the smaller principal variance of blob ``i``'s weights (1
    for a disk; two droplets merged side by side 0.4 diameters apart give about 1.5)."""
    m00 = blobs[i, window_blobs.B_M00]
    if not m00 > 0.0:
        return 1.0
    u, v = blobs[i, window_blobs.B_M10] / m00, blobs[i, window_blobs.B_M01] / m00
    a = blobs[i, window_blobs.B_M20] / m00 - u * u
    c = blobs[i, window_blobs.B_M02] / m00 - v * v
    b = blobs[i, window_blobs.B_M11] / m00 - u * v
    half_gap = math.sqrt(0.25 * (a - c) ** 2 + b * b)
    lo = 0.5 * (a + c) - half_gap
    return (0.5 * (a + c) + half_gap) / lo if lo > 0.0 else math.inf


# an ok result's fields but the measured ones (what ViewResult's own __init__ would set: a
# frame of a head makes one per droplet, and the call is a third of the cost of making one)
_OK_FIELDS = {**vars(ViewResult("", DetectStatus.OK)), "status": DetectStatus.OK}


def measure_view(det, image, view, dark: bool, scale: float,
                 frame_small=None) -> list[ViewResult]:
    """Every droplet (and merged blob) of one full ``view`` for the detector ``det`` (its
    settings, scratch and decimated search), ``image`` C-contiguous (see the module);
    ``frame_small``: the whole frame already decimated, or None (the view halves its own)."""
    s = det.settings
    found = det._decimated(image, view, dark, scale, frame_small)
    if isinstance(found, ViewResult):
        return []  # nothing above the minimum contrast (or a view too small): no droplet
    contrast, _, bounds, top = found
    d = s.decimation
    floor = s.min_contrast_grey8 * scale
    level = max(floor, s.cold_threshold_fraction * top)
    sh, sw = contrast.shape
    det._reserve(sh * (sw // 2 + 1))
    plan, row_ext, drops, sp, g, res = det._many_scratch(sh)
    biggest = (det.max_diameter_px + 2 * d) / d  # a droplet's blob's side, small px
    pad = s.cold_margin_px // 2  # a blob's blurred skirt beyond its decimated box
    args = (d, bounds[0], bounds[1], det.min_diameter_px, biggest, pad, det._runs, det._parent,
            det._blobs, row_ext, plan, drops)
    nb, nd, nm, largest = plan_view(contrast, level, *args)
    if level > floor and nd == 0:
        # as the single droplet's search: faint droplets beside a dark nozzle show at the
        # minimum contrast only
        nb, nd, nm, largest = plan_view(contrast, floor, *args)
    results = []
    if nm:
        for b in np.flatnonzero(plan[:nb, K_KIND] == MERGED):
            k = plan[b]
            results.append(ViewResult(
                view.name, DetectStatus.SEVERAL, float(k[K_U]), float(k[K_V]),
                float(k[K_SIZE]),
                message=f"a blob of {int(d * k[K_W])}×{int(d * k[K_H])} px that is no single "
                        "droplet's disk: droplets merged (too close in this view)"))
    if nd == 0:
        return results
    # the widest window, grown twice
    side = int(GROWTH * GROWTH * (largest + 2 * s.cold_margin_px)) + 3
    det._reserve(side * (side // 2 + 1))
    p = det._params_for(dark, scale)
    measure_droplets(image, plan, nb, drops[:nd], float(s.cold_margin_px),
                     np.array(bounds, np.int64), sp, p.copy(), det._runs, det._parent,
                     det._blobs, g, res)
    drops, res = drops[:nd], res[:nd]
    make, name, none = det._result, view.name, DetectStatus.NONE
    new, ok_fields = object.__new__, {**_OK_FIELDS, "view": name}
    for t, r in enumerate(res.tolist()):
        if r[0] == 0.0:  # ok, the usual case: its fields set in one write, no __init__ call
            o = new(ViewResult)
            o.__dict__.update(ok_fields, u_px=r[2], v_px=r[3], diameter_px=r[4], contrast=r[5],
                              satellites=int(r[6]))
            results.append(o)
        elif r[0] == fast_window.SEVERAL:  # another droplet inside its window: where it was
            k = plan[drops[t]]
            results.append(ViewResult(name, DetectStatus.SEVERAL, float(k[K_U]), float(k[K_V]),
                                      float(k[K_SIZE]), contrast=r[5],
                                      message=f"{int(r[7])} droplet-sized blobs in the window: "
                                              "droplets too close in this view"))
        elif r[0] > 0.0:  # edge, or none (too small or large, too faint): left out
            made = make(name, (int(r[0]), int(r[1]), *r[2:6], r[6], 0.0), p)
            if made.status is not none:
                results.append(made)
        elif r[0] == -2.0:
            results.append(ViewResult(
                view.name, DetectStatus.SEVERAL, r[2], r[3], r[4], contrast=r[5],
                message=f"a blob {r[7]:.2f} times as long as wide in its variances: droplets "
                        "merged (too close in this view)"))
    return results

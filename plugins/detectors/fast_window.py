"""Window mode of the ``fast`` detector, compiled: one call per window, no Python per pixel.

:func:`window_kernel` is a pure function of arrays (the frame, the window's geometry, the
settings) compiled by numba; it writes only the scratch arrays it is given. It does in one call
what the steps in :mod:`dropwatch_plugins.detectors.fast` describe: the ground's plane from four
half-strips, the peak contrast, the weights, the 8-connected blobs with their moments, the
droplet's pick, the corrected centroid and the diameter. :func:`window_geometry` turns a window
and the rig's view holding it into the geometry array the kernel reads.

The weights are floating point (not rounded to grey levels), and each blob's moments are its own
pixels' (another blob's pixels in its box do not count).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .window_blobs import (B_HI, B_M00, B_M01, B_M02, B_M10, B_M11, B_M20, B_N, B_PX,
                           B_PXX, B_PXY, B_PY, B_PYY, B_X0, B_X1, B_Y0, B_Y1,
                           _jit, blob_peak, check_scratch, label_blobs,
                           row_extremes_into, weight_runs)

# status codes the kernel returns, and which message goes with them
OK, NONE, EDGE, SEVERAL = 0, 1, 2, 3
M_NONE, M_LOW_PEAK, M_NO_WEIGHT, M_SMALL, M_LARGE, M_WINDOW_EDGE, M_VIEW_EDGE, M_BEYOND, \
    M_SEVERAL = range(9)

# the geometry array (float64): where each quantity sits
G_X0, G_Y0, G_X1, G_Y1 = 0, 1, 2, 3  # the window, full-frame pixels [x0, x1) × [y0, y1)
G_STRIPS = 4  # 4 half-strips × (row0, row1, col0, col1, 1 / pixel count): left upper, left
# lower, right upper, right lower
G_KX, G_KY, G_DXC, G_DYC = 24, 25, 26, 27  # strip means → gradient; strips' middle → centre
G_VX0, G_VY0, G_VX1, G_VY1 = 28, 29, 30, 31  # the view holding the window (its border ≠ edge)
G_SIZE = 32

# the parameter array (float64)
P_FRACTION, P_FLOOR, P_RATIO, P_MIN_SAT, P_DMIN, P_DMAX, P_SHADE, P_BLACK, P_GROUND, P_DARK, \
    P_SEED_U, P_SEED_V, P_SATELLITES = range(13)
P_SIZE = 13

_INV_PI = 1.0 / math.pi


@njit(cache=True, nogil=True)
def _strip(x0, x1, bx0, bx1, k, gap, left):
    """Columns [a, b) of the ground strip ``k`` wide, ``gap`` left (or right) of the window's
    columns [x0, x1), inside the allowed columns [bx0, bx1): as far out as there is room for, or
    the window's own two outer columns when there is less than two columns of room."""
    if left:
        if x0 - gap - k >= bx0:
            return x0 - gap - k, x0 - gap
        if x0 - bx0 >= 2:
            return bx0, bx0 + min(k, x0 - bx0)
        return x0, x0 + 2
    if x1 + gap + k <= bx1:
        return x1 + gap, x1 + gap + k
    if bx1 - x1 >= 2:
        return bx1 - min(k, bx1 - x1), bx1
    return x1 - 2, x1


def window_geometry(x0: int, y0: int, x1: int, y1: int, bounds: tuple[int, int, int, int],
                    strip_px: int, gap_px: int, extend_px: int, rows_px: int = 0,
                    view: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """The geometry array of the window [x0, x1) × [y0, y1) (full-frame pixels) whose ground may
    be sampled inside ``bounds`` (x0, y0, x1, y1): the window, its four ground half-strips and
    the coefficients that turn their means into the ground's level at the window's centre and
    its gradient; ``view`` (default: the window) is the view whose border is not the window's.

    The strips span the window's rows and ``extend_px`` more above and below; each half-strip
    is the top (bottom) ``rows_px`` rows of that span, or its upper (lower) half when ``rows_px``
    is 0 or the span is shorter than twice it. The ends of the span give the vertical gradient
    its longest lever from the fewest rows (each row is a separate read of the frame)."""
    g = np.zeros(G_SIZE)
    vx0, vy0, vx1, vy1 = view if view is not None else (x0, y0, x1, y1)
    geometry_into(g, int(x0), int(y0), int(x1), int(y1), *(int(b) for b in bounds),
                  int(strip_px), int(gap_px), int(extend_px), int(rows_px or 0), int(vx0),
                  int(vy0), int(vx1), int(vy1))
    return g


DISK_ASPECT = 1.15  # a disk's box: its longer side at most this times the shorter + 1 px
DISK_FILL = 0.8  # and its area at least this fraction of the ellipse in its box


@njit(cache=True, nogil=True)
def disk_shaped(w, h, area, box_area):
    """Whether a decimated blob of box sides ``w`` × ``h`` has a disk's shape: as wide as high
    and its ``area`` filling the ellipse of ``box_area`` (the box's, as the area is measured:
    (w − 1)(h − 1) for a contour through the boundary pixels' centres, w·h for a pixel count).
    A ligament or a touching satellite stretches the box, two merged droplets leave its
    corners empty; below 6 px a side the outline is too coarse to tell, and a blob passes."""
    lo, hi = min(w, h), max(w, h)
    if lo < 6:
        return True
    return hi <= DISK_ASPECT * lo + 1 and area >= DISK_FILL * math.pi / 4 * box_area


@njit(cache=True, nogil=True)
def geometry_into(g, x0, y0, x1, y1, bx0, by0, bx1, by1, strip_px, gap_px, extend_px, rows_px,
                  vx0, vy0, vx1, vy1):
    """:func:`window_geometry` into ``g`` (G_SIZE float64), compiled: the many-droplet search
    places a window per droplet in one call. Plain IEEE arithmetic (no fast-math), so the
    geometry is the same number for number whichever way it is made."""
    inside = bx0 == x0 and by0 == y0 and bx1 == x1 and by1 == y1
    k = 2 if inside else strip_px
    gap = 0 if inside else gap_px
    ext = 0 if inside else extend_px
    la, lb = _strip(x0, x1, bx0, bx1, k, gap, True)
    ra, rb = _strip(x0, x1, bx0, bx1, k, gap, False)
    ya, yb = max(y0 - ext, by0), min(y1 + ext, by1)
    ym = (ya + yb) // 2
    if ym <= ya:  # a window too flat for halves: both "halves" are the whole strip
        ym = yb
    xl, xr = 0.5 * (la + lb - 1), 0.5 * (ra + rb - 1)
    u0, u1 = ya, ym
    l0, l1 = (ym, yb) if yb > ym else (ya, ym)
    if rows_px > 0 and not inside and yb - ya >= 2 * rows_px:
        u0, u1, l0, l1 = ya, ya + rows_px, yb - rows_px, yb
    yt, ybt = 0.5 * (u0 + u1 - 1), 0.5 * (l0 + l1 - 1)
    g[:] = 0.0
    g[G_X0], g[G_Y0], g[G_X1], g[G_Y1] = x0, y0, x1, y1
    i = G_STRIPS
    for side in range(2):
        a, b = (la, lb) if side == 0 else (ra, rb)
        for half in range(2):
            r0, r1 = (u0, u1) if half == 0 else (l0, l1)
            g[i], g[i + 1], g[i + 2], g[i + 3] = r0, r1, a, b
            g[i + 4] = 1.0 / ((r1 - r0) * (b - a))
            i += 5
    g[G_KX] = 0.5 / (xr - xl) if xr > xl else 0.0
    g[G_KY] = 0.5 / (ybt - yt) if ybt > yt else 0.0
    xc, yc = 0.5 * (x1 - x0 - 1), 0.5 * (y1 - y0 - 1)  # the window's centre, window pixels
    # the strips' mean is the ground at their middle; its offset to the window's centre
    g[G_DXC], g[G_DYC] = x0 + xc - 0.5 * (xl + xr), y0 + yc - 0.5 * (yt + ybt)
    g[G_VX0], g[G_VY0], g[G_VX1], g[G_VY1] = vx0, vy0, vx1, vy1




@_jit
def _strip_mean(image, g, at):
    """The mean grey level of the half-strip at ``g[at:at + 5]``."""
    r0, r1, c0, c1 = int(g[at]), int(g[at + 1]), int(g[at + 2]), int(g[at + 3])
    s = 0
    for y in range(r0, r1):
        row = image[y, c0:c1]  # a contiguous row: its loop vectorises
        for x in range(row.shape[0]):
            s += row[x]
    return s * g[at + 4]


@_jit
def _ground(image, g):
    """The mean grey levels of the four half-strips of the geometry ``g`` (left upper, left
    lower, right upper, right lower)."""
    return (_strip_mean(image, g, G_STRIPS), _strip_mean(image, g, G_STRIPS + 5),
            _strip_mean(image, g, G_STRIPS + 10), _strip_mean(image, g, G_STRIPS + 15))


@_jit
def check_window(image, g, p):
    """Raise unless the geometry ``g`` and parameters ``p`` are whole and the window and its
    ground strips lie inside ``image``: the compiled loops read them unchecked."""
    if g.shape[0] < G_SIZE or p.shape[0] < P_SIZE:
        raise ValueError("fast detector: geometry or parameter array too short")
    ih, iw = image.shape
    if not (0 <= g[G_X0] < g[G_X1] <= iw and 0 <= g[G_Y0] < g[G_Y1] <= ih):
        raise ValueError("fast detector: the window reaches beyond the frame")
    for at in range(G_STRIPS, G_STRIPS + 20, 5):
        if not (0 <= g[at] < g[at + 1] <= ih and 0 <= g[at + 2] < g[at + 3] <= iw):
            raise ValueError("fast detector: a ground strip reaches beyond the frame")


@_jit
def window_kernel(image, g, p, runs, parent, blobs):
    """Window mode on ``image`` (2-D uint8/uint16, C-contiguous) in the window of geometry ``g``
    with the parameters ``p`` (grey levels already on the frame's scale). ``runs`` (float64,
    at least h·(w + 1)/2 × R_SIZE), ``parent`` (int64, as many) and ``blobs`` (float64,
    MAX_BLOBS × B_SIZE) are scratch. Returns (status, message, u, v, diameter, peak contrast,
    satellites, count): full-frame centroid; ``count`` is the number of droplet-sized blobs for
    SEVERAL. On an ok or edge return ``parent[0]`` is the droplet's row of ``blobs``. Raises
    (ValueError) on a window or strip beyond the frame or scratch too small for the window
    (:func:`check_window`, :func:`check_scratch`): nothing is written beyond the arrays."""
    nan = np.nan
    check_window(image, g, p)
    x0, y0, x1, y1 = int(g[G_X0]), int(g[G_Y0]), int(g[G_X1]), int(g[G_Y1])
    w, h = x1 - x0, y1 - y0
    check_scratch(h, w, runs, parent, blobs)
    dark = p[P_DARK] > 0.5
    floor = p[P_FLOOR]
    sats_in = p[P_SATELLITES]
    # 1. the ground: its level at the window's centre and its gradient
    lt, lbm, rt, rbm = _ground(image, g)
    gx = g[G_KX] * (rt + rbm - lt - lbm)
    gy = g[G_KY] * (lbm + rbm - lt - rt)
    gc = 0.25 * (lt + lbm + rt + rbm) + gx * g[G_DXC] + gy * g[G_DYC]
    xc, yc = 0.5 * (w - 1), 0.5 * (h - 1)
    # 2. the peak contrast, against the ground's plane at the extreme pixel
    # parent is scratch here
    extreme, ex, ey = row_extremes_into(image, x0, y0, x1, y1, dark, parent)
    plane = gc + gx * (ex - xc) + gy * (ey - yc)
    peak = plane - float(extreme) if dark else float(extreme) - plane
    if not peak >= floor:
        return NONE, M_LOW_PEAK, nan, nan, nan, max(peak, 0.0), sats_in, 0.0
    # 3. the weights: contrast above the cut, against the ground's level at the window's centre;
    # the cut stays at least half the minimum contrast above the ground's plane everywhere
    t = p[P_FRACTION] * peak
    low = 0.5 * floor + abs(gx) * xc + abs(gy) * yc
    if t < low:
        t = low
    # 4. the blobs: runs of weighted pixels, row after row, joined where they touch
    level = (gc - t) if dark else (gc + t)
    nr = weight_runs(image, x0, y0, w, h, dark, level, floor - t, parent, runs)
    nb = label_blobs(runs, nr, parent, blobs)
    seed_u, seed_v = p[P_SEED_U], p[P_SEED_V]
    if nb == 0:  # cannot happen (the peak pixel has weight), but never fail
        return NONE, M_NO_WEIGHT, nan, nan, nan, peak, sats_in, 0.0
    # the droplet: the blob holding the seed (else the nearest to it), or the heaviest clear of
    # the border and droplet-sized, or the heaviest
    i = 0
    if nb > 1:
        if seed_u == seed_u:  # a seed (not NaN)
            su, sv = seed_u - x0, seed_v - y0
            best = np.inf
            for j in range(nb):
                dx = max(blobs[j, B_X0] - su, 0.0, su - blobs[j, B_X1])
                dy = max(blobs[j, B_Y0] - sv, 0.0, sv - blobs[j, B_Y1])
                if dx * dx + dy * dy < best:
                    best, i = dx * dx + dy * dy, j
        else:
            dmin = p[P_DMIN]
            best = -1.0
            for j in range(nb):
                clear = (blobs[j, B_X0] > 0 and blobs[j, B_Y0] > 0 and blobs[j, B_X1] < w - 1
                         and blobs[j, B_Y1] < h - 1
                         and blobs[j, B_X1] - blobs[j, B_X0] + 1 >= dmin
                         and blobs[j, B_Y1] - blobs[j, B_Y0] + 1 >= dmin)
                if clear and blobs[j, B_M00] > best:
                    best, i = blobs[j, B_M00], j
            if best < 0.0:
                for j in range(nb):
                    if blobs[j, B_M00] > best:
                        best, i = blobs[j, B_M00], j
    satellites = sats_in
    if nb > 1:
        # the other blobs clear of the window's border (one cut by it, such as the nozzle
        # reaching in, is left to the full view's search): a second droplet if of comparable
        # weight, else a satellite if its peak contrast reaches the minimum (not noise)
        big, n_sat = 0, 0
        heaviest = blobs[i, B_M00]
        for j in range(nb):
            if j == i or blobs[j, B_X0] == 0 or blobs[j, B_Y0] == 0 \
                    or blobs[j, B_X1] == w - 1 or blobs[j, B_Y1] == h - 1:
                continue
            if blobs[j, B_M00] > p[P_RATIO] * heaviest:
                big += 1
            elif ((blobs[j, B_X1] - blobs[j, B_X0] + 1) * (blobs[j, B_Y1] - blobs[j, B_Y0] + 1)
                  >= p[P_MIN_SAT] and blobs[j, B_HI] > 0.0):
                n_sat += 1
        if big > 0:
            return SEVERAL, M_SEVERAL, nan, nan, nan, peak, float(n_sat), float(1 + big)
        if n_sat > satellites:
            satellites = float(n_sat)
        # the peak may have been another blob's (a darker nozzle)
        peak = blob_peak(image, x0, y0, dark, level, runs, nr, i) + t
    status, message = OK, M_NONE
    bx0, by0, bx1, by1 = blobs[i, B_X0], blobs[i, B_Y0], blobs[i, B_X1], blobs[i, B_Y1]
    if bx0 == 0 or by0 == 0 or bx1 == w - 1 or by1 == h - 1:
        status, message = EDGE, M_WINDOW_EDGE
        if not (g[G_VX0] == x0 and g[G_VY0] == y0 and g[G_VX1] == x1 and g[G_VY1] == y1):
            on_view = ((bx0 == 0 and x0 == g[G_VX0]) or (by0 == 0 and y0 == g[G_VY0])
                       or (bx1 == w - 1 and x1 == g[G_VX1]) or (by1 == h - 1 and y1 == g[G_VY1]))
            message = M_VIEW_EDGE if on_view else M_BEYOND
    parent[0] = i  # the droplet's blob, for a caller reading its moments (parent is scratch)
    # 5. the centroid of the weights, corrected for the ground's plane and the shading
    m00 = blobs[i, B_M00]
    if not m00 > 0.0:
        return NONE, M_NO_WEIGHT, nan, nan, nan, peak, satellites, 0.0
    n = blobs[i, B_N]
    px, py = blobs[i, B_PX], blobs[i, B_PY]
    inv = 1.0 / m00
    u, v = blobs[i, B_M10] * inv, blobs[i, B_M01] * inv
    # the weights took the ground's level at the window's centre, not its plane: to first order
    # each pixel's weight lacks g·(x − centre) (dark; bright: has it too much)
    sxu = blobs[i, B_PXX] - (u + xc) * px + xc * u * n  # Σ (x − xc)(x − u)
    syv = blobs[i, B_PYY] - (v + yc) * py + yc * v * n  # Σ (y − yc)(y − v)
    sxv = blobs[i, B_PXY] - v * px - xc * py + xc * v * n  # Σ (x − xc)(y − v)
    syu = blobs[i, B_PXY] - u * py - yc * px + yc * u * n  # Σ (y − yc)(x − u)
    sign = 1.0 if dark else -1.0
    du = sign * (gx * sxu + gy * syu) * inv
    dv = sign * (gx * sxv + gy * syv) * inv
    # the shading: the contrast scales with the light, the ground's level above black
    if p[P_SHADE] > 0.5:
        light = gc + gx * (u - xc) + gy * (v - yc) - p[P_BLACK]
        if light >= p[P_GROUND]:
            rx, ry = gx / light, gy / light
            # Σ c (x − u)² etc. of the contrast c = weight + t over the droplet's pixels
            mu20 = blobs[i, B_M20] - u * blobs[i, B_M10] + t * (blobs[i, B_PXX] - 2 * u * px
                                                                 + u * u * n)
            mu02 = blobs[i, B_M02] - v * blobs[i, B_M01] + t * (blobs[i, B_PYY] - 2 * v * py
                                                                 + v * v * n)
            mu11 = blobs[i, B_M11] - u * blobs[i, B_M01] + t * (blobs[i, B_PXY] - u * py - v * px
                                                                 + u * v * n)
            du -= (rx * mu20 + ry * mu11) * inv
            dv -= (rx * mu11 + ry * mu02) * inv
    u += du
    v += dv
    # 6. the diameter of the disk whose area is the droplet's integrated contrast over its peak
    diameter = 2.0 * math.sqrt((m00 + t * n) / peak * _INV_PI)
    if status == OK and not (p[P_DMIN] <= diameter <= p[P_DMAX]):
        return NONE, (M_SMALL if diameter < p[P_DMIN] else M_LARGE), nan, nan, diameter, peak, \
            satellites, 0.0
    return status, message, x0 + u, y0 + v, diameter, peak, satellites, 0.0


@_jit
def window_pair_kernel(image, g_a, g_b, p, runs, parent, blobs):
    """:func:`window_kernel` on two windows (the two views of one frame) in one call: the
    tracking loop's case, one dispatch from Python instead of two."""
    return (window_kernel(image, g_a, p, runs, parent, blobs),
            window_kernel(image, g_b, p, runs, parent, blobs))


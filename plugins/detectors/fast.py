"""The ``fast`` detector: the monitoring loop's hot path, a few OpenCV calls per view.

The loop calls it with small **windows** (tracking mode: a square of ``tracking_window_px``
around the last droplet, named ``real``/``mirror``) and, on a miss, with the full **views**. A
view of at most ``window_max_px`` on both sides is searched as a window, a larger one cold. No
Python loop runs over pixels, no copy of the frame is made (OpenCV reads numpy views of it), and
the arrays OpenCV writes are scratch buffers kept per shape in the detector object.

Window mode (per view; ~9 OpenCV calls on the quick path):

1. the ground: the means of four half-strips (upper and lower halves of a strip
   ``ground_strip_px`` wide, ``ground_gap_px`` left and right of the window, reaching
   ``ground_extend_px`` above and below it) give its level and gradient (a plane) at the
   window. They lie inside the rig's view of the window's name when the detector knows the views
   (the ``RigContext`` its factory gets), else they are the window's own two outer columns on
   each side. The strips are beside the droplet; the nozzle and satellites are above it;
2. the peak contrast (``cv2.minMaxLoc``): ground − darkest pixel (``dark``) or brightest pixel
   − ground (``bright``); below ``min_contrast_grey8`` the view is ``none``;
3. the weights in one saturating ``cv2.addWeighted``: contrast − ``weight_fraction`` × peak,
   zero below, so a weight starts continuously. The contrast is taken against one ground level
   (the window's centre's), so the cut is kept at least half the minimum contrast above the
   ground's plane everywhere in the window (noise and a steep vignetting stay below it);
4. the blobs. Quick path: the weighted pixels fill their bounding box (``cv2.boundingRect``,
   ``cv2.countNonZero``) like one disk and are not spread like two blobs, clear of the
   window's border. Otherwise ``cv2.findContours``: the droplet is the heaviest blob clear of
   the border (in cold mode, the one at the coarse position); another blob inside the window is
   a second droplet (``several``) when it weighs more than ``several_weight_ratio`` of the
   droplet, else a satellite if its peak contrast reaches the minimum; blobs cut by the
   window's border (the nozzle reaching in) are left to the full view's search. The droplet
   touching the window's border is ``edge`` (the loop then searches the full views);
5. ``cv2.moments`` of the weights in the droplet's box (another blob masked out only if it
   reaches into the box): the intensity-weighted centroid, corrected in closed form from the
   same moments for the ground's plane (the weights took one level) and, with
   ``shading_correction``, for the shading of the light across the droplet (its contrast scales
   with the light, which the ground's level above ``black_level_grey8`` measures; a front-lit
   ground must be ``min_ground_grey8`` above black for that);
6. the diameter of the disk whose area is the droplet's integrated contrast over its peak (its
   area for a disk of even contrast, whatever the blur; from the moments, no extra call).

Cold mode (a full view): halve the view log2(``decimation``) times with ``cv2.INTER_AREA``
(into buffers kept per view shape); take the local ground as a running max (``dark``) or min
(``bright``) over a square wider than ``max_diameter_px`` (``cv2.dilate``/``cv2.erode``);
threshold that contrast at ``cold_threshold_fraction`` of its highest value (at least the
minimum contrast; at the minimum contrast when that finds no droplet-sized blob, e.g. a faint
droplet below a dark nozzle) and find the blobs (``cv2.findContours``). A blob touching the
view's top edge is the nozzle; the heaviest other (by its contrast) is the droplet, the other
free ones are satellites, or ``several`` if one weighs more than ``several_weight_ratio`` of it.
Then window mode at full resolution around the droplet's blob, ``cold_margin_px`` wider on
each side, inside the view (once more twice as wide if the blob reaches beyond it).

Frames are 2-D ``uint8`` or ``uint16`` (anything else is ``error``); grey-level settings are on
the 8-bit scale and scaled by 257 for 16-bit frames. A droplet whose diameter is outside
``min_diameter_px``–``max_diameter_px`` is ``none``. ``circularity`` and ``sigma_px`` stay NaN.
The detector keeps only scratch buffers and cached window geometry between calls: its results
are a function of its inputs (and of the rig's views).

Measured on the simulated rig (default frames: nozzle, satellite, vignetting, defocused mirror):
centroid errors ~0.005 px (direct) and ~0.01 px (mirror) mean, under 0.03 px at most, in
windows and cold, both polarities, 8 and 16 bits (as ``paper`` and ``weighted``); on one core
of the development machine ~32 µs for two 48 px windows, ~70 µs for two 96 px windows holding
satellites (the contour path), ~110–140 µs for both full views cold.
"""

from __future__ import annotations

import math
from typing import Literal, Sequence

import cv2
import numpy as np
from pydantic import Field

from dropwatch import Registration, RigContext, Settings, hookimpl
from dropwatch.types import DetectStatus, Polarity, ViewRect, ViewResult

_OK, _NONE, _EDGE = DetectStatus.OK, DetectStatus.NONE, DetectStatus.EDGE
_SEVERAL, _ERROR = DetectStatus.SEVERAL, DetectStatus.ERROR
_NAN = float("nan")
_INV_PI = 1.0 / math.pi
_INV_4PI = 1.0 / (4.0 * math.pi)
_SCALE = {np.dtype(np.uint8): 1.0, np.dtype(np.uint16): 257.0}

# OpenCV entry points bound once (a global lookup is cheaper than an attribute lookup).
_sum = cv2.sumElems
_minmax = cv2.minMaxLoc
_addw = cv2.addWeighted
_compare = cv2.compare
_contours = cv2.findContours
_rect = cv2.boundingRect
_moments = cv2.moments
_count = cv2.countNonZero
_GT = cv2.CMP_GT
_EXTERNAL, _SIMPLE = cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE

# The quick path of window mode takes the weighted pixels as one blob when they fill at least
# QUICK_FILL of their bounding box (a disk fills π/4 ≈ 0.785 of it; a droplet with a satellite
# 32 px away, ~0.45–0.55) and their spread 2π·J/n is at most QUICK_SPREAD (≤ 0.9 for one blob,
# J the second moment about the centroid, n the pixel count). Otherwise the blobs are separated
# (cv2.findContours): the same result for one blob, only slower.
QUICK_FILL = 0.7
QUICK_SPREAD = 1.0
MAX_BUFFERS = 64  # scratch buffer shapes kept (the cold mode's windows vary in size)
_BEYOND = ("the droplet's blob reaches beyond its search window (larger or more blurred than "
           "max_diameter_px, or merged with another blob)")


class FastDetectorSettings(Settings):
    window_max_px: int = Field(
        128, ge=16,
        description="A view at most this many pixels wide and high is a tracking window (window "
                    "mode); a larger one is searched whole (cold mode), pixels.")
    weight_fraction: float = Field(
        0.1, gt=0, lt=0.5,
        description="Each pixel weighs its contrast minus this fraction of the peak contrast "
                    "(zero below) in the intensity-weighted centroid; the cut is kept at least "
                    "half the minimum contrast above the ground everywhere in the window.")
    min_contrast_grey8: float = Field(
        12.0, gt=0,
        description="A droplet's peak contrast must reach this many grey levels on the 8-bit "
                    "scale (×257 for 16-bit frames); less is 'none'. Keep it above the noise: "
                    "an empty window's extreme pixel is ~4 noise sigmas off the ground (a lone "
                    "noise pixel is then still 'none', being no droplet-sized blob).")
    min_diameter_px: float = Field(
        12.0, gt=0,
        description="Smallest diameter of a droplet, pixels; a smaller blob is a satellite.")
    max_diameter_px: float = Field(
        48.0, gt=0,
        description="Largest diameter of a droplet, pixels (with its blur): sets the cold "
                    "mode's ground filter; a larger blob is not a droplet ('none').")
    several_weight_ratio: float = Field(
        0.5, gt=0, le=1,
        description="Status 'several' when a second blob's integrated contrast is more than "
                    "this fraction of the droplet's (a satellite's is ~1/16, and blur does not "
                    "change it as it does the blobs' areas).")
    min_satellite_area_px: int = Field(
        4, ge=1,
        description="Smallest blob counted as a satellite (its bounding box's area), pixels; "
                    "its peak contrast must also reach the minimum contrast.")
    shading_correction: bool = Field(
        True,
        description="Correct the centroid for the light's shading across the droplet, taken "
                    "from the ground's gradient relative to its level above black (exact for "
                    "vignetting and a backlight; for a front-lit droplet it assumes the ground "
                    "is lit like the droplet).")
    black_level_grey8: float = Field(
        2.0, ge=0,
        description="Grey level of no light (the camera's offset), 8-bit scale: the shading is "
                    "the ground's level above it.")
    min_ground_grey8: float = Field(
        2.0, gt=0,
        description="No shading correction when the ground is less than this far above "
                    "black_level_grey8, grey levels on the 8-bit scale (an unlit front-lit "
                    "ground says nothing about the light).")
    ground_strip_px: int = Field(
        8, ge=1,
        description="Width of the ground strips left and right of a window, pixels (inside a "
                    "window that is its own view: 2).")
    ground_gap_px: int = Field(
        16, ge=0,
        description="Distance of the ground strips from the window's left and right sides, "
                    "pixels: the ground is sampled this far outside the window, inside the "
                    "rig's view of the same name.")
    ground_extend_px: int = Field(
        24, ge=0,
        description="The ground strips reach this far above and below the window, pixels "
                    "(within the view): a longer lever for the vertical gradient.")
    decimation: Literal[1, 2, 4, 8] = Field(
        4, description="Cold mode: the view is searched at 1/decimation of its resolution.")
    cold_threshold_fraction: float = Field(
        0.2, gt=0, lt=1,
        description="Cold mode: blobs are where the decimated contrast exceeds this fraction of "
                    "its highest value in the view (and the minimum contrast).")
    cold_margin_px: int = Field(
        8, ge=2,
        description="Cold mode: the full-resolution window reaches this far beyond the "
                    "droplet's decimated blob on each side, pixels (its blurred skirt).")


def _strip(x0: int, x1: int, bx0: int, bx1: int, k: int, gap: int, left: bool
           ) -> tuple[int, int]:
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


class FastDetector:
    """Window mode for tracking windows, cold mode for full views (see the module's doc).

    The object keeps scratch buffers between calls: use one object per thread (the loop calls
    its detector from one thread)."""

    def __init__(self, settings: FastDetectorSettings | None = None,
                 context: RigContext | None = None) -> None:
        s = self.settings = settings or FastDetectorSettings()
        self._views = {v.name: v for v in (context.views if context is not None else ())}
        # the settings the hot path reads, as plain attributes
        self._f = float(s.weight_fraction)
        self._floor8 = float(s.min_contrast_grey8)
        self._ratio = float(s.several_weight_ratio)
        self._min_sat = int(s.min_satellite_area_px)
        self._dmin, self._dmax = float(s.min_diameter_px), float(s.max_diameter_px)
        self._shade = bool(s.shading_correction)
        self._black8, self._ground8 = float(s.black_level_grey8), float(s.min_ground_grey8)
        k = int(math.ceil(s.max_diameter_px / s.decimation)) + 1
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k | 1, k | 1))
        self._buffers: dict[tuple, tuple[np.ndarray, ...]] = {}
        self._geometry: dict[tuple, tuple] = {}

    # -- the protocol ---------------------------------------------------------------------------

    def detect(self, image: np.ndarray, views: Sequence[ViewRect],
               polarity: Polarity) -> list[ViewResult]:
        dark = polarity is Polarity.DARK or polarity == "dark"
        scale = _SCALE.get(getattr(image, "dtype", None))
        if scale is None or image.ndim != 2:
            message = (f"the fast detector takes 2-D uint8 or uint16 frames, not "
                       f"{getattr(image, 'dtype', type(image).__name__)} of shape "
                       f"{getattr(image, 'shape', '?')}")
            return [ViewResult(v.name, _ERROR, message=message) for v in views]
        out = []
        wmax = self.settings.window_max_px
        for view in views:
            try:
                if view.w_px <= wmax and view.h_px <= wmax:
                    out.append(self._window_view(image, view, dark, scale))
                else:
                    out.append(self._cold(image, view, dark, scale))
            except Exception as exc:  # noqa: BLE001 — a detector reports, never raises
                out.append(ViewResult(view.name, _ERROR,
                                      message=f"fast detector failed: {type(exc).__name__}: "
                                              f"{exc}"))
        return out

    # -- window mode ----------------------------------------------------------------------------

    def _window_view(self, image, view: ViewRect, dark: bool, scale: float) -> ViewResult:
        """A tracking window: the ground may be sampled around it inside the rig's view of the
        same name (when known and holding the window), else inside the window only."""
        key = (view.name, view.x_px, view.y_px, view.w_px, view.h_px, image.shape)
        geo = self._geometry.get(key)
        if geo is None:
            ih, iw = image.shape
            x0, y0 = min(max(view.x_px, 0), iw), min(max(view.y_px, 0), ih)
            x1 = min(max(view.x_px + view.w_px, x0), iw)
            y1 = min(max(view.y_px + view.h_px, y0), ih)
            if x1 - x0 < 8 or y1 - y0 < 8:
                return ViewResult(view.name, _NONE, message=f"window too small: {x1 - x0}×"
                                                            f"{y1 - y0} px in the frame")
            bounds = (x0, y0, x1, y1)
            full = self._views.get(view.name)
            if full is not None:
                fx0, fy0 = max(full.x_px, 0), max(full.y_px, 0)
                fx1, fy1 = min(full.x_px + full.w_px, iw), min(full.y_px + full.h_px, ih)
                if fx0 <= x0 and fy0 <= y0 and x1 <= fx1 and y1 <= fy1:
                    bounds = (fx0, fy0, fx1, fy1)
            geo = self._geometry_of(x0, y0, x1, y1, bounds)
            if len(self._geometry) >= 4 * MAX_BUFFERS:
                self._geometry.clear()
            self._geometry[key] = geo
        return self._window(image, view.name, geo, dark, scale)

    def _geometry_of(self, x0: int, y0: int, x1: int, y1: int, bounds) -> tuple:
        """What window mode needs of a window [x0, x1) × [y0, y1) (full-frame pixels) whose
        ground may be sampled inside ``bounds`` (x0, y0, x1, y1): the window's slices and size,
        the ground's four half-strips (slices and 1/pixel count) and the coefficients that turn
        their means into the ground's level at the window's centre and its gradient."""
        bx0, by0, bx1, by1 = bounds
        s = self.settings
        inside = bounds == (x0, y0, x1, y1)
        k = 2 if inside else s.ground_strip_px
        gap = 0 if inside else s.ground_gap_px
        ext = 0 if inside else s.ground_extend_px
        la, lb = _strip(x0, x1, bx0, bx1, k, gap, True)
        ra, rb = _strip(x0, x1, bx0, bx1, k, gap, False)
        ya, yb = max(y0 - ext, by0), min(y1 + ext, by1)
        ym = (ya + yb) // 2
        if ym <= ya:  # a window too flat for halves: both "halves" are the whole strip
            ym = yb
        xl, xr = 0.5 * (la + lb - 1), 0.5 * (ra + rb - 1)
        upper, lower = (ya, ym), ((ym, yb) if yb > ym else (ya, ym))
        yt, ybt = 0.5 * (upper[0] + upper[1] - 1), 0.5 * (lower[0] + lower[1] - 1)
        w, h = x1 - x0, y1 - y0
        xc, yc = 0.5 * (w - 1), 0.5 * (h - 1)  # the window's centre, window pixels
        strips = tuple((slice(*rows), slice(a, b), 1.0 / ((rows[1] - rows[0]) * (b - a)))
                       for a, b in ((la, lb), (ra, rb)) for rows in (upper, lower))
        kx = 0.5 / (xr - xl) if xr > xl else 0.0
        ky = 0.5 / (ybt - yt) if ybt > yt else 0.0
        # the strips' mean is the ground at their middle (xm, ymid); its offset to the centre
        dxc, dyc = x0 + xc - 0.5 * (xl + xr), y0 + yc - 0.5 * (yt + ybt)
        return ((slice(y0, y1), slice(x0, x1)), w, h, x0, y0, x1, y1, strips, kx, ky, dxc, dyc,
                xc, yc)

    def _buffers_for(self, h: int, w: int, scale: float, dtype) -> tuple[np.ndarray, np.ndarray]:
        """New scratch arrays for an h × w window: the weights and a binary image."""
        if len(self._buffers) >= MAX_BUFFERS:
            self._buffers.clear()
        bufs = self._buffers[(h, w, scale)] = (np.empty((h, w), dtype), np.empty((h, w), np.uint8))
        return bufs

    def _window(self, image, name: str, geo, dark: bool, scale: float, seed=None,
                satellites: int = 0, view=None) -> ViewResult:
        """Window mode on ``geo`` (see :meth:`_geometry_of`). Cold mode passes ``seed``, a
        full-frame point in the droplet's blob (else the heaviest blob is the droplet),
        ``satellites``, the number it found in the view (reported when the window holds fewer),
        and ``view``, the view's (x0, y0, x1, y1), to tell its border from the window's."""
        win_sl, w, h, x0, y0, x1, y1, strips, kx, ky, dxc, dyc, xc, yc = geo
        if w < 8 or h < 8:
            return ViewResult(name, _NONE, message=f"window too small: {w}×{h} px in the frame")
        # 1. the ground: the means of the four half-strips → its level at the window's centre
        # and its gradient (grey levels per pixel)
        (s_lt, s_lb, s_rt, s_rb) = strips
        lt = _sum(image[s_lt[0], s_lt[1]])[0] * s_lt[2]
        lbm = _sum(image[s_lb[0], s_lb[1]])[0] * s_lb[2]
        rt = _sum(image[s_rt[0], s_rt[1]])[0] * s_rt[2]
        rbm = _sum(image[s_rb[0], s_rb[1]])[0] * s_rb[2]
        gx = kx * (rt + rbm - lt - lbm)
        gy = ky * (lbm + rbm - lt - rt)
        gc = 0.25 * (lt + lbm + rt + rbm) + gx * dxc + gy * dyc
        # 2. the peak contrast, against the ground's plane at the extreme pixel
        win = image[win_sl]
        lo, hi, lo_at, hi_at = _minmax(win)
        if dark:
            peak = gc + gx * (lo_at[0] - xc) + gy * (lo_at[1] - yc) - lo
        else:
            peak = hi - gc - gx * (hi_at[0] - xc) - gy * (hi_at[1] - yc)
        floor = self._floor8 * scale
        if not peak >= floor:
            return ViewResult(name, _NONE, contrast=max(peak, 0.0),
                              message=f"peak contrast {peak:.1f} below {floor:.1f}")
        # 3. the weights: contrast above the cut, against the ground's level at the window's
        # centre. The cut stays at least half the minimum contrast above the ground everywhere
        # in the window (where the ground's plane departs from that level), out of the noise
        t = self._f * peak
        low = 0.5 * floor + abs(gx) * xc + abs(gy) * yc
        if t < low:
            t = low
        bufs = self._buffers.get((h, w, scale))
        wgt, binary = bufs if bufs is not None else self._buffers_for(h, w, scale, win.dtype)
        if dark:
            _addw(win, -1.0, win, 0.0, gc - t, dst=wgt)
        else:
            _addw(win, 1.0, win, 0.0, -(gc + t), dst=wgt)
        # 4. the blobs. Quick path: the box of all weighted pixels holds one disk-like blob
        # (one compact blob fills π/4 of its box; a satellite or a second blob outside it
        # stretches the box) away from the window's border
        if scale == 1.0:  # 8-bit weights: their box directly
            bx, by, bw, bh = _rect(wgt)
        else:
            _compare(wgt, 0, _GT, dst=binary)
            bx, by, bw, bh = _rect(binary)
        status, message, m = _OK, "", None
        n = _count(wgt)  # in the quick path, the droplet's pixel count
        if bx > 0 and by > 0 and bx + bw < w and by + bh < h and n >= QUICK_FILL * bw * bh:
            roi = wgt[by:by + bh, bx:bx + bw]
            m = _moments(roi)
            # …and is not spread like two blobs (a single one has 2π·J/n ≤ 1, J the weights'
            # second moment about their centroid: a last guard for a blob in a box corner)
            if not (m["m00"] > 0 and 2.0 * math.pi * (m["mu20"] + m["mu02"])
                    <= QUICK_SPREAD * m["m00"] * n):
                m = None
        if m is None:  # the blobs one by one; the droplet is the heaviest (or the seed's)
            if scale == 1.0:
                _compare(wgt, 0, _GT, dst=binary)
            found = _contours(binary, _EXTERNAL, _SIMPLE)[0]
            if not found:  # cannot happen (the peak pixel has weight), but never raise
                return ViewResult(name, _NONE, contrast=peak,
                                  message="no blob above the weight cut")
            if len(found) == 1:
                drop = found[0]
                bx, by, bw, bh = _rect(drop)
                others = ()
            else:
                rects = [_rect(c) for c in found]
                mass = [_sum(wgt[y:y + hh, x:x + ww])[0] for x, y, ww, hh in rects]
                i = self._pick(rects, mass, seed, x0, y0, w, h, self._dmin)
                drop, (bx, by, bw, bh), heaviest = found[i], rects[i], mass[i]
                others = rects[:i] + rects[i + 1:]
                # the other blobs inside the window (one cut by its border, such as the nozzle
                # reaching in, is left to the full view's search): a second droplet if of
                # comparable weight, else a satellite if its peak contrast reaches the minimum
                # (not a speck of noise above the weight cut)
                big = n_sat = 0
                for j, (x, y, ww, hh) in enumerate(rects):  # loop over blobs
                    if j == i or x == 0 or y == 0 or x + ww == w or y + hh == h:
                        continue
                    if mass[j] > self._ratio * heaviest:
                        big += 1
                    elif (ww * hh >= self._min_sat
                          and _minmax(wgt[y:y + hh, x:x + ww])[1] + t >= floor):
                        n_sat += 1
                if big:
                    return ViewResult(name, _SEVERAL, contrast=peak,
                                      satellites=n_sat,
                                      message=f"{1 + big} droplet-sized blobs in the window")
                if n_sat > satellites:
                    satellites = n_sat
            if bx == 0 or by == 0 or bx + bw == w or by + bh == h:
                status, message = _EDGE, "the droplet touches the window's border"
                if view is not None:
                    vx0, vy0, vx1, vy1 = view
                    on_view = ((bx == 0 and x0 == vx0) or (by == 0 and y0 == vy0)
                               or (bx + bw == w and x1 == vx1) or (by + bh == h and y1 == vy1))
                    message = "the droplet touches the view's border" if on_view else _BEYOND
            # the moments of the droplet's box (other blobs masked out if one reaches into it)
            roi = wgt[by:by + bh, bx:bx + bw]
            if others and any(r[0] < bx + bw and bx < r[0] + r[2] and r[1] < by + bh
                              and by < r[1] + r[3] for r in others):
                mask = np.zeros((bh, bw), np.uint8)
                cv2.drawContours(mask, [drop], -1, 255, cv2.FILLED, offset=(-bx, -by))
                roi = cv2.bitwise_and(roi, roi, mask=mask)
            m = _moments(roi)
            n = _count(roi)
            if others:  # the peak may have been another blob's (a darker nozzle): its own
                peak = _minmax(roi)[1] + t
        # 5. the centroid of the weights, corrected for the ground's plane and the shading
        m00 = m["m00"]
        if not m00 > 0:
            return ViewResult(name, _NONE, contrast=peak, message="no weight in the droplet")
        inv = 1.0 / m00
        u, v = m["m10"] * inv, m["m01"] * inv
        s2 = n * n * _INV_4PI  # Σ (x − u)² over the weighted pixels, for a disk of n pixels
        # the ground's plane: the weights took its level at the window's centre
        if dark:
            u += gx * s2 * inv
            v += gy * s2 * inv
        else:
            u -= gx * s2 * inv
            v -= gy * s2 * inv
        # the shading: the contrast scales with the light, the ground's level above black
        if self._shade:
            light = gc + gx * (bx + u - xc) + gy * (by + v - yc) - self._black8 * scale
            if light >= self._ground8 * scale:
                rx, ry, mu11, ts2 = gx / light, gy / light, m["mu11"], t * s2
                u -= (rx * (m["mu20"] + ts2) + ry * mu11) * inv
                v -= (rx * mu11 + ry * (m["mu02"] + ts2)) * inv
        # 6. the diameter: of the disk whose area is the droplet's integrated contrast over its
        # peak contrast (the weights give back the cut t on each of their n pixels)
        diameter = 2.0 * math.sqrt((m00 + t * n) / peak * _INV_PI)
        if status is _OK and not self._dmin <= diameter <= self._dmax:
            kind = "satellite-sized" if diameter < self._dmin else "too large"
            return ViewResult(name, _NONE, diameter_px=diameter, contrast=peak,
                              satellites=satellites,
                              message=f"the largest blob is {kind} ({diameter:.1f} px)")
        return ViewResult(name, status, x0 + bx + u, y0 + by + v, diameter, _NAN, peak,
                          satellites, message)

    @staticmethod
    def _pick(rects, mass, seed, x0: int, y0: int, w: int, h: int, dmin: float) -> int:
        """The droplet among several blobs in a w × h window at (x0, y0): the one whose box
        holds the seed point (else the nearest to it), or the heaviest of those clear of the
        window's border (the nozzle may reach in) and at least ``dmin`` wide and high, or the
        heaviest."""
        if seed is None:
            clear = [i for i, (x, y, ww, hh) in enumerate(rects) if x > 0 and y > 0
                     and x + ww < w and y + hh < h and ww >= dmin and hh >= dmin]
            return max(clear or range(len(rects)), key=mass.__getitem__)
        sx, sy = seed[0] - x0, seed[1] - y0
        best, best_d = 0, float("inf")
        for i, (x, y, ww, hh) in enumerate(rects):  # loop over blobs
            dx = max(x - sx, 0.0, sx - (x + ww - 1))
            dy = max(y - sy, 0.0, sy - (y + hh - 1))
            if dx * dx + dy * dy < best_d:
                best, best_d = i, dx * dx + dy * dy
        return best

    # -- cold mode ------------------------------------------------------------------------------

    def _cold(self, image, view: ViewRect, dark: bool, scale: float) -> ViewResult:
        """A full view: the droplet's blob on a decimated copy, then window mode around it."""
        s = self.settings
        ih, iw = image.shape
        vx0, vy0 = min(max(view.x_px, 0), iw), min(max(view.y_px, 0), ih)
        vx1 = min(max(view.x_px + view.w_px, vx0), iw)
        vy1 = min(max(view.y_px + view.h_px, vy0), ih)
        d = s.decimation
        sw, sh = (vx1 - vx0) // d, (vy1 - vy0) // d
        if sw < 4 or sh < 4:
            return ViewResult(view.name, _NONE, message=f"view too small: {vx1 - vx0}×"
                                                        f"{vy1 - vy0} px in the frame")
        bufs = self._cold_buffers(sh, sw, image.dtype)
        small = image[vy0:vy0 + sh * d, vx0:vx0 + sw * d]
        for half in bufs[:-3]:  # halve down to 1/d
            cv2.resize(small, (half.shape[1], half.shape[0]), dst=half,
                       interpolation=cv2.INTER_AREA)
            small = half
        ground, contrast, binary = bufs[-3:]
        if dark:
            cv2.dilate(small, self._kernel, dst=ground)
            cv2.subtract(ground, small, dst=contrast)
        else:
            cv2.erode(small, self._kernel, dst=ground)
            cv2.subtract(small, ground, dst=contrast)
        top = _minmax(contrast)[1]
        floor = s.min_contrast_grey8 * scale
        if top < floor:
            return ViewResult(view.name, _NONE, contrast=float(top),
                              message=f"nothing reaches the minimum contrast {floor:.1f} "
                                      f"(highest {top:.1f})")
        level = max(floor, s.cold_threshold_fraction * top)
        free, nozzle, large = self._cold_blobs(contrast, binary, level)
        if level > floor and (not free or d * max(free[0][3], free[0][4]) < s.min_diameter_px):
            # no droplet-sized blob at a fraction of the highest contrast, which may be the
            # nozzle's: a faint droplet beside a dark nozzle shows at the minimum contrast
            free, nozzle, large = self._cold_blobs(contrast, binary, floor)
        if not free:
            return ViewResult(view.name, _NONE, contrast=float(top),
                              message=f"no droplet-sized blob apart from the nozzle ({nozzle} "
                                      f"at the top edge, {large} larger than max_diameter_px)")
        mass, x, y, w, h = free[0]
        big = sum(1 for f in free[1:] if f[0] > s.several_weight_ratio * mass)
        if big:
            return ViewResult(view.name, _SEVERAL, contrast=float(top),
                              satellites=len(free) - 1 - big,
                              message=f"{1 + big} droplet-sized blobs in the view")
        # the full-resolution window around the blob (pixel i of the small image covers full
        # pixels d·i … d·i + d − 1), and once more twice as wide if the blob reaches beyond it
        cx, cy = vx0 + d * (x + 0.5 * w) - 0.5, vy0 + d * (y + 0.5 * h) - 0.5
        half = 0.5 * d * max(w, h) + s.cold_margin_px
        bounds = (vx0, vy0, vx1, vy1)
        for _ in range(2):  # at most twice
            wx0, wy0 = max(int(cx - half), vx0), max(int(cy - half), vy0)
            wx1 = min(int(math.ceil(cx + half)) + 1, vx1)
            wy1 = min(int(math.ceil(cy + half)) + 1, vy1)
            key = (wx0, wy0, wx1, wy1, vx0, vy0, vx1, vy1)
            geo = self._geometry.get(key)
            if geo is None:
                geo = self._geometry_of(wx0, wy0, wx1, wy1, bounds)
                if len(self._geometry) >= 4 * MAX_BUFFERS:
                    self._geometry.clear()
                self._geometry[key] = geo
            res = self._window(image, view.name, geo, dark, scale, (cx, cy), len(free) - 1,
                               bounds)
            if res.status is not _EDGE or res.message is not _BEYOND:
                break
            half *= 2.0
        return res

    def _cold_blobs(self, contrast: np.ndarray, binary: np.ndarray, level: float):
        """The blobs of the decimated contrast above ``level``: the free ones (not touching the
        top edge, not larger than a droplet) as (mass, x, y, w, h), heaviest first, and the
        numbers of those at the top edge (the nozzle) and of larger ones."""
        d = self.settings.decimation
        _compare(contrast, level, _GT, dst=binary)
        free, nozzle, large = [], 0, 0
        biggest = (self.settings.max_diameter_px + 2 * d) / d  # a droplet's blob's side, small px
        sh, sw = contrast.shape
        for c in _contours(binary, _EXTERNAL, _SIMPLE)[0]:  # loop over blobs
            x, y, w, h = _rect(c)
            if y == 0:
                nozzle += 1
            elif w > biggest or h > biggest:
                large += 1
            else:  # its mass: the contrast in its box, one pixel wider for the blurred rim
                xa, ya = max(x - 1, 0), y - 1
                mass = _sum(contrast[ya:min(y + h + 1, sh), xa:min(x + w + 1, sw)])[0]
                free.append((mass, x, y, w, h))
        free.sort(reverse=True)
        return free, nozzle, large

    def _cold_buffers(self, sh: int, sw: int, dtype) -> tuple[np.ndarray, ...]:
        key = ("cold", sh, sw, dtype, self.settings.decimation)
        bufs = self._buffers.get(key)
        if bufs is None:
            halves, f = [], self.settings.decimation // 2
            while f >= 1:  # 1/2, 1/4, … of the view
                halves.append(np.empty((sh * f, sw * f), dtype))
                f //= 2
            bufs = (*halves, np.empty((sh, sw), dtype), np.empty((sh, sw), dtype),
                    np.empty((sh, sw), np.uint8))
            if len(self._buffers) >= MAX_BUFFERS:
                self._buffers.clear()
            self._buffers[key] = bufs
        return bufs


@hookimpl
def dropwatch_detectors():
    yield Registration(
        "fast", FastDetector, FastDetectorSettings,
        "The hot path: an intensity-weighted centroid in tracking windows in tens of µs, and a "
        "decimated search of full views.")

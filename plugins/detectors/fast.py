"""The ``fast`` detector: the monitoring loop's hot path, window mode compiled.

The loop calls it with small **windows** (tracking mode: a square of ``tracking_window_px``
around the last droplet, named ``real``/``mirror``) and, on a miss, with the full **views**. A
view of at most ``window_max_px`` on both sides is searched as a window, a larger one cold. No
copy of the frame is made: window mode is one compiled call per window
(:func:`~dropwatch_plugins.detectors.fast_window.window_kernel`, numba; both windows of a frame
in one call when the tracker hands the same windows again), cold mode a few OpenCV calls on
numpy views of the frame into scratch buffers kept per shape in the detector object.

Window mode (per view, in the kernel):

1. the ground: the means of four half-strips (the top and bottom ``ground_rows_px`` rows of a
   strip ``ground_strip_px`` wide, ``ground_gap_px`` left and right of the window, reaching
   ``ground_extend_px`` above and below it) give its level and gradient (a plane) at the
   window. They lie inside the rig's view of the window's name when the detector knows the views
   (the ``RigContext`` its factory gets), else they are the window's own two outer columns on
   each side. The strips are beside the droplet; the nozzle and satellites are above it;
2. the peak contrast: ground − darkest pixel (``dark``) or brightest pixel − ground
   (``bright``); below ``min_contrast_grey8`` the view is ``none``;
3. the weights: contrast − ``weight_fraction`` × peak, zero below, so a weight starts
   continuously. The contrast is taken against one ground level (the window's centre's), so the
   cut is kept at least half the minimum contrast above the ground's plane everywhere in the
   window (noise and a steep vignetting stay below it);
4. the blobs: the runs of weighted pixels row by row, joined into 8-connected blobs where they
   touch (union–find), each with its moments. The droplet is the heaviest blob clear of the
   border and droplet-sized (in cold mode, the one at the coarse position); another blob inside
   the window is a second droplet (``several``) when it weighs more than
   ``several_weight_ratio`` of the droplet, else a satellite if its peak contrast reaches the
   minimum; blobs cut by the window's border (the nozzle reaching in) are left to the full
   view's search. The droplet touching the window's border is ``edge`` (the loop then searches
   the full views);
5. the intensity-weighted centroid of the droplet's own pixels, corrected in closed form from
   its moments for the ground's plane (the weights took one level) and, with
   ``shading_correction``, for the shading of the light across the droplet (its contrast scales
   with the light, which the ground's level above ``black_level_grey8`` measures; a front-lit
   ground must be ``min_ground_grey8`` above black for that);
6. the diameter of the disk whose area is the droplet's integrated contrast over its peak (its
   area for a disk of even contrast, whatever the blur; from the moments).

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

``detect_all`` (several nozzles jetting at once) takes every droplet of each full view: the
cold mode's decimated search classifies every blob (nozzle, droplet, merged droplets,
satellite) and window mode measures each droplet as above, all of a view's in one compiled
call (:mod:`.fast_many`).

Frames are 2-D ``uint8`` or ``uint16`` (anything else is ``error``); grey-level settings are on
the 8-bit scale and scaled by 257 for 16-bit frames. A droplet whose diameter is outside
``min_diameter_px``–``max_diameter_px`` is ``none``. ``circularity`` and ``sigma_px`` stay NaN.
The detector keeps only scratch buffers and cached window geometry between calls: its results
are a function of its inputs (and of the rig's views).

Measured on the simulated rig (default frames: nozzle, satellite, vignetting, defocused mirror):
centroid errors ~0.004 px (direct) and ~0.01 px (mirror) mean, under 0.03 px at most, in
windows and cold, both polarities, 8 and 16 bits (as ``paper`` and ``weighted``); on one core
of the development machine ~11 µs for two 48 px windows of a frame just captured (~18 µs
for one fresh from memory), ~80 µs for both full views cold (see ``benchmarks/``).
"""

from __future__ import annotations

import math
from typing import Sequence

import cv2
import numpy as np

from dropwatch.api import (DetectStatus, Polarity, Registration, RigContext, ViewRect,
                           ViewResult, hookimpl)

from . import fast_many, fast_window, paper, sizes, window_blobs
from .fast_settings import FastDetectorSettings

_OK, _NONE, _EDGE = DetectStatus.OK, DetectStatus.NONE, DetectStatus.EDGE
_SEVERAL, _ERROR = DetectStatus.SEVERAL, DetectStatus.ERROR
_STATUS = {fast_window.OK: _OK, fast_window.NONE: _NONE, fast_window.EDGE: _EDGE,
           fast_window.SEVERAL: _SEVERAL}
_kernel = fast_window.window_kernel
_pair_kernel = fast_window.window_pair_kernel
_NAN = float("nan")
_INV_PI = 1.0 / math.pi
_SCALE = {np.dtype(np.uint8): 1.0, np.dtype(np.uint16): 257.0}

# OpenCV entry points bound once (a global lookup is cheaper than an attribute lookup).
_sum = cv2.sumElems
_minmax = cv2.minMaxLoc
_compare = cv2.compare
_contours = cv2.findContours
_rect = cv2.boundingRect
_GT = cv2.CMP_GT
_CCOMP, _SIMPLE = cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE

MAX_BUFFERS = 64  # scratch buffer shapes kept (the cold mode's windows vary in size)
_BEYOND = ("the droplet's blob reaches beyond its search window (larger or more blurred than "
           "max_diameter_px, or merged with another blob)")


class FastDetector:
    """Window mode for tracking windows, cold mode for full views (see the module's doc).

    The object keeps scratch buffers between calls: use one object per thread (the loop calls
    its detector from one thread)."""

    def __init__(self, settings: FastDetectorSettings | None = None,
                 context: RigContext | None = None) -> None:
        s = self.settings = settings or FastDetectorSettings()
        self._views = {v.name: v for v in (context.views if context is not None else ())}
        self.min_diameter_px, self.max_diameter_px = sizes.diameter_range_px(s, context)
        k = int(math.ceil(self.max_diameter_px / s.decimation)) + 1
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k | 1, k | 1))
        self._buffers: dict[tuple, tuple[np.ndarray, ...]] = {}
        self._geometry: dict[tuple, tuple] = {}
        self._params: dict[tuple, np.ndarray] = {}
        # pairs of windows seen before, by id() of the views object (checked with ``is``): the
        # tracker hands each delay the same windows object while its droplet stays put (see
        # _window_pair for what an entry holds)
        self._pairs: dict[int, tuple] = {}
        # the compiled window mode's scratch: the runs of weighted pixels and their union-find
        # parents (grown for larger windows), the blobs' statistics
        self._runs = np.empty((0, window_blobs.R_SIZE))
        self._parent = np.empty(0, np.int64)
        self._blobs = np.empty((window_blobs.MAX_BLOBS, window_blobs.B_SIZE))
        # detect_all's scratch: the plan of a view's blobs, per-row extremes, the droplets'
        # rows, the ground strips' settings, geometry, results
        self._many = (np.empty((window_blobs.MAX_BLOBS, fast_many.K_SIZE_COLS)),
                      np.empty(0, np.int64), np.empty(window_blobs.MAX_BLOBS, np.int64),
                      np.array([s.ground_strip_px, s.ground_gap_px, s.ground_extend_px,
                                s.ground_rows_px], np.int64),
                      np.zeros(fast_window.G_SIZE), np.empty((window_blobs.MAX_BLOBS, 8)))
        self._paper = None if s.hard_views == "report" else paper.PaperDetector(
            paper.PaperDetectorSettings(min_diameter_px=self.min_diameter_px,
                                        max_diameter_px=self.max_diameter_px), context)

    # -- the protocol ---------------------------------------------------------------------------

    def detect(self, image: np.ndarray, views: Sequence[ViewRect],
               polarity: Polarity) -> list[ViewResult]:
        pair = self._pairs.get(id(views))
        if (pair is not None and pair[0] is views and pair[3] is polarity
                and pair[2] is getattr(image, "dtype", None) and pair[1] == image.shape):
            return self._window_pair(image, views, pair)  # the tracking windows, seen before
        dark = polarity is Polarity.DARK or polarity == "dark"
        scale, message = _frame_scale(image)
        if message:
            return [ViewResult(v.name, _ERROR, message=message) for v in views]
        shape = image.shape
        out = []
        wmax = self.settings.window_max_px
        for view in views:
            try:
                geo = self._geometry.get((view, shape))
                if geo is not None:  # a window seen before (tracking): straight to the kernel
                    out.append(self._window(image, view.name, geo, dark, scale))
                elif view.w_px <= wmax and view.h_px <= wmax:
                    out.append(self._window_view(image, view, dark, scale))
                else:
                    res, clean = self._cold(image, view, dark, scale)
                    if not clean and self._paper is not None:
                        res = self._paper.detect_view(image, view, polarity)
                    out.append(res)
                    continue
                if len(views) == 2 and len(out) == 2:  # both windows: next time in one call
                    ga = self._geometry.get((views[0], shape))
                    gb = self._geometry.get((views[1], shape))
                    if ga is not None and gb is not None:
                        if len(self._pairs) >= MAX_BUFFERS:
                            self._pairs.clear()
                        p = self._params_for(dark, scale)
                        self._pairs[id(views)] = (views, shape, image.dtype, polarity, ga[0],
                                                  gb[0], p)
                        self._reserve(max(ga[1], gb[1]))
            except Exception as exc:  # noqa: BLE001 — a detector reports, never raises
                out.append(ViewResult(view.name, _ERROR,
                                      message=f"fast detector failed: {type(exc).__name__}: "
                                              f"{exc}"))
        return out

    def detect_all(self, image: np.ndarray, views: Sequence[ViewRect],
                   polarity: Polarity) -> list[list[ViewResult]]:
        """Every droplet in each full view (several nozzles jetting at once): one list per
        view, each droplet measured as the cold search measures one (see
        :mod:`.fast_many`), merged droplets as one ``several`` result with the blob's rough
        centre and size, nozzle tips never."""
        dark = polarity is Polarity.DARK or polarity == "dark"
        scale, message = _frame_scale(image)
        if message:
            return [[ViewResult(v.name, _ERROR, message=message)] for v in views]
        if not image.flags.c_contiguous:
            image = np.ascontiguousarray(image)
        try:
            small = self._frame_halved(image, views)
        except Exception:  # noqa: BLE001 — each view then halves its own (and reports)
            small = None
        out = []
        for view in views:
            try:
                out.append(fast_many.measure_view(self, image, view, dark, scale, small))
            except Exception as exc:  # noqa: BLE001 — a detector reports, never raises
                out.append([ViewResult(view.name, _ERROR,
                                       message=f"fast detector failed: {type(exc).__name__}: "
                                               f"{exc}")])
        return out

    # -- window mode ----------------------------------------------------------------------------

    def _window_pair(self, image, views, pair) -> list[ViewResult]:
        """Both tracking windows in one compiled call (see :meth:`_window`); ``pair`` is what
        :meth:`detect` kept of them: (views, frame shape, dtype, polarity, the two windows'
        geometry arrays, the kernel's parameters)."""
        p = pair[6]
        try:
            ra, rb = _pair_kernel(image, pair[4], pair[5], p, self._runs, self._parent,
                                  self._blobs)
        except Exception as exc:  # noqa: BLE001 — a detector reports, never raises
            message = f"fast detector failed: {type(exc).__name__}: {exc}"
            return [ViewResult(v.name, _ERROR, message=message) for v in views]
        return [self._result(views[0].name, ra, p), self._result(views[1].name, rb, p)]

    def _result(self, name: str, r, p) -> ViewResult:
        status, code, u, v, diameter, peak, sats, count = r
        if status == 0:  # ok
            return ViewResult(name, _OK, u, v, diameter, _NAN, peak, int(sats))
        return ViewResult(name, _STATUS[status], u, v, diameter, _NAN, peak, int(sats),
                          self._message(code, peak, diameter, count, p))

    def _window_view(self, image, view: ViewRect, dark: bool, scale: float) -> ViewResult:
        """A tracking window: the ground may be sampled around it inside the rig's view of the
        same name (when known and holding the window), else inside the window only."""
        key = (view, image.shape)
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
            self._keep(key, geo)
        return self._window(image, view.name, geo, dark, scale)

    def _geometry_of(self, x0: int, y0: int, x1: int, y1: int, bounds, view=None):
        s = self.settings
        return (fast_window.window_geometry(x0, y0, x1, y1, bounds, s.ground_strip_px,
                                            s.ground_gap_px, s.ground_extend_px,
                                            s.ground_rows_px, view),
                (y1 - y0) * ((x1 - x0) // 2 + 1))  # the most runs the window can hold

    def _reserve(self, max_runs: int) -> None:
        """Scratch for at least ``max_runs`` runs (a larger window than any before)."""
        if max_runs > len(self._runs):
            self._runs = np.empty((max_runs, window_blobs.R_SIZE))
            self._parent = np.empty(max_runs, np.int64)

    def _keep(self, key, geo) -> None:
        if len(self._geometry) >= 4 * MAX_BUFFERS:
            self._geometry.clear()
        self._geometry[key] = geo

    def _params_for(self, dark: bool, scale: float) -> np.ndarray:
        """The kernel's parameter array for a polarity and grey scale, made once."""
        key = (dark, scale)
        p = self._params.get(key)
        if p is None:
            s = self.settings
            p = np.full(fast_window.P_SIZE, np.nan)
            p[fast_window.P_FRACTION] = s.weight_fraction
            p[fast_window.P_FLOOR] = s.min_contrast_grey8 * scale
            p[fast_window.P_RATIO] = s.several_weight_ratio
            p[fast_window.P_MIN_SAT] = s.min_satellite_area_px
            p[fast_window.P_DMIN] = self.min_diameter_px
            p[fast_window.P_DMAX] = self.max_diameter_px
            p[fast_window.P_SHADE] = 1.0 if s.shading_correction else 0.0
            p[fast_window.P_BLACK] = s.black_level_grey8 * scale
            p[fast_window.P_GROUND] = s.min_ground_grey8 * scale
            p[fast_window.P_DARK] = 1.0 if dark else 0.0
            p[fast_window.P_SATELLITES] = 0.0
            p = self._params[key] = p
        return p

    def _window(self, image, name: str, geo, dark: bool, scale: float, seed=None,
                satellites: int = 0) -> ViewResult:
        """Window mode on ``geo`` (see :meth:`_geometry_of`), compiled
        (:func:`~dropwatch_plugins.detectors.fast_window.window_kernel`). Cold mode passes
        ``seed``, a full-frame point in the droplet's blob (else the heaviest blob is the
        droplet), and ``satellites``, the number it found in the view (reported when the window
        holds fewer)."""
        g, max_runs = geo
        if max_runs > len(self._runs):
            self._reserve(max_runs)
        p = self._params_for(dark, scale)
        if seed is not None:
            p = p.copy()
            p[fast_window.P_SEED_U], p[fast_window.P_SEED_V] = seed
            p[fast_window.P_SATELLITES] = satellites
        return self._result(name, _kernel(image, g, p, self._runs, self._parent, self._blobs), p)

    @staticmethod
    def _message(code: int, peak: float, diameter: float, count: float, p) -> str:
        fw = fast_window
        if code == fw.M_LOW_PEAK:
            return f"peak contrast {peak:.1f} below {p[fw.P_FLOOR]:.1f}"
        if code == fw.M_NO_WEIGHT:
            return "no weight in the droplet"
        if code in (fw.M_SMALL, fw.M_LARGE):
            kind = "satellite-sized" if code == fw.M_SMALL else "too large"
            return f"the largest blob is {kind} ({diameter:.1f} px)"
        if code == fw.M_SEVERAL:
            return f"{int(count)} droplet-sized blobs in the window"
        if code == fw.M_VIEW_EDGE:
            return "the droplet touches the view's border"
        if code == fw.M_BEYOND:
            return _BEYOND
        return "the droplet touches the window's border"

    # -- cold mode ------------------------------------------------------------------------------

    def _cold(self, image, view: ViewRect, dark: bool,
              scale: float) -> tuple[ViewResult, bool]:
        """A full view: the droplet's blob on a decimated copy, then window mode around it; and
        whether that droplet was a clean disk found ``ok`` (else a harder look may be due)."""
        s = self.settings
        found = self._decimated(image, view, dark, scale)
        if isinstance(found, ViewResult):
            return _unclean(found)
        contrast, binary, (vx0, vy0, vx1, vy1), top = found
        d = s.decimation
        floor = s.min_contrast_grey8 * scale
        level = max(floor, s.cold_threshold_fraction * top)
        free, nozzle, large = self._cold_blobs(contrast, binary, level)
        if level > floor and (not free or d * max(free[0][3], free[0][4]) < self.min_diameter_px):
            # no droplet-sized blob at a fraction of the highest contrast, which may be the
            # nozzle's: a faint droplet beside a dark nozzle shows at the minimum contrast
            free, nozzle, large = self._cold_blobs(contrast, binary, floor)
        if not free:
            return _unclean(ViewResult(view.name, _NONE, contrast=float(top),
                              message=f"no droplet-sized blob apart from the nozzle ({nozzle} "
                                      f"at the top edge, {large} larger than max_diameter_px)"))
        mass, x, y, w, h, area = free[0]
        big = sum(1 for f in free[1:] if f[0] > s.several_weight_ratio * mass)
        if big:
            return _unclean(ViewResult(view.name, _SEVERAL, contrast=float(top),
                              satellites=len(free) - 1 - big,
                              message=f"{1 + big} droplet-sized blobs in the view"))
        # the full-resolution window around the blob (pixel i of the small image covers full
        # pixels d·i … d·i + d − 1), and once more twice as wide if the blob reaches beyond it
        cx, cy = vx0 + d * (x + 0.5 * w) - 0.5, vy0 + d * (y + 0.5 * h) - 0.5
        half = 0.5 * d * max(w, h) + s.cold_margin_px
        bounds = (vx0, vy0, vx1, vy1)
        for _ in range(2):  # at most twice
            wx0, wy0 = max(int(cx - half), vx0), max(int(cy - half), vy0)
            wx1 = min(int(math.ceil(cx + half)) + 1, vx1)
            wy1 = min(int(math.ceil(cy + half)) + 1, vy1)
            if wx1 - wx0 < 8 or wy1 - wy0 < 8:  # cut down by the view's edge
                return _unclean(ViewResult(view.name, _NONE, message=f"window too small: "
                                           f"{wx1 - wx0}×{wy1 - wy0} px in the frame"))
            key = (wx0, wy0, wx1, wy1, vx0, vy0, vx1, vy1)
            geo = self._geometry.get(key)
            if geo is None:
                geo = self._geometry_of(wx0, wy0, wx1, wy1, bounds, bounds)
                self._keep(key, geo)
            res = self._window(image, view.name, geo, dark, scale, (cx, cy), len(free) - 1)
            if res.status is not _EDGE or res.message is not _BEYOND:
                break
            half *= 2.0
        return res, res.status is _OK and _disk_like(w, h, area)

    def _frame_halved(self, image, views: Sequence[ViewRect]):
        """The whole frame halved down to 1/decimation in one pass per halving, when every
        view starts on the decimated grid and together they cover most of the frame (else
        None): ``cv2.INTER_AREA`` by 2 averages each 2×2 block on its own, so a view's part
        of it is exactly what halving the view alone gives, and one call over the frame's
        full rows costs less than one per view over half rows (the rig's views are side by
        side)."""
        d = self.settings.decimation
        ih, iw = image.shape
        area = 0
        for v in views:
            x0, y0 = min(max(v.x_px, 0), iw), min(max(v.y_px, 0), ih)
            if x0 % d or y0 % d:
                return None
            area += (min(max(v.x_px + v.w_px, x0), iw) - x0) * (
                min(max(v.y_px + v.h_px, y0), ih) - y0)
        sh, sw = ih // d, iw // d
        if sh < 4 or sw < 4 or 4 * area < 3 * ih * iw:
            return None
        bufs = self._cold_buffers(sh, sw, image.dtype)
        small = image[:sh * d, :sw * d]
        for half in bufs[:-3]:
            cv2.resize(small, (half.shape[1], half.shape[0]), dst=half,
                       interpolation=cv2.INTER_AREA)
            small = half
        return small

    def _decimated(self, image, view: ViewRect, dark: bool, scale: float, frame_small=None):
        """The cold search's first steps on a full view: the view's bounds in the frame, halved
        down to 1/decimation, its local contrast against a running max (``dark``) or min
        filter wider than a droplet. Returns (contrast, binary scratch of its shape, the view's
        bounds (x0, y0, x1, y1) in the frame, the highest contrast), or the ``none`` result of
        a view too small or holding nothing above the minimum contrast. ``frame_small``: the
        whole frame already halved (:meth:`_frame_halved`), the view's part of it taken."""
        s = self.settings
        ih, iw = image.shape
        vx0, vy0 = min(max(view.x_px, 0), iw), min(max(view.y_px, 0), ih)
        vx1 = min(max(view.x_px + view.w_px, vx0), iw)
        vy1 = min(max(view.y_px + view.h_px, vy0), ih)
        d = s.decimation
        sw, sh = (vx1 - vx0) // d, (vy1 - vy0) // d
        if sw < 4 or sh < 4:
            return ViewResult(view.name, _NONE, message=f"view too small: "
                              f"{vx1 - vx0}×{vy1 - vy0} px in the frame")
        bufs = self._cold_buffers(sh, sw, image.dtype)
        if frame_small is not None:
            small = frame_small[vy0 // d:vy0 // d + sh, vx0 // d:vx0 // d + sw]
        else:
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
        return contrast, binary, (vx0, vy0, vx1, vy1), top

    def _cold_blobs(self, contrast: np.ndarray, binary: np.ndarray, level: float):
        """The blobs of the decimated contrast above ``level``: the free ones (not touching the
        top edge, not larger than a droplet) as (mass, x, y, w, h, contour area: 0 for a blob
        with a hole, which no disk has), heaviest first, and the
        numbers of those at the top edge (the nozzle) and of larger ones."""
        d = self.settings.decimation
        _compare(contrast, level, _GT, dst=binary)
        free, nozzle, large = [], 0, 0
        biggest = (self.max_diameter_px + 2 * d) / d  # a droplet's blob's side, small px
        sh, sw = contrast.shape
        contours, tree = _contours(binary, _CCOMP, _SIMPLE)
        for i, c in enumerate(contours):  # loop over blobs and their holes
            if tree[0, i, 3] >= 0:
                continue  # a hole: a lensing spot, recorded with its blob
            x, y, w, h = _rect(c)
            if y == 0:
                nozzle += 1
            elif w > biggest or h > biggest:
                large += 1
            else:  # its mass: the contrast in its box, one pixel wider for the blurred rim
                xa, ya = max(x - 1, 0), y - 1
                mass = _sum(contrast[ya:min(y + h + 1, sh), xa:min(x + w + 1, sw)])[0]
                holed = tree[0, i, 2] >= 0
                free.append((mass, x, y, w, h, 0.0 if holed else cv2.contourArea(c)))
        free.sort(reverse=True)
        return free, nozzle, large

    def _many_scratch(self, rows: int) -> tuple[np.ndarray, ...]:
        """detect_all's scratch (see ``__init__``), per-row extremes for at least ``rows``."""
        if len(self._many[1]) < rows:
            self._many = (self._many[0], np.empty(rows, np.int64), *self._many[2:])
        return self._many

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


def _frame_scale(image) -> tuple[float | None, str]:
    """The grey scale of a frame the detector reads (uint8: 1, uint16: 257), or why it cannot
    read it."""
    scale = _SCALE.get(getattr(image, "dtype", None))
    if scale is None or getattr(image, "ndim", 0) != 2:
        return None, (f"the fast detector takes 2-D uint8 or uint16 frames, not "
                      f"{getattr(image, 'dtype', type(image).__name__)} of shape "
                      f"{getattr(image, 'shape', '?')}")
    return scale, ""


def _unclean(res: ViewResult) -> tuple[ViewResult, bool]:
    return res, False


def _disk_like(w: int, h: int, area: float) -> bool:
    """Whether a decimated blob's box (w × h) and contour area are a disk's
    (:func:`.fast_window.disk_shaped`)."""
    return bool(fast_window.disk_shaped(w, h, area, (w - 1) * (h - 1)))


@hookimpl
def dropwatch_detectors():
    yield Registration(
        "fast", FastDetector, FastDetectorSettings,
        "The hot path: an intensity-weighted centroid in tracking windows in tens of µs, and a "
        "decimated search of full views.")

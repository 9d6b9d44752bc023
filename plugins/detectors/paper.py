"""The ``paper`` detector (the default): cut the droplet at 50 % of its peak contrast and take the
centre of that cross-section (§2.2.1 of the paper), made robust for a real rig.

Per view:

1. crop the view (a numpy view of the frame, never written to) and make a float copy;
2. fit a smooth background (robust polynomial, :func:`blobs.estimate_background`) so vignetting and
   the darker mirror view do not matter, and turn the view into signed contrast for the polarity
   (positive where the droplet is), divided by the local background level so multiplicative
   shading does not tilt the droplet (:func:`blobs.signed_contrast`);
3. Gaussian-filter it (``sigma_px``);
4. find blobs above half the minimum contrast (``min_contrast_grey`` or ``min_contrast_noise`` ×
   the pixel noise, whichever is larger) and keep those whose peak reaches it; cut each into the
   regions of the objects in it, every object at ``threshold_fraction`` of its own peak
   (:meth:`PaperDetector._cut`). Regions touching the view's top edge are the nozzle, never the
   droplet; the droplet is the largest compact (``min_circularity``) droplet-sized region; the
   other, smaller ones are satellites;
5. refine the droplet: fit a plane to the ground in a ring around it (other blobs masked out),
   cut at ``threshold_fraction`` of its own peak above that plane, and take the centroid of the
   cut: by default (``centroid = "area"``) of the cross-section itself with subpixel edges, each
   pixel weighted by the fraction of it inside the cut contour (:func:`blobs.coverage`).

Statuses: ``none`` (no blob reaches the minimum contrast; or none is a compact droplet-sized
region apart from the nozzle, including a droplet still attached to or overlapping the tip, which
the nozzle's own cut runs into), ``several`` (a second droplet-sized region has more than
``several_area_ratio`` of the largest's area; or the droplet's cut runs into another region; or
the nozzle or another blob is so close that its blurred skirt could pull the centroid by more
than ``max_neighbour_bias_px``), ``edge`` (the droplet's cut comes within ``edge_margin_px`` of
the view's border; the biased centroid is still given). A failure inside is reported as
``error`` with its message, never raised.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal, Sequence

import cv2
import numpy as np
from pydantic import Field

from dropwatch.api import (DetectStatus, Polarity, Registration, RigContext, ViewRect,
                           ViewResult, hookimpl)

from . import blobs, coarse_search, shapes, sizes
from .per_view import detect_each_view


def _span(centre: float, radius: float, margin: int, first: int, last: int,
          size: int) -> tuple[int, int]:
    """The refinement box along one axis: the droplet's circle with the margin, widened to the
    whole region (with the margin) when the region reaches past it: a droplet with a tail or a
    ligament, which is longer than the circle of its area."""
    lo, hi = max(0, int(centre - radius) - margin), min(size, int(centre + radius) + margin + 1)
    if first < lo or last >= hi:
        lo, hi = max(0, min(lo, first - margin)), min(size, max(hi, last + margin + 1))
    return lo, hi


class PaperDetectorSettings(sizes.PixelSizes):
    sigma_px: float = Field(
        1.5, ge=0, le=20,
        description="Sigma of the Gaussian filter applied to the contrast image, pixels (0: none).")
    threshold_fraction: float = Field(
        0.5, gt=0, lt=1,
        description="The droplet's region is where its contrast exceeds this fraction of its peak "
                    "contrast above the local background (the paper: 0.5).")
    min_contrast_grey: float = Field(
        8.0, ge=0,
        description="A droplet's peak contrast must reach at least this many grey levels (of the "
                    "input's own scale: 0–255 for 8-bit, 0–65535 for 16-bit).")
    min_contrast_noise: float = Field(
        6.0, ge=0,
        description="…and at least this many times the view's pixel noise (robust sigma).")
    min_diameter_um: float = Field(
        30.0, gt=0,
        description="Smallest equivalent diameter of the cut region that counts as a droplet, "
                    "µm (at the rig's scene.um_per_px); smaller blobs are satellites.")
    max_diameter_um: float = Field(
        375.0, gt=0,
        description="Largest equivalent diameter of a droplet, µm; larger blobs are ignored.")
    min_circularity: float = Field(
        0.85, ge=0, le=1,
        description="A droplet's cut region must have at least this circularity (4πA/P²; a "
                    "droplet's is above 0.9). Not asked of a region cut by the view's border, "
                    "which is reported as 'edge'.")
    several_area_ratio: float = Field(
        0.5, gt=0, le=1,
        description="Status 'several' when a second droplet-sized region has more than this "
                    "fraction of the largest one's area.")
    min_satellite_area_px: int = Field(
        4, ge=1,
        description="Smallest region (pixels) counted as a satellite; smaller ones are noise.")
    max_neighbour_bias_px: float = Field(
        0.05, gt=0,
        description="Status 'several' when the blurred skirt of the nozzle or another blob close "
                    "to the droplet could pull its centroid by more than this, pixels (estimated "
                    "from the gap and the droplet's edge blur).")
    edge_margin_px: int = Field(
        1, ge=0,
        description="Status 'edge' when the droplet's cut region comes within this many pixels of "
                    "the view's border (0: only when it touches it).")
    centroid: Literal["area", "weighted", "binary"] = Field(
        "area",
        description="'area': centroid of the cut cross-section with subpixel edges (each pixel "
                    "weighted by the part of it inside the cut); 'weighted': centre of the "
                    "contrast above the cut; 'binary': plain centroid of the cut's pixels.")
    normalize_background: bool = Field(
        True,
        description="Divide the contrast by the local background level (scaled back to grey "
                    "levels), so multiplicative shading does not tilt the droplet.")
    local_plane: bool = Field(
        True,
        description="Refine the background under the droplet with a plane fitted to a ring of "
                    "ground around it.")
    background_block_px: int = Field(
        8, ge=1, description="Block size of the background fit, pixels.")
    background_degree: int = Field(
        4, ge=0, le=8, description="Degree of the 2-D polynomial background of each view.")
    coarse_search_above_px: int = Field(
        512, ge=0,
        description="A view longer than this on a side is searched first reduced to at most "
                    "this (an integer factor), then measured at full resolution around the "
                    "droplet found: a large sensor's search costs about a 512×384 one's "
                    "(0: always at full resolution).")


@dataclass(frozen=True, eq=False)
class _Region:
    """A cut region of one blob, view coordinates. Compared by identity: two regions of one
    blob are two objects, and comparing their masks by value is meaningless (and raises)."""

    blob: blobs.Blob  # the low-threshold blob it belongs to
    mask: np.ndarray  # boolean, over the blob's bounding box
    area_px: float
    circularity: float
    peak: float  # the object's own peak contrast
    top: bool  # touches the view's top edge: part of the nozzle
    border: bool  # touches the view's left, right or bottom edge
    attached: bool = False  # the nozzle's own cut runs into it: not yet apart from the nozzle
    parent: "_Region | None" = None  # the region this droplet's head was cut out of

    def in_view(self, shape: tuple[int, int]) -> np.ndarray:
        """The region as a mask over the whole view."""
        full = np.zeros(shape, bool)
        b = self.blob
        full[b.y0:b.y1, b.x0:b.x1] = self.mask
        return full


MAX_EXTRA_PEAKS = 16  # local maxima examined per blob beyond its main cut


def _components(mask: np.ndarray) -> list[np.ndarray]:
    """The 8-connected regions of a boolean mask, each as a boolean mask."""
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    return [lab == i for i in range(1, n)]


def _result(view: ViewRect, status: DetectStatus, message: str, **kw) -> ViewResult:
    return ViewResult(view=view.name, status=status, message=message, **kw)


class PaperDetector:
    """Per view: background → contrast → Gaussian → blobs → 50 % cut → centroid."""

    def __init__(self, settings: PaperDetectorSettings | None = None,
                 context: RigContext | None = None) -> None:
        self.settings = settings or PaperDetectorSettings()
        self.context = context
        self.min_diameter_px, self.max_diameter_px = sizes.diameter_range_px(self.settings,
                                                                             context)
        self._coarse: tuple[int, PaperDetector] | None = None  # (factor, detector) of the last

    def detect(self, image: np.ndarray, views: Sequence[ViewRect],
               polarity: Polarity) -> list[ViewResult]:
        return detect_each_view(self.detect_view, image, views, polarity, "paper")

    def detect_view(self, image: np.ndarray, view: ViewRect, polarity: Polarity) -> ViewResult:
        k = coarse_search.factor(view, self.settings.coarse_search_above_px)
        if k == 1:
            return self._detect_view(image, view, polarity)
        if self._coarse is None or self._coarse[0] != k:
            cs = coarse_search.coarse_settings(self.settings, PaperDetectorSettings, k,
                                               self.min_diameter_px, self.max_diameter_px)
            self._coarse = (k, PaperDetector(cs))
        return coarse_search.coarse_to_fine(self._coarse[1], self._detect_view, image, view,
                                            polarity, k)

    def _detect_view(self, image: np.ndarray, view: ViewRect,
                     polarity: Polarity) -> ViewResult:
        s = self.settings
        arr = np.asarray(image)
        if arr.ndim not in (2, 3) or arr.size == 0:
            return _result(view, DetectStatus.NONE, f"not an image: shape {arr.shape}")
        crop, x_off, y_off = blobs.crop_view(arr, view)  # a view into the frame; only read
        h, w = crop.shape[:2]
        if h < 8 or w < 8:
            return _result(view, DetectStatus.NONE, f"view too small: {w}×{h} px inside the image")

        dark = Polarity(polarity) is Polarity.DARK
        contrast, bg, noise = blobs.contrast_image(crop, dark, s.sigma_px, s.normalize_background,
                                                   s.background_block_px, s.background_degree)
        accept = max(s.min_contrast_grey, s.min_contrast_noise * noise, 1e-6)

        found, labels = blobs.find_blobs(contrast, 0.5 * accept, s.min_satellite_area_px)
        strong = [b for b in found if b.peak >= accept]
        if not strong:
            peak = max((b.peak for b in found), default=float(contrast.max()))
            return _result(view, DetectStatus.NONE,
                           f"no blob reaches the minimum contrast {accept:.1f} "
                           f"(highest {peak:.1f}, noise {noise:.2f})", contrast=peak)

        regions, merged = [], 0
        for b in strong:  # loop over blobs
            cut, m = self._cut(contrast, labels, b, accept)
            regions += cut
            merged += m
        a_min = np.pi * (self.min_diameter_px / 2) ** 2
        a_max = np.pi * (self.max_diameter_px / 2) ** 2
        regions += self._heads(regions, contrast.shape)
        parents = {id(r.parent) for r in regions if r.parent is not None}
        free = [r for r in regions if not r.top and not r.attached and id(r) not in parents]
        attached = sum(r.attached for r in regions)
        drops = sorted((r for r in free if a_min <= r.area_px <= a_max
                        and (r.circularity >= s.min_circularity if not r.border
                             else self._leaving(r, contrast.shape))),
                       key=lambda r: -r.area_px)
        inside = [r.peak for r in drops if not r.border]
        if inside:  # droplets of a view are as dark as each other; vignetting at a border is not
            drops = [r for r in drops if not r.border or r.peak >= shapes.DARK_AS * max(inside)]
        if not drops:
            merges = f", {merged} merged with the nozzle or a blob" if merged else ""
            merges += f", {attached} attached to the nozzle" if attached else ""
            return _result(view, DetectStatus.NONE,
                           f"no compact droplet-sized blob ({len(free)} small or odd blobs, "
                           f"{len(regions) - len(free) - attached} at the nozzle{merges})",
                           satellites=len(free))
        drop = drops[0]
        comparable = [r for r in drops[1:] if r.area_px > s.several_area_ratio * drop.area_px]
        # a satellite is smaller than the droplet, not a faint speck of noise beside it, and if
        # the border cuts it as dark as a droplet (what vignetting leaves there is neither)
        satellites = sum(1 for r in free if r is not drop and r not in comparable
                         and r.area_px < drop.area_px and r.peak >= shapes.FAINTEST_SATELLITE * drop.peak
                         and (not r.border or r.peak >= shapes.DARK_AS * drop.peak))
        if comparable:
            return _result(view, DetectStatus.SEVERAL,
                           f"{1 + len(comparable)} droplet-sized blobs (areas "
                           + ", ".join(f"{r.area_px:.0f}" for r in [drop, *comparable])
                           + " px)", contrast=drop.peak, satellites=satellites)
        others = [r for r in regions if r is not drop and r is not drop.parent]
        if drop.parent is not None:
            satellites += self._pieces(drop)
        return self._refine(view, contrast, bg, labels, drop, others, satellites, x_off, y_off)

    def _leaving(self, region: _Region, shape: tuple[int, int]) -> bool:
        """Whether a region the view's border cuts is a droplet leaving the view
        (:func:`shapes.cut_disk`), not what vignetting leaves at the border."""
        b = region.blob
        inside = np.zeros(region.mask.shape, bool)
        h, w = shape
        inside[max(0, 1 - b.y0):max(0, h - 1 - b.y0), max(0, 1 - b.x0):max(0, w - 1 - b.x0)] = True
        return shapes.cut_disk(region.mask, inside, self.min_diameter_px / 2,
                              self.max_diameter_px / 2)

    def _heads(self, regions: list[_Region], shape: tuple[int, int]) -> list[_Region]:
        """The round droplets in regions that hold more than one: a droplet with its ligament or
        a touching satellite, or one hanging from the nozzle by a ligament
        (:func:`shapes.droplet_head`). A droplet still on the nozzle, which no thin neck joins
        to it, stays part of the nozzle."""
        s = self.settings
        heads = []
        for r in regions:  # loop over regions
            if r.attached or (r.circularity >= s.min_circularity and not (r.top or r.border)):
                continue  # a droplet the nozzle's own cut runs into overlaps it: no head
            if r.top and not shapes.may_hang(r.mask, self.min_diameter_px / 2):
                continue
            head = shapes.droplet_head(r.mask, self.min_diameter_px / 2, self.max_diameter_px / 2,
                                      from_top=r.top)
            if head is None:
                continue
            b, (h, w) = r.blob, shape
            ys, xs = np.nonzero(head)
            if (b.y0 + ys.min() == 0 or b.x0 + xs.min() == 0 or b.y0 + ys.max() == h - 1
                    or b.x0 + xs.max() == w - 1):
                continue  # cut by the view's border: a droplet leaving it, if any (_leaving)
            area, _, circ = blobs.shape_of(head)
            if circ >= s.min_circularity:
                heads.append(_Region(r.blob, head, area, circ, r.peak, False, False,
                                     parent=r))
        return heads

    def _pieces(self, drop: _Region) -> int:
        """How many satellites the droplet's head was cut from (a ligament, long and thin, is
        none)."""
        grow = cv2.dilate(drop.mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        rest = drop.parent.mask & ~grow
        if drop.parent.top or drop.parent.attached:
            return 0  # the rest is the nozzle (and its ligament)
        return shapes.satellite_pieces(rest, self.settings.min_satellite_area_px)

    def _cut(self, contrast: np.ndarray, labels: np.ndarray, blob: blobs.Blob,
             accept: float) -> tuple[list[_Region], int]:
        """Cut one blob into the regions of the objects in it, and count the objects that could
        not be cut apart.

        The objects are the peaks of the blob's regions above ``threshold_fraction`` of its
        peak, and the further local maxima of at least ``accept`` outside those (a faint
        satellite or defocused droplet in the skirt of a brighter one). From the highest down,
        each object's region is where the blob exceeds ``threshold_fraction`` of that object's
        own peak; a region that runs into a higher object's is dropped (a shoulder, or a droplet
        merged with the nozzle: counted in the second value when it was a region of its own at
        the blob's threshold).

        A blob that enters from the top edge holds the nozzle: its cut at ``threshold_fraction``
        of the nozzle's level on the top row is the nozzle's region, and a region that it runs
        into is marked ``attached`` (a droplet overlapping or still touching the tip)."""
        s = self.settings
        f = s.threshold_fraction
        box = (slice(blob.y0, blob.y1), slice(blob.x0, blob.x1))
        values = contrast[box]
        own = labels[box] == blob.label
        first = own & (values >= f * blob.peak)
        seeds = []  # (peak, x, y, is a region of the first cut)
        for mask in _components(first):  # loop over regions
            i = int(np.argmax(np.where(mask, values, -np.inf)))
            y, x = divmod(i, values.shape[1])
            seeds.append((float(values[y, x]), x, y, True))
        k = np.ones((5, 5), np.uint8)
        near = cv2.dilate(first.astype(np.uint8), k).astype(bool)
        peaks = own & ~near & (values >= accept) & (values >= cv2.dilate(values, k))
        ys, xs = np.nonzero(peaks)
        for i in np.argsort(-values[ys, xs])[:MAX_EXTRA_PEAKS]:  # loop over local maxima
            seeds.append((float(values[ys[i], xs[i]]), int(xs[i]), int(ys[i]), False))
        taken = np.zeros(values.shape, bool)
        out, merged = [], 0
        for peak, x, y, was_region in sorted(seeds, key=lambda t: -t[0]):  # loop over objects
            if taken[y, x]:
                continue
            mask = blobs.region_at(own & (values >= f * peak), (x, y))
            if (mask & taken).any():
                merged += int(was_region)
                continue
            taken |= mask
            area = int(mask.sum())
            if area < s.min_satellite_area_px:
                continue
            _, _, circ = blobs.shape_of(mask)
            if circ < s.min_circularity:  # a ring? The lensing spot is inside the droplet
                mask = shapes.fill_holes(mask)
                area = int(mask.sum())
                _, _, circ = blobs.shape_of(mask)
            h, w = contrast.shape
            top = blob.y0 == 0 and bool(mask[0].any())
            border = ((blob.x0 == 0 and bool(mask[:, 0].any()))
                      or (blob.x1 == w and bool(mask[:, -1].any()))
                      or (blob.y1 == h and bool(mask[-1].any())))
            out.append(_Region(blob, mask, float(area), circ, peak, top, border))
        if blob.y0 == 0 and own[0].any():
            row = np.where(own[0], values[0], -np.inf)
            x = int(np.argmax(row))
            nozzle = blobs.region_at(own & (values >= f * float(row[x])), (x, 0))
            out = [dataclasses.replace(r, attached=True)
                   if not r.top and (r.mask & nozzle).any() else r for r in out]
        return out, merged

    def _refine(self, view: ViewRect, contrast: np.ndarray, bg: np.ndarray, labels: np.ndarray,
                drop: _Region, others: list[_Region], satellites: int, x_off: int,
                y_off: int) -> ViewResult:
        """Cut the droplet at its own threshold above a ring-fitted plane; centroid and shape.
        ``others``: the other regions of the view, which the droplet's cut must not reach."""
        s = self.settings
        h, w = contrast.shape
        b = drop.blob
        ys, xs = np.nonzero(drop.mask)
        cy, cx = b.y0 + ys.mean(), b.x0 + xs.mean()
        radius = max(np.sqrt(drop.area_px / np.pi), 1.0)
        margin = int(np.ceil(radius + 3 * s.sigma_px + 12))
        x0, x1 = _span(cx, radius, margin, b.x0 + int(xs.min()), b.x0 + int(xs.max()), w)
        y0, y1 = _span(cy, radius, margin, b.y0 + int(ys.min()), b.y0 + int(ys.max()), h)
        roi = contrast[y0:y1, x0:x1]
        corrected = roi
        if s.local_plane:
            # ground: pixels of no blob, kept away from the blobs' blurred rims
            occupied = (labels[y0:y1, x0:x1] > 0).astype(np.uint8)
            grow = int(np.ceil(2 * s.sigma_px)) + 2
            occupied = cv2.dilate(occupied, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8))
            coef = blobs.fit_plane(roi, occupied == 0)
            if coef is not None:
                corrected = roi - blobs.plane(roi.shape, coef)
        # the droplet's own peak, searched over its region
        seed = np.zeros(roi.shape, bool)
        seed[b.y0 + ys - y0, b.x0 + xs - x0] = True
        values = np.where(seed, corrected, -np.inf)
        py, px = np.unravel_index(int(np.argmax(values)), values.shape)
        peak = float(corrected[py, px])
        threshold = s.threshold_fraction * peak
        region = blobs.region_at(corrected >= threshold, (int(px), int(py)))
        tail = np.zeros(region.shape, bool)
        spot = shapes.fill_holes(region) & ~region
        if spot.any():  # the lensing spot counts as inside: its cut edge is no droplet edge
            region |= spot
            corrected = np.where(spot, max(peak, float(corrected.max())), corrected)
        shape = blobs.shape_of(region)
        if not drop.border and (drop.parent is not None or shape[2] < s.min_circularity):
            head = shapes.droplet_head(region, self.min_diameter_px / 2, self.max_diameter_px / 2,
                                      from_top=y0 == 0 and bool(region[0].any()))
            if head is None or blobs.shape_of(head)[2] < s.min_circularity:
                return _result(view, DetectStatus.SEVERAL, "the droplet cannot be cut apart "
                               "from what it touches at its own threshold",
                               contrast=float(peak), satellites=satellites)
            # what joins it, from 3 px beyond its outline (nearer lies the droplet's own edge)
            near_head = cv2.dilate(head.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
            # the ligament adds nothing to the cut, not even next to the droplet, where the
            # droplet's edge is the circle
            corrected = np.where(region & ~head, 0.0, corrected)
            region, tail = head, region & ~near_head
            shape = blobs.shape_of(region)
        self._not_droplet(tail | spot, (y0, x0))
        area, diameter, circularity = shape
        ry, rx = np.nonzero(region)
        peak_grey = blobs.grey_at(bg, x0 + int(px), y0 + int(py), peak, s.normalize_background)
        m = s.edge_margin_px
        at_view_edge = (y0 + ry.min() <= m or x0 + rx.min() <= m
                        or y0 + ry.max() >= h - 1 - m or x0 + rx.max() >= w - 1 - m)
        at_roi_edge = (ry.min() == 0 and y0 > 0) or (rx.min() == 0 and x0 > 0) or \
                      (ry.max() == roi.shape[0] - 1 and y1 < h) or \
                      (rx.max() == roi.shape[1] - 1 and x1 < w)
        runs_into = any((r.in_view((h, w))[y0:y1, x0:x1] & region).any() for r in others
                        if r.blob.x0 < x1 and r.blob.x1 > x0 and r.blob.y0 < y1 and r.blob.y1 > y0)
        if at_roi_edge or runs_into:
            return _result(view, DetectStatus.SEVERAL,
                           "the droplet merges with another blob at its threshold",
                           contrast=peak_grey, satellites=satellites)
        bias, gap = self._neighbour_bias(corrected, region, peak, others, (h, w), (y0, y1, x0, x1))
        if bias > s.max_neighbour_bias_px:
            return _result(view, DetectStatus.SEVERAL,
                           f"the droplet is {gap:.1f} px from the nozzle or another blob, whose "
                           f"skirt may pull its centroid by ~{bias:.2f} px",
                           contrast=peak_grey, satellites=satellites)

        def neighbours() -> np.ndarray:  # the other blobs and regions over the ROI, for _centre
            # and the droplet's ligament and lensing spot, which no disk model describes
            near = (labels[y0:y1, x0:x1] > 0) & (labels[y0:y1, x0:x1] != b.label) | tail | spot
            for r in others:  # loop over regions
                if r.blob.x0 < x1 and r.blob.x1 > x0 and r.blob.y0 < y1 and r.blob.y1 > y0:
                    near |= r.in_view((h, w))[y0:y1, x0:x1]
            return near

        u, v, failure = self._centre(corrected, region, threshold, peak, neighbours)
        common = dict(u_px=x_off + x0 + u, v_px=y_off + y0 + v, diameter_px=diameter,
                      circularity=circularity, contrast=peak_grey, satellites=satellites)
        if at_view_edge:
            return _result(view, DetectStatus.EDGE, "; ".join(
                t for t in ("the droplet touches the view's border", failure) if t), **common)
        if failure:
            return _result(view, DetectStatus.ERROR, failure, **common)
        return _result(view, DetectStatus.OK, "", **common)

    def _not_droplet(self, mask: np.ndarray, origin: tuple[int, int]) -> None:
        """Told, per droplet refined, the pixels next to it that belong to it but are no part
        of a disk: its ligament and its lensing spot (``mask`` over the ROI whose top-left view
        pixel is ``origin`` (y, x)). A subclass that models the disk leaves them out."""

    def _centre(self, corrected: np.ndarray, region: np.ndarray, threshold: float, peak: float,
                neighbours) -> tuple[float, float, str]:
        """The droplet's centre ``(x, y)`` in the coordinates of the ROI ``corrected`` (the
        plane-corrected contrast around it), from its ``region`` cut at ``threshold`` (of its
        ``peak``), and a failure message ('' if none: the result is then 'ok'). ``neighbours()``
        gives the mask of the other blobs over the ROI. Subclasses override only this."""
        u, v = blobs.centroid(corrected, region, threshold, self.settings.centroid)
        return u, v, ""


    @staticmethod
    def _neighbour_bias(corrected: np.ndarray, region: np.ndarray, peak: float,
                        others: list[_Region], shape: tuple[int, int],
                        roi: tuple[int, int, int, int]) -> tuple[float, float]:
        """The largest :func:`blobs.skirt_bias_px` of the other regions inside the ROI around the
        droplet, and that region's gap (0, inf when there is none)."""
        y0, y1, x0, x1 = roi
        near = [r for r in others
                if r.blob.x0 < x1 and r.blob.x1 > x0 and r.blob.y0 < y1 and r.blob.y1 > y0]
        masks = [(r, r.in_view(shape)[y0:y1, x0:x1]) for r in near]
        masks = [(r, m) for r, m in masks if m.any()]
        if not masks:
            return 0.0, float("inf")
        sigma = blobs.edge_sigma_px(corrected, region, peak)
        sigma = 0.5 if not np.isfinite(sigma) else float(np.clip(sigma, 0.5, 20.0))
        dist = cv2.distanceTransform((~region).astype(np.uint8), cv2.DIST_L2, 5)
        worst = (0.0, float("inf"))
        for r, m in masks:  # loop over neighbouring regions
            gap = max(float(dist[m].min()) - 1.0, 0.0)  # between the two cut contours
            bias = blobs.skirt_bias_px(gap, sigma, r.peak, peak)
            if bias > worst[0]:
                worst = (bias, gap)
        return worst


@hookimpl
def dropwatch_detectors():
    yield Registration(
        "paper", PaperDetector, PaperDetectorSettings,
        "Threshold at 50 % of the droplet's peak contrast, centroid of the cut (the paper's).")

"""The shape of a droplet in a cut region, as real shadowgraphs draw it: the bright lensing spot
inside it, a ligament or a touching satellite or the nozzle's ligament joined to it, the view's
border cutting it. Pure functions of boolean masks (:mod:`.blobs` makes the regions)."""

from __future__ import annotations

import cv2
import numpy as np

from .blobs import region_at, shape_of


def fill_holes(region: np.ndarray) -> np.ndarray:
    """The region with its holes filled: a backlit droplet focuses the light into a bright
    spot at its centre, which is inside the droplet although it is not dark."""
    m = np.pad(np.asarray(region, dtype=np.uint8), 1)
    outside = m.copy()
    cv2.floodFill(outside, None, (0, 0), 2)  # the background reachable from the padded border
    return (outside != 2)[1:-1, 1:-1]


NECK_RATIO = 0.45  # widest join, as a half-width over the droplet's radius, cut off a droplet
# ... and off the nozzle: only a ligament, which is thinner than the nozzle's tip
LIGAMENT_RATIO = 0.3
OWN_OUTLINE = 0.75  # least part of a droplet's outline that is the region's outline
DARK_AS = 0.5  # the droplets of a view are this much as dark as each other; vignetting is not
FAINTEST_SATELLITE = 0.1  # of the droplet's contrast: a blurred satellite keeps more
LIGAMENT_CIRCULARITY = 0.5  # a piece cut off a droplet less round than this is its ligament


def may_hang(region: np.ndarray, min_radius_px: float) -> bool:
    """Whether a region that enters from the view's top edge can hold a droplet hanging from a
    ligament: some row at least a droplet wide lies below a row thin enough to be its ligament
    (:data:`LIGAMENT_RATIO` of it). A nozzle's tip narrows to its end and a droplet still on
    it has no neck, so neither needs :func:`droplet_head`'s search (a cheap test, per row)."""
    widths = np.asarray(region, dtype=bool).sum(axis=1).astype(np.float64)
    above = np.minimum.accumulate(np.where(widths > 0, widths, np.inf))
    thin_above = np.concatenate([[np.inf], above[:-1]])  # the thinnest row above each row
    wide = widths >= 2 * min_radius_px
    return bool((wide & (thin_above <= LIGAMENT_RATIO * widths * 1.2 + 1)).any())


def droplet_head(region: np.ndarray, min_radius_px: float, max_radius_px: float,
                 from_top: bool = False) -> np.ndarray | None:
    """The round droplet in a region that holds more (a ligament, a touching satellite, the
    nozzle it hangs from by a ligament): found as the largest disk that fits in the region away
    from what is thinner than it, grown back to the droplet's outline; None when there is none
    of ``min_radius_px``–``max_radius_px``.

    The centres of the disks of radius ρ that fit fall apart, as ρ grows past the half-width of
    a ligament or the radius of a satellite, into one piece per object. Tried from thin to
    thick, the first ρ at which a piece holds a disk of the droplet's size, at most
    :data:`NECK_RATIO` of its radius, gives the droplet: what joins it is thinner than that. A
    droplet that merges into anything wider (the nozzle's tip, a satellite near its own size)
    is not cut apart; nor from the nozzle, unless by a ligament of :data:`LIGAMENT_RATIO`.
    ``from_top``: the region enters from the view's top edge, and a piece whose disks reach that
    edge is the nozzle plate, never a droplet. The outline: the region near that disk opened by
    a disk of 0.6 of its radius (a disk is open under any smaller disk; what is thinner is cut
    off), then the circle through the part of it that is the region's own outline, so that no
    fillet is left where a ligament joined. A disk carved out of a wide dark patch, whose
    outline is mostly not the region's (what vignetting leaves at a border), is None."""
    filled = fill_holes(region)
    dist = cv2.distanceTransform(np.pad(filled, 1).astype(np.uint8), cv2.DIST_L2,
                                 cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    if float(dist.max()) < min_radius_px:
        return None
    rows = np.arange(dist.shape[0], dtype=np.float32)[:, None]
    reach = rows - dist  # the top of each pixel's inscribed disk
    best = None
    rho = 1.5
    neck = LIGAMENT_RATIO if from_top else NECK_RATIO
    flat_dist, flat_reach = dist.ravel(), reach.ravel()
    while best is None and rho <= max(0.7 * max_radius_px, 1.5):
        n, lab = cv2.connectedComponents((dist >= rho).astype(np.uint8), connectivity=8,
                                         ltype=cv2.CV_32S)
        flat = lab.ravel()
        largest = np.zeros(n, np.float32)  # per piece: its largest disk, and (from the top)
        np.maximum.at(largest, flat, flat_dist)
        highest = np.full(n, np.inf, np.float32)  # the highest its disks reach
        if from_top:
            np.minimum.at(highest, flat, flat_reach)
        fits = ((largest >= min_radius_px) & (largest <= max_radius_px)
                & (rho <= neck * largest + 1e-6) & (highest > 1.0))  # above 1: not the plate
        fits[0] = False
        if fits.any():
            i = int(np.argmax(np.where(fits, largest, -1)))
            y, x = np.unravel_index(int(np.argmax(np.where(lab == i, dist, 0))), dist.shape)
            best = (float(largest[i]), int(x), int(y))
        rho *= 1.4
    if best is None:
        return None
    r, x, y = best
    yy, xx = np.ogrid[:dist.shape[0], :dist.shape[1]]
    reach = 1.3 * r + 2
    near = filled & ((yy - y) ** 2 + (xx - x) ** 2 <= reach ** 2)
    k = max(1, int(0.6 * r))
    # opened over the disk's box only (plus the kernel): the region may be a whole nozzle plate
    ya, yb = max(0, int(y - reach) - k - 1), min(dist.shape[0], int(y + reach) + k + 2)
    xa, xb = max(0, int(x - reach) - k - 1), min(dist.shape[1], int(x + reach) + k + 2)
    opened = np.zeros(near.shape, bool)
    opened[ya:yb, xa:xb] = open_by_disk(near[ya:yb, xa:xb], k)
    head = region_at(opened, (x, y))
    if not head.any():
        return None
    # A droplet's outline is the region's own; a disk carved out of a wide dark patch (what
    # vignetting leaves at a border) has an outline the region does not have.
    k3 = np.ones((3, 3), np.uint8)
    rim = head & ~cv2.erode(head.astype(np.uint8), k3, borderType=cv2.BORDER_CONSTANT,
                            borderValue=0).astype(bool)
    outside = cv2.dilate((~np.pad(filled, 1)).astype(np.uint8), k3).astype(bool)[1:-1, 1:-1]
    own = rim & outside
    if rim.sum() == 0 or own.sum() < OWN_OUTLINE * rim.sum():
        return None
    # The opening leaves fillets where a ligament joins; the circle through the droplet's own
    # outline does not.
    oy, ox = np.nonzero(own)
    circle = fit_circle(ox.astype(np.float64), oy.astype(np.float64))
    if circle is None:
        return head
    cx, cy, cr = circle
    disk = (yy - cy) ** 2 + (xx - cx) ** 2 <= (cr + 0.5) ** 2
    return region_at(filled & disk, (x, y)) if (filled & disk)[y, x] else head


def open_by_disk(mask: np.ndarray, radius_px: float) -> np.ndarray:
    """The morphological opening of a boolean mask by a disk: the union of the disks of
    ``radius_px`` that fit in it, from two Euclidean distance transforms (linear time, where a
    disk-shaped kernel costs its area per pixel)."""
    m = np.pad(np.asarray(mask, dtype=np.uint8), 1)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    centres = (inside > radius_px).astype(np.uint8)  # a disk of the radius fits around it
    if not centres.any():
        return np.zeros(mask.shape, bool)
    reach = cv2.distanceTransform(1 - centres, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return ((reach <= radius_px) & (m > 0))[1:-1, 1:-1]


def fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float] | None:
    """The circle (centre x, centre y, radius) through points, by the algebraic (Kåsa) least
    squares fit; None for fewer than 3 points or a degenerate fit."""
    if len(x) < 3:
        return None
    a = np.column_stack([x, y, np.ones_like(x)])
    sol, *_ = np.linalg.lstsq(a, x * x + y * y, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    r2 = sol[2] + cx * cx + cy * cy
    return (float(cx), float(cy), float(np.sqrt(r2))) if r2 > 0 else None


def cut_disk(region: np.ndarray, inside: np.ndarray, min_radius_px: float,
             max_radius_px: float) -> bool:
    """Whether a region that the view's border cuts is a disk of droplet size seen in part: the
    outline it has inside the view (``inside``: the pixels not on the view's border) lies on a
    circle of ``min_radius_px``–``max_radius_px`` (algebraic fit, RMS under 5 % of the radius
    and at least 1 px), and the region lies within that circle. What vignetting or a dark corner
    leaves at a border is no circle, and is not taken for a droplet leaving the view."""
    m = np.asarray(region, dtype=np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return False
    pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    keep = inside[pts[:, 1].astype(int), pts[:, 0].astype(int)]
    pts = pts[keep]
    if len(pts) < 8:
        return False
    x, y = pts[:, 0], pts[:, 1]
    circle = fit_circle(x, y)
    if circle is None:
        return False
    cx, cy, r = circle
    rms = float(np.sqrt(np.mean((np.hypot(x - cx, y - cy) - r) ** 2)))
    if not (min_radius_px <= r <= max_radius_px) or rms > max(1.0, 0.05 * r):
        return False
    ry, rx = np.nonzero(m)
    return bool(np.mean(np.hypot(rx - cx, ry - cy) <= r + 2) >= 0.95)


def satellite_pieces(rest: np.ndarray, min_area_px: int) -> int:
    """How many satellites lie in ``rest``, what a droplet's region holds beyond the droplet:
    its pieces of at least ``min_area_px`` that are round enough (a ligament, long and thin, is
    none)."""
    n, lab = cv2.connectedComponents(np.asarray(rest, dtype=np.uint8), connectivity=8,
                                     ltype=cv2.CV_32S)
    return sum(1 for i in range(1, n) if (lab == i).sum() >= min_area_px
               and shape_of(lab == i)[2] >= LIGAMENT_CIRCULARITY)

"""Which droplet of the real view is which of the mirror view's, when several nozzles jet at once.

Two droplets seen in both views give four centroids and two ways to pair them. The epipolar
gate (a pair's triangulation residual, px) rejects pairs whose rays miss each other, but on a
catadioptric rig whose views both image height as v, every droplet at one height lies on one
epipolar row: the gate alone cannot pair a row of droplets fired together. The nozzle row can:
a pair is **plausible** only if its triangulated point traces back to the nozzle plate (along
the vertical, or along a given flight direction) within ``prior_radius_um`` of a nozzle that
fired. A wrong pair of a row at angle d to X traces to a point a part of the pitch off the row
(half of it at 45°), so a radius below that separates them; near d = 0° or 90° the row is seen
end-on in one view and no radius can.

:func:`correspond` returns the pairs it can make without a guess — a droplet with exactly one
plausible partner that has no other claimant — and every **ambiguity** (a droplet with more
than one plausible partner, or a partner claimed by several) as such, never resolved by a
guess. Leftover droplets that trace to no nozzle are paired by the gate alone when that is
unique (a stray droplet); otherwise they are an ambiguity too.

Compiled: one call loops over the N × M candidates, gates each by its distance from the
epipolar line (the fundamental matrix, each centroid's lens undone once; on this rig a gate on
v) before the triangulation, traces the survivors and matches them to the nozzles (sorted by
x, a :class:`NozzlePrior` a caller may make once per set of fired nozzles), then chooses the
pairs; only the rare ambiguities are grouped in Python. The compiled passes check the sizes
of the arrays they are given and raise rather than write beyond one. Pure: arrays in, arrays
out.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
from numba import njit

from dropwatch.geometry import compiled_triangulation

# The epipolar pre-gate passes a candidate whose mirror centroid is within this many gates (plus
# one pixel) of the real centroid's epipolar line: looser than the residual gate it stands for
# (the residual is about half the line distance), so it only saves triangulations.
PREGATE_FACTOR = 4.0
DEFAULT_GATE_PX = 1.5


@dataclass(frozen=True)
class Ambiguity:
    """Droplets that cannot be paired without a guess: their indices in each view's list, the
    nozzles (indices into the prior's nozzles) their plausible pairs trace back to, and why."""

    real: tuple[int, ...]
    mirror: tuple[int, ...]
    nozzles: tuple[int, ...]
    why: str


@dataclass(frozen=True)
class Correspondence:
    """The pairs made (``pairs[p]`` = (real index, mirror index)), each one's triangulated
    position (µm), residual (px) and the nozzle its prior traced it to (-1: none; a stray
    paired by the gate alone), and the ambiguities."""

    pairs: np.ndarray  # (P, 2) int
    position_um: np.ndarray  # (P, 3)
    residual_px: np.ndarray  # (P,)
    nozzle: np.ndarray  # (P,) int
    ambiguities: tuple[Ambiguity, ...]


def trace_to_plate(points_um, plate_z_um: float = 0.0, direction=None) -> np.ndarray:
    """(…, 2) XY where each point's flight line meets the nozzle plate z = ``plate_z_um``:
    its own XY for a vertical flight (``direction`` None), else back along ``direction`` (a
    3-vector, e.g. the droplets' velocity; it must not be horizontal)."""
    p = np.asarray(points_um, dtype=float)
    if direction is None:
        return p[..., :2].copy()
    d = np.asarray(direction, dtype=float)
    if not abs(d[2]) > 1e-9 * (np.linalg.norm(d) + 1e-300):
        raise ValueError(f"a flight direction must not be horizontal, got {tuple(d)}")
    t = (plate_z_um - p[..., 2]) / d[2]
    return p[..., :2] + t[..., None] * d[:2]


_FUNDAMENTAL: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def fundamental(pair) -> np.ndarray:
    """The fundamental matrix F of a calibrated pair (ideal pixels): the mirror view's epipolar
    line of a real-view point x is F·x. Made once per pair."""
    F = _FUNDAMENTAL.get(pair)
    if F is None:
        P, Q = np.asarray(pair.P, float), np.asarray(pair.Q, float)
        centre = np.linalg.svd(P)[2][-1]  # the real camera's centre: P·C = 0
        e = Q @ centre
        cross = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
        F = cross @ Q @ np.linalg.pinv(P)
        F = F / np.linalg.norm(F)
        F.setflags(write=False)
        _FUNDAMENTAL[pair] = F
    return F


@njit(cache=True, nogil=True)
def _candidates(k, F, uv_r, uv_m, pregate, plate_z, d, vertical, nozzle_xy, order, xs, radius,
                gate, out):
    """Every pair (i, j) whose mirror centroid lies within ``pregate`` px of the real one's
    epipolar line (F, ideal px: each centroid's lens undone through the packed pair ``k``):
    triangulated, gated by the residual, traced to the plate and matched to the nearest nozzle
    (``xs`` the nozzles' x sorted, ``order`` their indices) within ``radius``. Row c of ``out``
    = (i, j, x, y, z, residual, passes the gate, nozzle or -1); returns the number of rows."""
    n, m = uv_r.shape[0], uv_m.shape[0]
    _check_prior(nozzle_xy, order, xs)
    if uv_r.shape[1] < 2 or uv_m.shape[1] < 2 or d.shape[0] < 3 or F.shape[0] < 3 \
            or F.shape[1] < 3:
        raise ValueError("correspondence: centroids must be N×2, the direction a 3-vector "
                         "and F 3×3")
    if out.shape[0] < n * m or out.shape[1] < 8:
        raise ValueError("correspondence: the candidates' scratch needs N·M rows of 8")
    ideal_m = np.empty((m, 2))
    for j in range(m):
        ideal_m[j, 0], ideal_m[j, 1] = compiled_triangulation._ideal(
            k, compiled_triangulation._LENS_MIRROR, uv_m[j, 0], uv_m[j, 1])
    c = 0
    for i in range(n):
        a0, a1 = compiled_triangulation._ideal(k, compiled_triangulation._LENS_REAL, uv_r[i, 0],
                                               uv_r[i, 1])
        l0 = F[0, 0] * a0 + F[0, 1] * a1 + F[0, 2]
        l1 = F[1, 0] * a0 + F[1, 1] * a1 + F[1, 2]
        l2 = F[2, 0] * a0 + F[2, 1] * a1 + F[2, 2]
        norm = math.hypot(l0, l1)
        for j in range(m):
            if not abs(l0 * ideal_m[j, 0] + l1 * ideal_m[j, 1] + l2) <= pregate * norm:
                continue
            x, y, z, r = compiled_triangulation.triangulate_ideal(k, a0, a1, ideal_m[j, 0],
                                                                  ideal_m[j, 1])
            o = out[c]
            c += 1
            o[0], o[1], o[2], o[3], o[4], o[5] = i, j, x, y, z, r
            o[6] = 1.0 if r <= gate else 0.0
            o[7] = -1.0
            if not r <= gate:
                continue
            tx, ty = x, y
            if not vertical:
                t = (plate_z - z) / d[2]
                tx, ty = x + t * d[0], y + t * d[1]
            o[7] = _nearest(tx, ty, nozzle_xy, order, xs, radius)[0]
    return c


@njit(cache=True, nogil=True)
def _check_prior(nozzle_xy, order, xs):
    """Raise unless ``order`` (indices into ``nozzle_xy``, K×2) and ``xs`` are one per
    nozzle: the compiled loops index with them unchecked."""
    if order.shape[0] != xs.shape[0] or order.shape[0] > nozzle_xy.shape[0] \
            or (nozzle_xy.shape[0] > 0 and nozzle_xy.shape[1] < 2):
        raise ValueError("correspondence: the nozzles' order and x must be one per nozzle")
    for q in range(order.shape[0]):
        if not 0 <= order[q] < nozzle_xy.shape[0]:
            raise ValueError("correspondence: a nozzle index out of range")


@njit(cache=True, nogil=True)
def _nearest(tx, ty, nozzle_xy, order, xs, radius):
    """The nozzle nearest to (tx, ty) within ``radius`` (its index, -1: none) and its distance;
    ``xs`` the nozzles' x sorted, ``order`` their indices: only those within the radius in x
    are looked at."""
    lo, hi, left = 0, xs.shape[0], tx - radius  # the first x at least tx − radius
    while lo < hi:
        mid = (lo + hi) // 2
        if xs[mid] < left:
            lo = mid + 1
        else:
            hi = mid
    best, which = math.inf, -1
    for q in range(lo, xs.shape[0]):
        if xs[q] > tx + radius:
            break
        n = order[q]
        dd = math.hypot(nozzle_xy[n, 0] - tx, nozzle_xy[n, 1] - ty)
        if dd < best:
            best, which = dd, n
    return (which, best) if best <= radius else (-1, best)


@njit(cache=True, nogil=True)
def nearest_nozzles(points_xy, nozzle_xy, radius, out_nozzle, out_distance):
    """For each point (P×2, at the plate) the nearest nozzle (K×2) within ``radius`` into
    ``out_nozzle`` (-1: none) and its distance into ``out_distance`` (inf when none is within
    the radius in x), in one compiled loop over the nozzles sorted by x."""
    if out_nozzle.shape[0] < points_xy.shape[0] or out_distance.shape[0] < points_xy.shape[0] \
            or (points_xy.shape[0] > 0 and points_xy.shape[1] < 2) \
            or (nozzle_xy.shape[0] > 0 and nozzle_xy.shape[1] < 2):
        raise ValueError("nearest_nozzles: points and nozzles must be N×2, the outputs one "
                         "per point")
    order = np.argsort(nozzle_xy[:, 0], kind="mergesort")
    xs = np.empty(order.shape[0])
    for q in range(order.shape[0]):
        xs[q] = nozzle_xy[order[q], 0]
    for i in range(points_xy.shape[0]):
        out_nozzle[i], out_distance[i] = _nearest(points_xy[i, 0], points_xy[i, 1], nozzle_xy,
                                                  order, xs, radius)


class NozzlePrior:
    """The fired nozzles (K×3 µm) as the correspondence reads them, made once per set of
    nozzles (the loop fires the same patterns again and again): their XY, their indices
    sorted by x and those x, the plate's z (their mean)."""

    def __init__(self, nozzles_um) -> None:
        nozzles = np.array(nozzles_um, float).reshape(-1, 3)
        self.nozzles_um = nozzles
        self.xy = np.ascontiguousarray(nozzles[:, :2])
        self.order = np.argsort(nozzles[:, 0], kind="stable").astype(np.int64)
        self.xs = np.ascontiguousarray(nozzles[self.order, 0])
        self.plate_z_um = float(nozzles[:, 2].mean()) if len(nozzles) else 0.0
        for a in (nozzles, self.xy, self.order, self.xs):
            a.setflags(write=False)


_DOWN = np.array([0.0, 0.0, -1.0])
_DOWN.setflags(write=False)


def correspond(pair, uv_real_px, uv_mirror_px, nozzles_um, *, prior_radius_um: float,
               gate_px: float = DEFAULT_GATE_PX, direction=None,
               prior: NozzlePrior | None = None) -> Correspondence:
    """Pair the real view's droplets (N×2 centroids) with the mirror view's (M×2) through the
    calibrated ``pair``, with the fired nozzles' positions (K×3 µm; the plate is at their mean
    z) as the prior (``prior``: the same nozzles as a :class:`NozzlePrior` made before, which
    saves making it per frame). See the module's doc."""
    uv_r = np.ascontiguousarray(uv_real_px, dtype=float).reshape(-1, 2)
    uv_m = np.ascontiguousarray(uv_mirror_px, dtype=float).reshape(-1, 2)
    n, m = len(uv_r), len(uv_m)
    if n == 0 or m == 0:
        return _empty()
    vertical = direction is None
    d = _DOWN if vertical else np.asarray(direction, float)
    if not vertical and not abs(d[2]) > 1e-9 * np.linalg.norm(d):
        raise ValueError(f"a flight direction must not be horizontal, got {tuple(d)}")
    if prior is None:
        prior = NozzlePrior(nozzles_um)
    out = np.empty((n * m, 8))
    chosen = np.empty(n * m, np.int64)
    count, made, doubtful = _pair_up(pair.packed, fundamental(pair), uv_r, uv_m,
                                     PREGATE_FACTOR * gate_px + 1.0, prior.plate_z_um, d,
                                     vertical, prior.xy, prior.order, prior.xs,
                                     float(prior_radius_um), float(gate_px), out, chosen)
    rows = out[chosen[:made]]
    ambiguities: tuple[Ambiguity, ...] = ()
    if doubtful:  # the rare case: group the pairings that cannot be told apart, for the report
        ambiguities = _ambiguities(out[:count], n, m)
    return Correspondence(rows[:, :2].astype(np.int64), rows[:, 2:5], rows[:, 5],
                          rows[:, 7].astype(np.int64), ambiguities)


@njit(cache=True, nogil=True)
def _pair_up(k, F, uv_r, uv_m, pregate, plate_z, d, vertical, nozzle_xy, order, xs, radius,
             gate, out, chosen):
    """:func:`_candidates` then :func:`_select` in one compiled call: (candidates, chosen,
    doubtful)."""
    count = _candidates(k, F, uv_r, uv_m, pregate, plate_z, d, vertical, nozzle_xy, order, xs,
                        radius, gate, out)
    made, doubtful = _select(out, count, uv_r.shape[0], uv_m.shape[0], chosen)
    return count, made, doubtful


@njit(cache=True, nogil=True)
def _select(out, count, n, m, chosen):
    """The candidate rows (of :func:`_candidates`) that are each droplet's only plausible pair
    into ``chosen``, then among the droplets in no plausible pair those that are each other's
    only one by the gate alone (strays); returns how many were chosen and how many plausible
    or gate-passing pairs were left because a droplet had more than one."""
    if count > out.shape[0] or count > chosen.shape[0] or (count > 0 and out.shape[1] < 8):
        raise ValueError("correspondence: count beyond the candidates or the chosen scratch")
    for c in range(count):
        if not (0 <= out[c, 0] < n and 0 <= out[c, 1] < m):
            raise ValueError("correspondence: a candidate's droplet index out of range")
    deg_r, deg_m = np.zeros(n, np.int64), np.zeros(m, np.int64)
    for c in range(count):
        if out[c, 7] >= 0.0:
            deg_r[int(out[c, 0])] += 1
            deg_m[int(out[c, 1])] += 1
    made = doubtful = 0
    for c in range(count):
        if out[c, 7] >= 0.0:
            if deg_r[int(out[c, 0])] == 1 and deg_m[int(out[c, 1])] == 1:
                chosen[made] = c
                made += 1
            else:
                doubtful += 1
    left_r, left_m = np.zeros(n, np.int64), np.zeros(m, np.int64)
    for c in range(count):
        i, j = int(out[c, 0]), int(out[c, 1])
        if out[c, 6] > 0.0 and deg_r[i] == 0 and deg_m[j] == 0:
            left_r[i] += 1
            left_m[j] += 1
    for c in range(count):
        i, j = int(out[c, 0]), int(out[c, 1])
        if out[c, 6] > 0.0 and deg_r[i] == 0 and deg_m[j] == 0:
            if left_r[i] == 1 and left_m[j] == 1:
                chosen[made] = c
                made += 1
            else:
                doubtful += 1
    return made, doubtful


def _ambiguities(out: np.ndarray, n: int, m: int) -> tuple[Ambiguity, ...]:
    """The groups of candidate pairings (rows of :func:`_candidates`) that share a droplet: the
    plausible ones, then among the droplets in none of those, the gate-passing ones."""
    ii, jj = out[:, 0].astype(np.int64), out[:, 1].astype(np.int64)
    plausible = out[:, 7] >= 0
    first = _unique(ii[plausible], jj[plausible], out[plausible, 7].astype(np.int64), n, m,
                    prior=True)
    used_r, used_m = np.zeros(n, bool), np.zeros(m, bool)
    used_r[ii[plausible]] = True
    used_m[jj[plausible]] = True
    rest = (out[:, 6] > 0) & ~used_r[ii] & ~used_m[jj]
    second = _unique(ii[rest], jj[rest], np.full(int(rest.sum()), -1), n, m, prior=False)
    return tuple(first + second)


def _unique(ii, jj, nozzle, n: int, m: int, *, prior: bool) -> list[Ambiguity]:
    """An :class:`Ambiguity` per connected group of the candidate edges (ii[e], jj[e]) that
    holds more than one edge (a droplet with several partners, or claimed by several)."""
    if len(ii) == 0:
        return []
    deg_r = np.bincount(ii, minlength=n)
    deg_m = np.bincount(jj, minlength=m)
    rest = np.flatnonzero(~((deg_r[ii] == 1) & (deg_m[jj] == 1)))
    parent = list(range(n + m))

    def root(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for e in rest:
        a, b = root(int(ii[e])), root(n + int(jj[e]))
        if a != b:
            parent[max(a, b)] = min(a, b)
    groups: dict[int, list[int]] = {}
    for e in rest:
        groups.setdefault(root(int(ii[e])), []).append(int(e))
    ambiguities = []
    for edges in groups.values():
        reals = tuple(sorted({int(ii[e]) for e in edges}))
        mirrors = tuple(sorted({int(jj[e]) for e in edges}))
        nozzles = tuple(sorted({int(nozzle[e]) for e in edges if nozzle[e] >= 0}))
        ambiguities.append(Ambiguity(reals, mirrors, nozzles, _why(reals, mirrors, prior)))
    return ambiguities


def _why(reals, mirrors, prior: bool) -> str:
    fit = "trace back to a fired nozzle" if prior else "pass the epipolar gate (no nozzle fits)"
    if len(mirrors) < len(reals):
        return (f"{len(reals)} real-view droplets and {len(mirrors)} mirror-view droplet(s) "
                f"{fit} in more than one pairing: they overlap in the mirror view (a row seen "
                "end-on there)")
    if len(reals) < len(mirrors):
        return (f"{len(mirrors)} mirror-view droplets and {len(reals)} real-view droplet(s) "
                f"{fit} in more than one pairing: they overlap in the real view (a row seen "
                "end-on there)")
    return (f"{len(reals)} droplets in each view {fit} in more than one pairing (the row is "
            "too near end-on for the nozzle prior)")


def _empty() -> Correspondence:
    return Correspondence(np.empty((0, 2), np.int64), np.empty((0, 3)), np.empty(0),
                          np.empty(0, np.int64), ())

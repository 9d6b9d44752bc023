"""The compiled pass both modes of the ``fast`` detector share: each row's extreme, the runs of
weighted pixels row after row, and their 8-connected blobs with moments.

Pure functions of arrays, compiled by numba; they write only the scratch arrays they are given,
whose sizes :func:`check_scratch` checks (a short array would be memory corrupted, never an
exception, without it). :mod:`.fast_window` measures one window with them, :mod:`.fast_many`
every droplet of a view.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Compiled with the fast-math flags that let LLVM vectorise the sums, not those assuming no NaN
# (a NaN seed means "none").
_FLAGS = {"reassoc", "contract", "arcp", "nsz"}
# error_model="numpy": a division by zero gives inf/NaN (as numpy) instead of a check per
# division that raises; the kernel guards the divisions that matter itself.
_jit = njit(cache=True, nogil=True, fastmath=_FLAGS, error_model="numpy")

MAX_BLOBS = 256  # blob statistics kept; further blobs (specks of noise) are left out
# the blob statistics' columns
# (B_HI: pixels weighing at least what a satellite's peak must reach)
B_N, B_PX, B_PY, B_PXX, B_PYY, B_PXY, B_M00, B_M10, B_M01, B_M20, B_M02, B_M11, B_HI, \
    B_X0, B_Y0, B_X1, B_Y1 = range(17)
B_SIZE = 17
# the runs' columns: row, first and last column, weight sums, satellite-high pixels, blob
R_Y, R_XA, R_XB, R_S0, R_S1, R_S2, R_HI, R_BLOB = range(8)
R_SIZE = 8
# uint8 rows up to this wide are summed in float32, exactly (255·Σx² over 56 px < 2²⁴)
ROW_F32_PX = 56


@_jit
def row_extremes_into(image, x0, y0, x1, y1, dark, row_extremes):
    """The window's darkest (``dark``) or brightest grey level and where it first is (window
    pixels): each row's extreme (kept in ``row_extremes``) in a loop that vectorises, then a
    search of the extreme's row."""
    best, best_y = image[y0, x0], y0
    for y in range(y0, y1):
        row = image[y, x0:x1]
        e = row[0]
        if dark:
            for x in range(row.shape[0]):
                q = row[x]
                e = q if q < e else e
            if e < best:
                best, best_y = e, y
        else:
            for x in range(row.shape[0]):
                q = row[x]
                e = q if q > e else e
            if e > best:
                best, best_y = e, y
        row_extremes[y - y0] = e
    row = image[best_y, x0:x1]
    for x in range(row.shape[0]):
        if row[x] == best:
            return best, x, best_y - y0
    return best, 0, best_y - y0


@_jit
def weight_runs(image, x0, y0, w, h, dark, level, high, row_extremes, runs):
    """The runs of weighted pixels, row after row, into ``runs`` (R_SIZE columns); returns
    their number. A pixel's weight is its contrast against ``level`` (dark: level − grey,
    bright: grey − level), zero below; ``high`` is the weight a satellite's peak must reach.
    A row whose extreme (``row_extremes``) has no weight is not read again."""
    # the contrast a + b·q of grey level q, one formula for both polarities (no branch in the
    # pixel loops, which vectorise); in integers, q has weight iff sq·q < thr
    if dark:
        a, b, sq, thr = level, -1.0, np.int32(1), np.int32(math.ceil(level))
    else:
        a, b, sq, thr = -level, 1.0, np.int32(-1), np.int32(-math.floor(level))
    # a uint8 row of at most ROW_F32_PX (a droplet's window): its sums in float32, every one
    # a whole number below 2²⁴ (Σ q·x² ≤ 255·Σx²), so exact in any order, 8 pixels a step
    # instead of 4; the weights' sums are then a·Σx^k + b·Σq·x^k, the same sums rounded once;
    # q reaches ``high`` iff sq·q ≤ hthr (found exactly below)
    exact = image.itemsize == 1 and w <= ROW_F32_PX and math.isfinite(level) \
        and math.isfinite(high) and abs(level) < 1.0e6
    hthr = 0.0
    if exact:
        k = math.floor(min(max(a - high, -1.0e6), 1.0e6)) if dark else \
            math.floor(min(max(-(level + high), -1.0e6), 1.0e6))
        for _ in range(2):  # the largest k whose contrast a + b·sq·k reaches high
            if a + b * (sq * (k + 1)) >= high:
                k += 1
        for _ in range(2):
            if not a + b * (sq * k) >= high:
                k -= 1
        hthr = float(k)
    sqf, thrf, hthrf = np.float32(sq), np.float32(thr), np.float32(hthr)
    one, zero = np.float32(1.0), np.float32(0.0)
    nr = 0
    for y in range(h):
        if sq * row_extremes[y] >= thr:
            continue  # not even the row's extreme has weight
        row = image[y0 + y, x0:x0 + w]
        # one pass over the row: the sums of the weights, how many pixels are weighted
        # (and at satellite height), their Σ x, and whether they form one run (edges: how
        # many runs start)
        if exact:
            # float32 names of their own (numba would unify a name's types to float64); x
            # counted in float32 (an int64 → float32 conversion does not vectorise)
            n32 = sx32 = sxx32 = q0_32 = q1_32 = q2_32 = hi32 = x32 = zero
            for x in range(w):
                g32 = np.float32(row[x])
                on32 = one if sqf * g32 < thrf else zero
                qm32 = g32 * on32
                n32 += on32
                sx32 += on32 * x32
                sxx32 += on32 * x32 * x32
                q0_32 += qm32
                q1_32 += qm32 * x32
                q2_32 += qm32 * x32 * x32
                hi32 += on32 if sqf * g32 <= hthrf else zero
                x32 += one
            n, sx, sxx = float(n32), float(sx32), float(sxx32)
            s0 = a * n + b * float(q0_32)
            s1 = a * sx + b * float(q1_32)
            s2 = a * sxx + b * float(q2_32)
            hi = float(hi32)
            edges = 2.0  # unless one run: n weighted x's with the least Σx² for their Σx are
            if n > 0.0:  # consecutive, from the first
                f = (2.0 * sx / n - n + 1.0) * 0.5
                if f == math.floor(f):
                    la, fb = f + n - 1.0, f - 1.0
                    if sxx == (la * (la + 1.0) * (2.0 * la + 1.0)
                               - fb * (fb + 1.0) * (2.0 * fb + 1.0)) / 6.0:
                        edges = 1.0
            else:
                edges = 0.0
        else:
            s0 = s1 = s2 = n = sx = hi = edges = 0.0
            prev = 0.0
            for x in range(w):
                c = a + b * row[x]
                on = 1.0 if c > 0.0 else 0.0
                wt = c * on
                fx = float(x)
                s0 += wt
                s1 += wt * fx
                s2 += wt * fx * fx
                n += on
                sx += on * fx
                hi += on if c >= high else 0.0
                edges += on * (1.0 - prev)
                prev = on
        if edges == 1.0:  # one run (the usual row of a droplet): its ends from n and Σ x
            first = (2.0 * sx / n - n + 1.0) * 0.5
            _put(runs, nr, y, first, first + n - 1.0, s0, s1, s2, hi)
            nr += 1
            continue
        # gaps: the row's runs one by one
        start = -1
        s0 = s1 = s2 = hi = 0.0
        for x in range(w + 1):
            c = a + b * row[x] if x < w else 0.0
            if c > 0.0:
                if start < 0:
                    start = x
                    s0 = s1 = s2 = hi = 0.0
                fx = float(x)
                s0 += c
                s1 += c * fx
                s2 += c * fx * fx
                hi += 1.0 if c >= high else 0.0
            elif start >= 0:
                _put(runs, nr, y, start, x - 1, s0, s1, s2, hi)
                nr += 1
                start = -1
    return nr


@_jit
def threshold_runs(image, level, row_extremes, runs):
    """The runs of ``image``'s pixels above ``level`` (the runs :func:`weight_runs` finds for
    the bright polarity at that level, ends only: their weight sums left 0), row after row,
    into ``runs``; returns their number. A row whose extreme (``row_extremes``, the rows'
    maxima) is not above ``level`` is not read again. The many-droplet search's blob plan
    needs only the blobs' boxes and pixel counts, and a decimated view's rows hold several
    runs each (a row of droplets), which the weighted pass measures one pixel at a time."""
    h, w = image.shape
    nr = 0
    for y in range(h):
        if not row_extremes[y] > level:
            continue
        row = image[y]
        x = 0
        while x < w:
            while x < w and not row[x] > level:
                x += 1
            if x == w:
                break
            start = x
            while x < w and row[x] > level:
                x += 1
            _put(runs, nr, y, start, x - 1, 0.0, 0.0, 0.0, 0.0)
            nr += 1
    return nr


@_jit
def _put(runs, i, y, xa, xb, s0, s1, s2, hi):
    r = runs[i]
    r[R_Y], r[R_XA], r[R_XB], r[R_S0], r[R_S1], r[R_S2], r[R_HI] = y, xa, xb, s0, s1, s2, hi


@_jit
def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


@_jit
def label_blobs(runs, nr, parent, blobs):
    """The 8-connected blobs of the runs (a run joins those of the row above that it touches,
    diagonally too), each with its statistics in a row of ``blobs``; returns their number (at
    most MAX_BLOBS: further ones, specks of noise, are left out)."""
    prev_a = prev_b = 0  # the runs of the row above: [prev_a, prev_b)
    cur_a = 0
    y_cur = -1.0
    for i in range(nr):
        parent[i] = i
        y = runs[i, R_Y]
        if y != y_cur:
            prev_a, prev_b = (cur_a, i) if y == y_cur + 1.0 else (i, i)
            cur_a, y_cur = i, y
        xa, xb = runs[i, R_XA], runs[i, R_XB]
        for j in range(prev_a, prev_b):
            if runs[j, R_XA] <= xb + 1.0 and runs[j, R_XB] >= xa - 1.0:
                ri, rj = _root(parent, i), _root(parent, j)
                if ri != rj:
                    parent[max(ri, rj)] = min(ri, rj)
    nb = 0
    for i in range(nr):  # a root comes before its runs: it is the lowest index of its blob
        r = _root(parent, i)
        if r == i:
            if nb == MAX_BLOBS:
                runs[i, R_BLOB] = -1.0  # left out, with its runs
                continue
            blobs[nb, :] = 0.0
            blobs[nb, B_X0], blobs[nb, B_Y0] = runs[i, R_XA], runs[i, R_Y]
            blobs[nb, B_X1], blobs[nb, B_Y1] = runs[i, R_XB], runs[i, R_Y]
            runs[i, R_BLOB] = nb
            nb += 1
        else:
            runs[i, R_BLOB] = runs[r, R_BLOB]
        k = int(runs[i, R_BLOB])
        if k < 0:
            continue
        fa, fb, fy = runs[i, R_XA], runs[i, R_XB], runs[i, R_Y]
        s0, s1 = runs[i, R_S0], runs[i, R_S1]
        fn = fb - fa + 1.0
        sx = 0.5 * (fa + fb) * fn  # Σ x over the run, and Σ x² below: closed forms
        sxx = (fb * (fb + 1.0) * (2.0 * fb + 1.0) - (fa - 1.0) * fa * (2.0 * fa - 1.0)) / 6.0
        b = blobs[k]
        b[B_N] += fn
        b[B_PX] += sx
        b[B_PXX] += sxx
        b[B_PY] += fy * fn
        b[B_PYY] += fy * fy * fn
        b[B_PXY] += fy * sx
        b[B_M00] += s0
        b[B_M10] += s1
        b[B_M20] += runs[i, R_S2]
        b[B_M01] += fy * s0
        b[B_M02] += fy * fy * s0
        b[B_M11] += fy * s1
        b[B_HI] += runs[i, R_HI]
        b[B_X0], b[B_X1] = min(b[B_X0], fa), max(b[B_X1], fb)
        b[B_Y1] = max(b[B_Y1], fy)
    return nb


@_jit
def blob_peak(image, x0, y0, dark, level, runs, nr, k):
    """The highest weight in blob ``k`` (weights as in :func:`weight_runs`)."""
    top = 0.0
    for i in range(nr):
        if runs[i, R_BLOB] != k:
            continue
        row = image[y0 + int(runs[i, R_Y])]
        for x in range(int(runs[i, R_XA]), int(runs[i, R_XB]) + 1):
            c = level - row[x0 + x] if dark else row[x0 + x] - level
            top = c if c > top else top
    return top


@_jit
def check_scratch(h, w, runs, parent, blobs):
    """Raise unless ``runs`` and ``parent`` hold the runs of an ``h`` × ``w`` image (h·(w//2 + 1),
    at most (w + 1)//2 a row) and ``blobs`` MAX_BLOBS rows: the compiled loops write into them
    unchecked, so a short scratch array would be memory corrupted."""
    need = h * (w // 2 + 1)
    if runs.shape[0] < need or runs.shape[1] < R_SIZE or parent.shape[0] < need \
            or blobs.shape[0] < MAX_BLOBS or blobs.shape[1] < B_SIZE:
        raise ValueError("fast detector: scratch too small for the window (runs and parent "
                         "need h·(w//2 + 1) rows, blobs MAX_BLOBS)")

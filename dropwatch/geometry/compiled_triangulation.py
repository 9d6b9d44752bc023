"""Compiled (numba) triangulation of one droplet: the live loop's hot path.

:func:`triangulate_one` is :class:`dropwatch.geometry.calibration.CalibratedPair`'s arithmetic for
one
droplet — each view's centroid undistorted by its radial lens
(:func:`dropwatch.geometry.refinement.
undistort_px`'s Newton iteration), then the weighted Eq. 10 in closed form
(:func:`dropwatch.geometry.stereo._solve`) — on scalars, in about a microsecond where Python floats
take ~10. A pure function of its arguments; :func:`pack` lays a calibrated pair out for it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# the packed array: T (4×4), R (4×4), P and Q (6×4), then per view (k1, k2, centre u, centre v,
# scale) of its lens (zeros: none)
_T, _R, _PQ, _LENS_REAL, _LENS_MIRROR, SIZE = 0, 16, 32, 56, 61, 66
NEWTON_ITERATIONS, NEWTON_TOL = 20, 1e-13  # as refine.undistort_px
# Below this, det(AᵀA) over the product of its diagonal (1 for orthogonal rays, unchanged by
# the axes' units) means the rays are parallel to rounding: no position. The simulated rig's
# calibration points give 0.9997 or more; two rays of one camera (Q = P) give 1e-16.
DEGENERATE_RATIO = 1e-12


def pack(thirds, rows, P, Q, lens_real=None, lens_mirror=None) -> np.ndarray:
    """The array :func:`triangulate_one` reads: the 4×4 ``thirds`` and ``rows`` of a
    :class:`dropwatch.geometry.stereo.StereoPair`, P and Q, and per view its lens as (k1, k2,
    centre u, centre v, scale) or None."""
    k = np.zeros(SIZE)
    k[_T:_R] = np.asarray(thirds, float).ravel()
    k[_R:_PQ] = np.asarray(rows, float).ravel()
    k[_PQ:_LENS_REAL] = np.concatenate([np.asarray(P, float), np.asarray(Q, float)]).ravel()
    for at, lens in ((_LENS_REAL, lens_real), (_LENS_MIRROR, lens_mirror)):
        if lens is not None:
            k[at:at + 5] = lens
    return k


@njit(cache=True, nogil=True)
def undistort_ratio(rd, k1, k2, iterations=NEWTON_ITERATIONS, tol=NEWTON_TOL):
    """Ideal over observed radius for one point at observed radius ``rd`` (in units of the
    lens's scale): Newton's method on ρ(1 + k1ρ² + k2ρ⁴) = ρ_d, started from ρ_d, until the
    step's residual is at most ``tol``. 1 at the centre, NaN for a NaN radius."""
    if not rd > 0.0:
        return 1.0 if rd == 0.0 else math.nan
    r = rd
    for _ in range(iterations):
        r2 = r * r
        f = r * (1.0 + k1 * r2 + k2 * r2 * r2) - rd
        r -= f / (1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2)
        if abs(f) <= tol:
            break
    return r / rd


@njit(cache=True, nogil=True)
def _ideal(k, at, u, v):
    """The undistorted pixel of (u, v) through the lens at ``k[at:at + 5]``."""
    k1, k2 = k[at], k[at + 1]
    if k1 == 0.0 and k2 == 0.0:
        return u, v
    cu, cv, scale = k[at + 2], k[at + 3], k[at + 4]
    du, dv = u - cu, v - cv
    ratio = undistort_ratio(math.sqrt(du * du + dv * dv) / scale, k1, k2)
    return cu + du * ratio, cv + dv * ratio


@njit(cache=True, nogil=True)
def triangulate_one(k, u_real_px, v_real_px, u_mirror_px, v_mirror_px):
    """(x, y, z) µm of one droplet and the RMS reprojection residual per view (px,
    undistorted), from its centroids in the two views and the packed pair ``k``. NaN in, NaN
    out; NaN too for rays that do not determine a point (see :data:`DEGENERATE_RATIO`)."""
    ua, va = _ideal(k, _LENS_REAL, u_real_px, v_real_px)
    ub, vb = _ideal(k, _LENS_MIRROR, u_mirror_px, v_mirror_px)
    return triangulate_ideal(k, ua, va, ub, vb)


@njit(cache=True, nogil=True)
def triangulate_ideal(k, ua, va, ub, vb):
    """:func:`triangulate_one` from the centroids with their lenses already undone
    (:func:`_ideal`): a caller pairing N droplets with M undoes each lens once, not N·M
    times."""
    w = (ua, va, ub, vb)
    # row j of the 4×3 system: A_j = w_j·T_j[:3] − R_j[:3], b_j = R_j[3] − w_j·T_j[3]
    m00 = m01 = m02 = m11 = m12 = m22 = r0 = r1 = r2 = 0.0
    for j in range(4):
        wj = w[j]
        t, r = _T + 4 * j, _R + 4 * j
        a0 = wj * k[t] - k[r]
        a1 = wj * k[t + 1] - k[r + 1]
        a2 = wj * k[t + 2] - k[r + 2]
        bj = k[r + 3] - wj * k[t + 3]
        m00 += a0 * a0
        m01 += a0 * a1
        m02 += a0 * a2
        m11 += a1 * a1
        m12 += a1 * a2
        m22 += a2 * a2
        r0 += a0 * bj
        r1 += a1 * bj
        r2 += a2 * bj
    # the normal equations by the adjugate of the symmetric 3×3
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    if not det > DEGENERATE_RATIO * m00 * m11 * m22:  # degenerate rays, or a NaN input
        return math.nan, math.nan, math.nan, math.nan
    x = (c00 * r0 + c01 * r1 + c02 * r2) / det
    y = (c01 * r0 + c11 * r1 + c12 * r2) / det
    z = (c02 * r0 + c12 * r1 + c22 * r2) / det
    # the reprojection residual
    s = 0.0
    for view in range(2):
        p = _PQ + 12 * view
        h0 = k[p] * x + k[p + 1] * y + k[p + 2] * z + k[p + 3]
        h1 = k[p + 4] * x + k[p + 5] * y + k[p + 6] * z + k[p + 7]
        h2 = k[p + 8] * x + k[p + 9] * y + k[p + 10] * z + k[p + 11]
        du, dv = h0 / h2 - w[2 * view], h1 / h2 - w[2 * view + 1]
        s += du * du + dv * dv
    return x, y, z, math.sqrt(s / 2.0)


@njit(cache=True, nogil=True)
def triangulate_many(k, uv_real_px, uv_mirror_px, out):
    """:func:`triangulate_one` for N droplets (N×2 centroid arrays, float64) into ``out``
    (N×4: x, y, z µm and the residual px), in one compiled loop."""
    for i in range(uv_real_px.shape[0]):
        x, y, z, r = triangulate_one(k, uv_real_px[i, 0], uv_real_px[i, 1], uv_mirror_px[i, 0],
                                     uv_mirror_px[i, 1])
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = x, y, z, r


def triangulate_batch(k, uv_real_px, uv_mirror_px) -> tuple[np.ndarray, np.ndarray]:
    """Broadcastable …×2 centroid arrays through the packed pair ``k``: (…×3 µm, … residual px);
    one droplet (two 2-vectors) through :func:`triangulate_one`, more through
    :func:`triangulate_many`."""
    ua, ub = np.broadcast_arrays(np.asarray(uv_real_px, dtype=float),
                                 np.asarray(uv_mirror_px, dtype=float))
    if ua.shape == (2,):
        x, y, z, residual = triangulate_one(k, float(ua[0]), float(ua[1]), float(ub[0]),
                                            float(ub[1]))
        return np.array((x, y, z)), np.float64(residual)
    shape = ua.shape[:-1]
    out = np.empty((int(np.prod(shape)), 4))
    triangulate_many(k, np.ascontiguousarray(ua.reshape(-1, 2)),
                     np.ascontiguousarray(ub.reshape(-1, 2)), out)
    return out[:, :3].reshape(*shape, 3), out[:, 3].reshape(shape)

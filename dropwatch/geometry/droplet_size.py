"""Droplet size from the calibration: each view's local scale at the droplet, and the volume of
the solid the two views' silhouettes span.

Pure numpy, no I/O, no state. Lengths are stage micrometres (µm), image lengths pixels (px),
volumes picolitres (1 pl = 1000 µm³).

The scale is local because each view images the droplet at its own depth (the mirror view's path
is longer) and through its own lens terms: a fixed µm/px would be wrong by the depth ratio. It is
the first-order (Jacobian) magnification of the view's projection at the triangulated point.

The volume assumes each horizontal cross-section of the droplet is an ellipse whose axes are the
two views' widths at that height (the views look along directions ~90° apart and share the
vertical axis): exact for an ellipsoid aligned with the views, and the usual two-view
drop-watcher model for an oscillating or tailed droplet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:
    from dropwatch.geometry.calibration import Calibration, Lens

UM3_PER_PL = 1000.0
# A point whose depth is this fraction of the reference point's (or less) is refused as at or
# behind the camera centre: 1e-6 of a 50 mm working distance is 50 nm from the principal plane.
MIN_DEPTH_RATIO = 1e-6
# Centres further than this from the origin (relative to the null vector's scale) are at
# infinity: the view is affine and has no "behind".
_FINITE_CENTRE = 1e-12


@dataclass(frozen=True)
class LocalScale:
    """A view's scale at one point: µm per px along the image's u and v axes for displacements
    perpendicular to the viewing ray (``diameter_um = diameter_px × scale``), and the distance
    from the view's camera centre to the point (µm; inf for an affine view)."""

    u_um_per_px: float
    v_um_per_px: float
    distance_um: float


@dataclass(frozen=True)
class VolumeEstimate:
    """A droplet's volume (pl), its standard error (pl), the equivalent sphere's diameter (µm),
    and the model: ``"two_views"`` (elliptic sections) or ``"revolution"`` (one view only)."""

    volume_pl: float
    volume_se_pl: float
    diameter_um: float
    method: Literal["two_views", "revolution"]


def _vector(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} must be {n} numbers, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} is not finite: {arr.tolist()}")
    return arr


def _projection(P) -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.shape != (3, 4):
        raise ValueError(f"a projection must be 3×4, got shape {P.shape}")
    if not np.isfinite(P).all():
        raise ValueError("the projection has a non-finite entry (NaN or inf)")
    return P


def camera_centre_h(P) -> np.ndarray:
    """The camera centre of ``P`` as a unit homogeneous 4-vector: the right null vector of P
    (Hartley & Zisserman §6.2.4), from the SVD. Its last entry is 0 for an affine camera."""
    _, s, vt = np.linalg.svd(_projection(P))
    if s[2] <= s[0] * 1e-12:
        raise ValueError("the projection has rank < 3; it has no single camera centre")
    return vt[-1]


def distortion_jacobian(uv_px, lens: "Lens") -> np.ndarray:
    """∂(observed)/∂(ideal) (2×2) of the radial model of :mod:`dropwatch.geometry.refinement`
    at one ideal pixel: with d = uv − c, ρ² = |d|²/scale², f = 1 + k1ρ² + k2ρ⁴, it is
    f·I + 2(k1 + 2k2ρ²)/scale² · d dᵀ."""
    k1, k2 = (float(v) for v in (tuple(lens.k) + (0.0, 0.0))[:2])
    d = np.asarray(uv_px, dtype=float) - np.asarray(lens.centre_px, dtype=float)
    r2 = float(d @ d) / float(lens.scale_px) ** 2
    f = 1.0 + k1 * r2 + k2 * r2**2
    df = 2.0 * (k1 + 2.0 * k2 * r2) / float(lens.scale_px) ** 2
    return f * np.eye(2) + df * np.outer(d, d)


def local_scale(P, X_um, lens: "Lens | None" = None, *, front_um) -> LocalScale:
    """The scale of the view ``P`` (3×4, µm → px) with its ``lens`` (None: none) at the point
    ``X_um``: µm per px along u and v of a small object at X.

    Model: the observed pixel is distort(P·X) (as :meth:`Calibration.project`); its Jacobian J
    (2×3, px/µm) at X is analytic: (P[:2,:3] − uv·P[2,:3])/w for the pinhole, w = P[2]·(X, 1),
    times the lens's 2×2 Jacobian at the ideal pixel. Restricted to the plane perpendicular to
    the viewing ray (from the camera centre, P's null vector, to X), the row ∇u of J is how
    many px u moves per µm, and a small sphere of diameter D at X has a silhouette D·|∇u| px
    wide along u, so the scale is 1/|∇u| (likewise v).

    ``front_um`` is any point known to be in front of the view (the calibration points' centre):
    a projection's overall sign is arbitrary and a mirror view is reflected, so "in front" is
    "on the reference's side of the camera". X at the camera centre, on its principal plane or
    behind it is refused with ValueError, as is non-finite input.
    """
    P = _projection(P)
    X = _vector("the droplet point X_um", X_um, 3)
    front = _vector("the reference point front_um", front_um, 3)
    w_x = float(P[2, :3] @ X + P[2, 3])
    w_front = float(P[2, :3] @ front + P[2, 3])
    if w_front == 0.0:
        raise ValueError(f"the reference point {front.tolist()} is on the view's principal "
                         "plane; give a point in front of the camera")
    if w_x / w_front <= MIN_DEPTH_RATIO:
        raise ValueError(f"the point {X.tolist()} µm is at or behind the view's camera centre "
                         f"(depth {w_x / w_front:.3g} × the reference point's); no scale there")
    centre = camera_centre_h(P)
    if abs(centre[3]) > _FINITE_CENTRE * np.linalg.norm(centre[:3]):
        ray = X - centre[:3] / centre[3]
        distance_um = float(np.linalg.norm(ray))
    else:
        ray, distance_um = centre[:3], math.inf  # affine: every ray is parallel to the null vector
    ray = ray / np.linalg.norm(ray)
    uv = P[:2, :3] @ X + P[:2, 3]
    uv = uv / w_x
    J = (P[:2, :3] - np.outer(uv, P[2, :3])) / w_x
    if lens is not None:
        J = distortion_jacobian(uv, lens) @ J
    # J·ray is 0 up to rounding (a point moving along its ray stays put); removing it keeps the
    # scale a property of the perpendicular plane alone.
    J = J - np.outer(J @ ray, ray)
    grad_u, grad_v = np.linalg.norm(J, axis=1)
    if not (grad_u > 0.0 and grad_v > 0.0):
        raise ValueError(f"the view's projection is degenerate at {X.tolist()} µm (an image "
                         "axis does not move with the point)")
    return LocalScale(float(1.0 / grad_u), float(1.0 / grad_v), distance_um)


def calibration_scales(cal: "Calibration", X_um) -> dict[str, LocalScale]:
    """:func:`local_scale` of each view of ``cal`` (P real, Q mirror, with their lenses) at the
    triangulated point ``X_um``, the calibration points' centroid as the point in front."""
    front = np.mean(np.asarray(cal.world_um, dtype=float), axis=0)
    return {view: local_scale(M, X_um, cal.lens.get(view), front_um=front)
            for view, M in (("real", cal.P), ("mirror", cal.Q))}


def _profile(view: str, heights_um, widths_um) -> tuple[np.ndarray, np.ndarray]:
    h = np.asarray(heights_um, dtype=float)
    w = np.asarray(widths_um, dtype=float)
    if h.ndim != 1 or w.shape != h.shape:
        raise ValueError(f"{view} view: heights_um and widths_um must be 1-D of one length, got "
                         f"shapes {h.shape} and {w.shape}")
    if h.size < 2:
        raise ValueError(f"{view} view: {h.size} height(s); a volume needs at least 2")
    for name, arr in (("heights_um", h), ("widths_um", w)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{view} view: {name}[{bad[0]}] = {arr[bad[0]]} is not finite")
    if (w < 0).any():
        i = int(np.flatnonzero(w < 0)[0])
        raise ValueError(f"{view} view: widths_um[{i}] = {w[i]} is negative; widths are ≥ 0 µm")
    if (np.diff(h) <= 0).any():
        i = int(np.flatnonzero(np.diff(h) <= 0)[0])
        raise ValueError(f"{view} view: heights_um must increase; heights_um[{i + 1}] = "
                         f"{h[i + 1]} follows {h[i]}")
    return h, w


def _sigmas(width_sigma_um) -> tuple[float, float]:
    pair = np.broadcast_to(np.asarray(width_sigma_um, dtype=float), (2,))
    if not (np.isfinite(pair).all() and (pair >= 0).all()):
        raise ValueError(f"width_sigma_um = {np.asarray(width_sigma_um).tolist()} must be finite "
                         "and ≥ 0 µm (one value, or one per view: real, mirror)")
    return float(pair[0]), float(pair[1])


def slab_thickness_um(heights_um: np.ndarray) -> np.ndarray:
    """The thickness each height stands for: its slab reaches halfway to each neighbour, and the
    end slabs as far out as in (a row of pixels); uniform spacing dh gives dh for every one."""
    h = np.asarray(heights_um, dtype=float)
    mid = (h[1:] + h[:-1]) / 2.0
    edges = np.concatenate([[2.0 * h[0] - mid[0]], mid, [2.0 * h[-1] - mid[-1]]])
    return np.diff(edges)


def _estimate(volume_um3: float, variance_um6: float, method) -> VolumeEstimate:
    return VolumeEstimate(volume_pl=volume_um3 / UM3_PER_PL,
                          volume_se_pl=math.sqrt(variance_um6) / UM3_PER_PL,
                          diameter_um=(6.0 * volume_um3 / math.pi) ** (1.0 / 3.0), method=method)


def droplet_volume(heights_real_um, widths_real_um, heights_mirror_um=None,
                   widths_mirror_um=None, *, width_sigma_um) -> VolumeEstimate:
    """The volume of the solid spanned by the two views' silhouette widths (µm, already scaled
    and blur-corrected) at heights (µm, increasing) along the droplet's vertical axis.

    Two views: the cross-section at height h is the ellipse of axes w_real(h), w_mirror(h), so
    V = Σ π/4 · w_real(h_i) · w_mirror(h_i) · dh_i over the real view's heights, each standing
    for the slab of :func:`slab_thickness_um`; the mirror widths are resampled onto the real
    heights by linear interpolation of w_mirror² (exact where both views share heights), 0
    outside the mirror's sampled range. Without the mirror
    (a single-view dataset) the solid of revolution, w_real² in place of w_real·w_mirror,
    flagged ``method="revolution"``.

    ``volume_se_pl`` propagates ``width_sigma_um``, the one-σ error of every width value (one
    number, or (real, mirror)); for independent edges of σ_edge, that is √2·σ_edge. The model:
    every width independent, so the variance is Σ (∂V/∂w_j · σ)² over the measured widths
    (through the interpolation for the mirror's). Errors common to all widths (the scale,
    a misjudged blur) are not in it. Bad input raises ValueError naming the view and index.
    """
    h_r, w_r = _profile("real", heights_real_um, widths_real_um)
    sigma_r, sigma_m = _sigmas(width_sigma_um)
    c = math.pi / 4.0 * slab_thickness_um(h_r)
    if heights_mirror_um is None and widths_mirror_um is None:
        grad_r = 2.0 * c * w_r
        return _estimate(float(np.sum(c * w_r**2)), sigma_r**2 * float(grad_r @ grad_r),
                         "revolution")
    if heights_mirror_um is None or widths_mirror_um is None:
        raise ValueError("mirror view: give both heights_um and widths_um, or neither (one "
                         "view: the solid of revolution)")
    h_m, w_m = _profile("mirror", heights_mirror_um, widths_mirror_um)
    j = np.clip(np.searchsorted(h_m, h_r, side="right") - 1, 0, h_m.size - 2)
    t = (h_r - h_m[j]) / (h_m[j + 1] - h_m[j])
    inside = ((h_r >= h_m[0]) & (h_r <= h_m[-1])).astype(float)
    # Interpolate w², not w: at a rounded tip w goes as √(distance to the tip) but w² is smooth
    # (quadratic for an ellipsoid), so the volume stays second-order accurate, ~1/N² in the rows
    # (interpolating w leaves an error ~log N/N²).
    lo, hi = inside * (1.0 - t), inside * t
    w_m_at = np.sqrt(lo * w_m[j] ** 2 + hi * w_m[j + 1] ** 2)
    grad_r = c * w_m_at
    # ∂V/∂(each measured mirror width) through the interpolation: ∂w_at/∂w_k = weight·w_k/w_at
    share = np.divide(c * w_r, w_m_at, out=np.zeros_like(w_m_at), where=w_m_at > 0)
    grad_m = np.zeros(h_m.size)
    np.add.at(grad_m, j, share * lo * w_m[j])
    np.add.at(grad_m, j + 1, share * hi * w_m[j + 1])
    variance = sigma_r**2 * float(grad_r @ grad_r) + sigma_m**2 * float(grad_m @ grad_m)
    return _estimate(float(np.sum(c * w_r * w_m_at)), variance, "two_views")

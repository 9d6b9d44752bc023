"""Non-linear refinement of a DLT projection matrix, optionally with radial distortion.

Pure numpy/scipy, no I/O, no state. :func:`refine_projection` minimises the geometric
(reprojection) error in pixels (Hartley & Zisserman §7.2) with
:func:`scipy.optimize.least_squares`, starting from the DLT estimate.

Distortion model (applied to *projected* pixel coordinates, i.e. observed = distort(P X))::

    u_d = c + (u - c) · (1 + k1 ρ² + k2 ρ⁴),   ρ = |u - c| / scale_px

``c`` is the distortion centre, held fixed during refinement: by default the principal point of
the DLT matrix (from its RQ decomposition, :func:`principal_point_px`); pass ``centre_px`` (e.g.
the image centre) to override. ``scale_px`` (default :data:`DISTORTION_SCALE_PX`) only makes k
dimensionless: k1 is the fractional radial shift at 1000 px from the centre.

To triangulate with a refined pair, remove the distortion from the centroids first
(:func:`undistort_px`) and pass the undistorted pixels with the refined P and Q to
:func:`dropwatch.geometry.stereo.triangulate`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from dropwatch.geometry import stereo
from dropwatch.geometry.compiled_triangulation import undistort_ratio  # the scalar core, compiled

DISTORTION_SCALE_PX = 1000.0


@dataclass(frozen=True)
class RefineReport:
    """How a refinement went. RMS values are reprojection RMS in pixels over the points."""

    rms_before_px: float  # DLT P0, no distortion
    rms_after_px: float  # refined P with its distortion
    iterations: int  # Jacobian evaluations of the trust-region solver
    evaluations: int  # residual evaluations
    converged: bool
    message: str
    n_radial: int  # distortion coefficients estimated (0, 1 or 2)
    centre_px: tuple[float, float]
    scale_px: float


def principal_point_px(P: np.ndarray) -> tuple[float, float]:
    """Principal point (px) of ``P`` from the RQ decomposition of its left 3×3 block."""
    K, _ = scipy.linalg.rq(np.asarray(P, dtype=float)[:, :3])
    K = K @ np.diag(np.sign(np.diag(K)))  # positive diagonal
    K = K / K[2, 2]
    return float(K[0, 2]), float(K[1, 2])


def _k2(k) -> np.ndarray:
    k = np.zeros(2) if k is None else np.atleast_1d(np.asarray(k, dtype=float))
    if k.size > 2:
        raise ValueError(f"at most two radial coefficients, got {k.size}")
    return np.concatenate([k, np.zeros(2 - k.size)])


def distort_px(uv, k, centre, scale_px: float = DISTORTION_SCALE_PX) -> np.ndarray:
    """Apply the radial model to ideal pixel coordinates (…×2)."""
    k1, k2 = _k2(k)
    c = np.asarray(centre, dtype=float)
    d = np.asarray(uv, dtype=float) - c
    r2 = np.sum(d**2, axis=-1, keepdims=True) / scale_px**2
    return c + d * (1.0 + k1 * r2 + k2 * r2**2)


def undistort_px(uv, k, centre, scale_px: float = DISTORTION_SCALE_PX,
                 iterations: int = 20, tol: float = 1e-13) -> np.ndarray:
    """Invert :func:`distort_px`: ideal pixels (…×2) from observed (distorted) pixels.

    Newton's method on the radius ρ(1 + k1ρ² + k2ρ⁴) = ρ_d, started from ρ_d; it stops once
    every radius has converged to ``tol`` (in units of ``scale_px``: 1e-13 is 1e-10 px), which
    for a lens's small distortion takes three or four steps — this runs once per droplet."""
    k1, k2 = _k2(k)
    c = np.asarray(centre, dtype=float)
    d = np.asarray(uv, dtype=float) - c
    if k1 == 0.0 and k2 == 0.0:
        return c + d
    if d.shape == (2,):  # one droplet, the live loop's case: scalar maths is 10× quicker
        return c + d * undistort_ratio(math.hypot(d[0], d[1]) / scale_px, k1, k2,
                                       iterations, tol)
    du, dv = d[..., 0], d[..., 1]  # contiguous-enough vectors: no reductions over a 2-axis
    rd = np.hypot(du, dv) / scale_px
    r = rd.copy()
    for _ in range(iterations):
        r2 = r * r
        f = r * (1 + k1 * r2 + k2 * r2 * r2) - rd
        r -= f / (1 + 3 * k1 * r2 + 5 * k2 * r2 * r2)
        if not np.any(np.abs(f) > tol):  # NaN inputs do not hold the loop up
            break
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(rd > 0, r / rd, 1.0)
    return np.stack([c[0] + du * ratio, c[1] + dv * ratio], axis=-1)


def radial_terms(radial: bool | int) -> int:
    """How many radial coefficients ``radial`` asks for: False/0, True/1 or 2."""
    n = int(radial)
    if n not in (0, 1, 2):
        raise ValueError(f"radial must be False, True, 0, 1 or 2, got {radial!r}")
    return n


def refine_projection(P0, world_um, image_px, *, radial: bool | int = False,
                      centre_px=None, scale_px: float = DISTORTION_SCALE_PX,
                      ) -> tuple[np.ndarray, np.ndarray, RefineReport]:
    """Refine ``P0`` (e.g. from :func:`~dropwatch.geometry.stereo.dlt_projection`) by minimising
    the
    reprojection error in pixels of ``world_um`` (N×3) against ``image_px`` (N×2).

    P is parametrised in Hartley-normalised coordinates (Pn = T P U⁻¹) by its 11 degrees of
    freedom: the entry of largest magnitude of the starting Pn is held fixed (fixes the scale).
    ``radial``: False/0 none, True/1 estimates k1, 2 estimates k1 and k2; the distortion centre
    is the principal point of P0 unless ``centre_px`` is given (see the module docstring).

    Returns ``(P, k, report)``: P scaled as the DLT's (unit-norm third-row direction, positive
    depth), ``k`` = (k1, k2) (zeros where not estimated) and a :class:`RefineReport`.
    """
    stereo.check_calibration_points(world_um, image_px)
    world_um = np.asarray(world_um, dtype=float)
    image_px = np.asarray(image_px, dtype=float)
    P0 = np.asarray(P0, dtype=float)
    n_radial = radial_terms(radial)
    centre = principal_point_px(P0) if centre_px is None else tuple(float(v) for v in centre_px)

    T = stereo.hartley_normalisation(image_px)
    U = stereo.hartley_normalisation(world_um)
    T_inv = np.linalg.inv(T)
    Pn0 = (T @ P0 @ np.linalg.inv(U)).ravel()
    Pn0 = Pn0 / np.linalg.norm(Pn0)
    fixed = int(np.argmax(np.abs(Pn0)))
    free = np.delete(np.arange(12), fixed)
    Xh = stereo.to_homogeneous(world_um)

    def unpack(x):
        pn = np.empty(12)
        pn[fixed] = Pn0[fixed]
        pn[free] = x[:11]
        P = T_inv @ pn.reshape(3, 4) @ U
        return P, x[11:]

    def residuals(x):
        P, k = unpack(x)
        uv = distort_px(stereo.project(P, world_um), k, centre, scale_px)
        return (uv - image_px).ravel()

    x0 = np.concatenate([Pn0[free], np.zeros(n_radial)])
    rms_before = stereo.rms(stereo.reprojection_errors_px(P0, world_um, image_px))
    from scipy.optimize import least_squares  # here: 0.2 s to import, only calibration needs it

    result = least_squares(residuals, x0, method="trf", x_scale="jac",
                           xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200 * len(x0))
    P, k = unpack(result.x)
    P = P / np.linalg.norm(P[2, :3])
    if (Xh @ P[2]).mean() < 0:
        P = -P
    rms_after = stereo.rms(np.linalg.norm(result.fun.reshape(-1, 2), axis=1))
    report = RefineReport(
        rms_before_px=rms_before, rms_after_px=rms_after,
        iterations=int(result.njev or 0), evaluations=int(result.nfev),
        converged=bool(result.success), message=str(result.message), n_radial=n_radial,
        centre_px=centre, scale_px=float(scale_px))
    return P, _k2(k), report

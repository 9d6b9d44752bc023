"""Projective geometry of the catadioptric stereo pair: pure numpy, no I/O, no state.

``P`` projects stage micrometres into the direct view, ``Q`` into the mirror view (the paper's
Eq. 2). Errors are named by the space they live in: reprojection errors in image pixels (px),
3-D errors in stage micrometres (µm). Every function takes batches: leading axes broadcast.
"""

from __future__ import annotations

import numpy as np

from dropwatch.geometry import compiled_triangulation
from dropwatch.units import um_per_us_to_m_s

MIN_CALIBRATION_POINTS = 6
# Smallest-to-largest spread of the centred points; below this they lie on a plane or a line.
COPLANAR_RATIO = 1e-3


class GeometryError(ValueError):
    """The input cannot define a projection (too few, coplanar or non-finite points)."""


def hartley_normalisation(points: np.ndarray) -> np.ndarray:
    """The similarity that moves ``points`` (N×d) to their centroid and scales them to a mean
    distance of √d from it (Hartley & Zisserman, §4.4.4). Returns the (d+1)×(d+1) matrix."""
    points = np.asarray(points, dtype=float)
    d = points.shape[1]
    centroid = points.mean(axis=0)
    mean_dist = np.linalg.norm(points - centroid, axis=1).mean()
    if not np.isfinite(mean_dist) or mean_dist == 0:
        raise GeometryError("points are all the same; cannot normalise")
    s = np.sqrt(d) / mean_dist
    T = np.eye(d + 1)
    T[:d, :d] *= s
    T[:d, d] = -s * centroid
    return T


def to_homogeneous(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=float)
    return np.concatenate([points, np.ones(points.shape[:-1] + (1,))], axis=-1)


def check_calibration_points(world_um: np.ndarray, image_px: np.ndarray) -> None:
    """Raise :class:`GeometryError` saying what is wrong with a calibration point set."""
    world_um = np.asarray(world_um, dtype=float)
    image_px = np.asarray(image_px, dtype=float)
    if world_um.ndim != 2 or world_um.shape[1] != 3:
        raise GeometryError(f"world points must be N×3, got shape {world_um.shape}")
    if image_px.shape != (world_um.shape[0], 2):
        raise GeometryError(
            f"image points must be N×2 matching {world_um.shape[0]} world points, "
            f"got shape {image_px.shape}")
    n = world_um.shape[0]
    if n < MIN_CALIBRATION_POINTS:
        raise GeometryError(f"{n} calibration points; the DLT needs at least "
                            f"{MIN_CALIBRATION_POINTS}")
    bad = ~(np.isfinite(world_um).all(axis=1) & np.isfinite(image_px).all(axis=1))
    if bad.any():
        raise GeometryError(f"calibration points {np.flatnonzero(bad).tolist()} are not finite "
                            "(NaN or inf)")
    spread = np.linalg.svd(world_um - world_um.mean(axis=0), compute_uv=False)
    if spread[0] == 0 or spread[-1] / spread[0] < COPLANAR_RATIO:
        raise GeometryError("calibration points are coplanar (or collinear); the DLT needs "
                            "points spanning three dimensions")


def _normalised_dlt_system(world_um, image_px) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 2N×12 DLT matrix of Hartley-normalised points, with the image (T) and world (U)
    normalising transforms."""
    world_um = np.asarray(world_um, dtype=float)
    image_px = np.asarray(image_px, dtype=float)
    T = hartley_normalisation(image_px)
    U = hartley_normalisation(world_um)
    Xn = to_homogeneous(world_um) @ U.T
    xn = to_homogeneous(image_px) @ T.T
    H = np.zeros((2 * len(Xn), 12))
    H[0::2, 0:4] = Xn
    H[0::2, 8:12] = -xn[:, 0:1] * Xn
    H[1::2, 4:8] = Xn
    H[1::2, 8:12] = -xn[:, 1:2] * Xn
    return H, T, U


def dlt_projection(world_um: np.ndarray, image_px: np.ndarray) -> np.ndarray:
    """The 3×4 projection matrix best mapping ``world_um`` (N×3) to ``image_px`` (N×2).

    Hartley-normalised DLT (paper Eqs. 6–9): the right singular vector of the smallest singular
    value of the stacked 2N×12 system, denormalised, scaled so the third row's first three
    entries have unit norm and points in front of the camera have positive depth.
    """
    check_calibration_points(world_um, image_px)
    H, T, U = _normalised_dlt_system(world_um, image_px)
    _, _, vt = np.linalg.svd(H)
    Pn = vt[-1].reshape(3, 4)
    P = np.linalg.inv(T) @ Pn @ U
    P /= np.linalg.norm(P[2, :3])
    if (to_homogeneous(world_um) @ P[2]).mean() < 0:
        P = -P
    return P


def condition_number(world_um: np.ndarray, image_px: np.ndarray) -> float:
    """Condition number of the normalised DLT system (ratio of its largest singular value to its
    second smallest; the smallest is ~0 by construction)."""
    H, _, _ = _normalised_dlt_system(world_um, image_px)
    s = np.linalg.svd(H, compute_uv=False)
    return float(s[0] / s[-2])


def project(P: np.ndarray, world_um: np.ndarray) -> np.ndarray:
    """Image pixels (…×2) of world points (…×3) through the 3×4 matrix ``P``."""
    x = to_homogeneous(world_um) @ np.asarray(P, dtype=float).T
    return x[..., :2] / x[..., 2:3]


def reprojection_errors_px(P: np.ndarray, world_um: np.ndarray, image_px: np.ndarray) -> np.ndarray:
    """Per-point reprojection error in pixels (Euclidean distance in the image)."""
    return np.linalg.norm(project(P, world_um) - np.asarray(image_px, dtype=float), axis=-1)


def rms(values: np.ndarray) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(values**2)))


class StereoPair:
    """P and Q arranged once for triangulating many droplets (the loop keeps one per run)."""

    def __init__(self, P: np.ndarray, Q: np.ndarray,
                 view_sigma_px: tuple[float, float] = (1.0, 1.0)) -> None:
        """``view_sigma_px``: the centroid precision of the direct and the mirror view. Equal
        (the default) is the paper's Eq. 10; unequal weights each view's two rows by
        1/σ, so a blurred, noisier mirror view counts for less (weighted least squares)."""
        P = np.asarray(P, dtype=float)
        Q = np.asarray(Q, dtype=float)
        sigma_a, sigma_b = (float(s) for s in view_sigma_px)
        if not (sigma_a > 0 and sigma_b > 0):
            raise GeometryError(f"view_sigma_px must be positive, got {view_sigma_px}")
        # Row i of Eq. 10 in homogeneous form is w_i · thirds[i] − rows[i], with
        # w = (u_a, v_a, u_b, v_b): its first three entries are A_i, minus its fourth is b_i.
        # Weighting: each view's rows divided by its σ (the rows' depth scales are alike here).
        weight = np.array([1 / sigma_a, 1 / sigma_a, 1 / sigma_b, 1 / sigma_b])[:, None]
        self.rows = np.stack([P[0], P[1], Q[0], Q[1]]) * weight
        self.thirds = np.stack([P[2], P[2], Q[2], Q[2]]) * weight
        self._packed = compiled_triangulation.pack(self.thirds, self.rows, P, Q)  # for the compiled solver

    def triangulate(self, uv_real_px, uv_mirror_px) -> tuple[np.ndarray, np.ndarray]:
        """See :func:`triangulate`: Eq. 10 in closed form per droplet, compiled
        (:mod:`dropwatch.geometry.compiled_triangulation`)."""
        return compiled_triangulation.triangulate_batch(self._packed, uv_real_px, uv_mirror_px)

    def triangulate_one(self, u_real_px: float, v_real_px: float, u_mirror_px: float,
                        v_mirror_px: float) -> tuple[float, float, float, float]:
        """One droplet: x, y, z µm and the RMS reprojection residual per view, px."""
        return compiled_triangulation.triangulate_one(self._packed, u_real_px, v_real_px, u_mirror_px,
                                        v_mirror_px)


def triangulate(P: np.ndarray, Q: np.ndarray, uv_real_px: np.ndarray,
                uv_mirror_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stage position (…×3, µm) of droplets seen at ``uv_real_px`` and ``uv_mirror_px`` (…×2).

    The linear least-squares solution of the paper's 4×3 system (Eq. 10), solved for a whole
    batch at once. Returns the positions and their RMS reprojection residual over both views in
    pixels (a quality figure: large means the two views do not see the same point). NaN inputs
    give NaN outputs.
    """
    return StereoPair(P, Q).triangulate(uv_real_px, uv_mirror_px)


def velocity_m_s(first_um: np.ndarray, second_um: np.ndarray, first_delay_us: float,
                 second_delay_us: float) -> np.ndarray:
    """3-D velocity (…×3, m/s) from two positions at two strobe delays (paper Eq. 11)."""
    dt_us = float(second_delay_us) - float(first_delay_us)
    if dt_us == 0:
        raise GeometryError("the two strobe delays are equal; velocity needs two different delays")
    displacement_um = np.asarray(second_um, dtype=float) - np.asarray(first_um, dtype=float)
    return um_per_us_to_m_s(displacement_um / dt_us)


def resolution_um_per_px(P: np.ndarray, Q: np.ndarray, world_um: np.ndarray) -> np.ndarray:
    """Micrometres per pixel along X, Y and Z (…×3) at ``world_um``: the stage displacement along
    each axis that moves the stacked image coordinates of both views by one pixel RMS."""
    world_um = np.asarray(world_um, dtype=float)
    h = 1.0
    out = []
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        d = np.concatenate([project(P, world_um + step) - project(P, world_um - step),
                            project(Q, world_um + step) - project(Q, world_um - step)], axis=-1)
        px_per_um = np.linalg.norm(d, axis=-1) / (2 * h)
        out.append(1.0 / px_per_um)
    return np.stack(out, axis=-1)

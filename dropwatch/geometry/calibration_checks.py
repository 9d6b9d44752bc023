"""What a calibration's values must agree on before anything is triangulated with them: full-rank
projections that form a stereo pair, lenses the triangulation can undo over the calibrated
field, and the stored points reprojecting to the residuals stored beside them.

Pure functions of arrays; each problem raises :class:`dropwatch.geometry.stereo.GeometryError`
with one line saying what is wrong (the loader prefixes the file).

The tolerances:

* Rank. In Hartley-normalised coordinates (:func:`stereo.hartley_normalisation` of the stored
  points) a camera's 3×4 matrix has singular values of one size (the simulated rig's P: 5.27e4,
  5.27e4, 5.09e4), and the two views stacked, rows scaled to unit norm, four of one size
  (1.42, 1.41, 1.00, 1.00); a repeated, zero or proportional row leaves a smallest one at
  rounding level (~1e-16 of the largest). :data:`RANK_TOL` sits between the two.
* Residuals. The file is written by ``yaml.safe_dump``, which writes each float as its
  shortest round-tripping repr, so every stored number reads back as the very double that was
  fitted, and recomputing a figure from them repeats the fit's arithmetic: on the simulated
  rig's file the recomputed figures equal the stored ones exactly, and moving every stored
  number by up to 4 ulps moves them by at most 1e-13 px (reprojection RMS) and 3e-12 µm
  (3-D error). :data:`RESIDUAL_RTOL` / :data:`RESIDUAL_ATOL` leave six orders of magnitude
  for other machines' rounding (BLAS kernels, summation order) and still refuse any edit of
  P, Q, a lens or a point that moves a figure by a millionth of a pixel or micrometre.
"""

from __future__ import annotations

import math

import numpy as np

from dropwatch.geometry import stereo
from dropwatch.geometry.stereo import GeometryError

RANK_TOL = 1e-9  # smallest / largest singular value of a normalised matrix (see above)
RESIDUAL_RTOL = 1e-6  # relative, of a stored residual against its recomputation
RESIDUAL_ATOL = 1e-6  # px or µm, for residuals near zero (noise-free fits)


def _normalised(M: np.ndarray, world_um: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    return (stereo.hartley_normalisation(uv_px) @ M
            @ np.linalg.inv(stereo.hartley_normalisation(world_um)))


def _rank_ratio(name: str, M: np.ndarray) -> float:
    """Smallest over largest singular value of the normalised ``M``; GeometryError when a huge
    entry (1e308 is finite) overflowed the normalisation, where no SVD converges."""
    with np.errstate(over="ignore", invalid="ignore"):
        finite = bool(np.all(np.isfinite(M)))
    if finite:
        try:
            s = np.linalg.svd(M, compute_uv=False)
            return float(s[-1] / s[0]) if s[0] > 0 else 0.0
        except np.linalg.LinAlgError:
            pass
    raise GeometryError(f"{name} holds numbers too large to be a camera's projection (they "
                        "overflow once normalised); calibrate again")


def check_projection(name: str, M: np.ndarray, world_um: np.ndarray, uv_px: np.ndarray) -> None:
    """Raise unless the 3×4 ``M`` (finite, as read) has rank 3: a camera images a point, while a
    rank-deficient matrix (a row repeated, zero or a multiple of another) sends the whole space
    to a line or a point of the image."""
    with np.errstate(over="ignore", invalid="ignore"):
        normalised = _normalised(M, world_um, uv_px)
    ratio = _rank_ratio(name, normalised)
    if ratio < RANK_TOL:
        rank = int(np.linalg.matrix_rank(M)) if ratio > 0 else 0
        raise GeometryError(f"{name} has rank {rank}, not 3 (smallest/largest singular value "
                            f"{ratio:.1e}): it is not a camera's projection; calibrate again")


def check_pair(P: np.ndarray, Q: np.ndarray, world_um: np.ndarray, uv_real_px: np.ndarray,
               uv_mirror_px: np.ndarray) -> None:
    """Raise unless P and Q, stacked, have rank 4: two views from different centres, whose
    rays meet in one point. Q = P (or any Q whose rows P's span) leaves depth undetermined."""
    U_inv = np.linalg.inv(stereo.hartley_normalisation(world_um))
    with np.errstate(over="ignore", invalid="ignore"):
        stacked = np.vstack([stereo.hartley_normalisation(uv_real_px) @ P,
                             stereo.hartley_normalisation(uv_mirror_px) @ Q]) @ U_inv
        stacked /= np.linalg.norm(stacked, axis=1, keepdims=True)
    ratio = _rank_ratio("P and Q", stacked)
    if ratio < RANK_TOL:
        raise GeometryError(f"P and Q do not form a stereo pair (stacked, smallest/largest "
                            f"singular value {ratio:.1e}): they view the stage from one centre, "
                            "so no depth can be triangulated; calibrate again")


def check_lens_range(where: str, k, centre_px, scale_px: float, uv_px: np.ndarray) -> None:
    """Raise unless the radial map ρ ↦ ρ(1 + k1ρ² + k2ρ⁴) keeps increasing out to the farthest
    of ``uv_px`` (…×2: the stored points as observed and as projected) from the centre.

    The fit does not bound k (:func:`dropwatch.geometry.refinement.refine_projection` and
    :func:`dropwatch.geometry.mirror_model.fit_mirror_model` solve without bounds); what the
    model allows is a map triangulation can undo: where its slope 1 + 3k1ρ² + 5k2ρ⁴ reaches
    zero the image folds over, two radii give one pixel, and the Newton step of
    :func:`dropwatch.geometry.refinement.undistort_px` divides by that slope."""
    k1, k2 = float(k[0]), float(k[1])
    d = np.asarray(uv_px, dtype=float).reshape(-1, 2) - np.asarray(centre_px, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        t_max = float(np.max(np.sum(d**2, axis=1))) / scale_px**2  # ρ² of the farthest point
    if not math.isfinite(t_max):  # a centre or scale of 1e308: finite, yet no lens
        raise GeometryError(f"{where}: centre_px {tuple(map(float, centre_px))} and scale_px "
                            f"{scale_px:g} are too far from the image to be a lens; calibrate "
                            "again")
    t_fold = fold_radius_squared(k1, k2)
    if t_fold <= t_max:
        raise GeometryError(
            f"{where}: k ({k1:g}, {k2:g}) folds the image inside the calibrated field (the "
            f"radial map stops increasing {np.sqrt(t_fold) * scale_px:.0f} px from the centre, "
            f"the points reach {np.sqrt(t_max) * scale_px:.0f} px), so triangulation cannot "
            "undo it; calibrate again")


def fold_radius_squared(k1: float, k2: float) -> float:
    """The least t = ρ² > 0 where the radial map's slope 1 + 3k1·t + 5k2·t² reaches zero
    (inf: it never does)."""
    if k2 == 0:
        return -1 / (3 * k1) if k1 < 0 else math.inf
    disc = 9 * k1 * k1 - 20 * k2
    if disc < 0:
        return math.inf
    roots = ((-3 * k1 - math.sqrt(disc)) / (10 * k2), (-3 * k1 + math.sqrt(disc)) / (10 * k2))
    return min((t for t in roots if t > 0), default=math.inf)


def _close(recomputed: float, stored: float) -> bool:
    return abs(recomputed - stored) <= RESIDUAL_ATOL + RESIDUAL_RTOL * abs(stored)


def check_residuals(rms_px: dict[str, float], stored_rms_px: dict[str, float],
                    error_3d_um: np.ndarray, stored_error_3d_um: np.ndarray,
                    stored_mean_max_um: tuple[float, float]) -> None:
    """Raise unless the reprojection RMS per view and the 3-D error per point, recomputed from
    the stored points through the stored model, are the stored ones (see the module's
    tolerances), and the stored mean and max are those of the stored per-point errors."""
    for view, value in rms_px.items():
        if not _close(value, stored_rms_px[view]):
            raise GeometryError(
                f"the stored points reproject with RMS {value:.6g} px in the {view} view, but "
                f"the file says {stored_rms_px[view]:.6g} px: P, Q, the lens or the points were "
                "changed after the fit; calibrate again")
    error_3d_um = np.asarray(error_3d_um, dtype=float)
    bad = [i for i, (a, b) in enumerate(zip(error_3d_um, stored_error_3d_um)) if not _close(a, b)]
    if bad:
        i = bad[0]
        raise GeometryError(
            f"point {i} triangulates {error_3d_um[i]:.6g} µm from its stage position, but the "
            f"file says {stored_error_3d_um[i]:.6g} µm ({len(bad)} of {len(error_3d_um)} points "
            "disagree): the model or the points were changed after the fit; calibrate again")
    for name, value, stored in zip(("mean", "max"), (np.mean(stored_error_3d_um),
                                                     np.max(stored_error_3d_um)),
                                   stored_mean_max_um):
        if not _close(float(value), stored):
            raise GeometryError(
                f"residuals.error_3d_um.{name} is {stored:.6g} µm, but the points' errors give "
                f"{float(value):.6g} µm; calibrate again")

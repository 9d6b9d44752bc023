"""Mirror-constrained calibration of the catadioptric pair: pure numpy/scipy, no I/O, no state.

The mirror view is the *same camera* imaging the mirror reflection of each point, so the mirror
view's projection is not a free 3×4 matrix but

    Q = P · M,   M = [[I − 2 n nᵀ, 2 d n], [0ᵀ, 1]]

with M the reflection about the mirror plane {X : n·X = d} (n a unit normal, d in µm). Fitting
P (11 dof), the plane (3 dof) and, optionally, radial distortion coefficients k shared by both
views (one lens, one distortion centre) takes 14 (+k) parameters instead of the 22 of two
independent DLT matrices (:func:`dropwatch.geometry.stereo.dlt_projection`), so fewer calibration
points give the same 3-D accuracy.

:func:`fit_mirror_model` minimises the reprojection error in pixels of both views (Hartley &
Zisserman §7.2, the geometric error) with :func:`scipy.optimize.least_squares`, starting from the
DLT pair; distortion follows :mod:`dropwatch.geometry.refinement` (observed = distort(P X), fixed
centre).
To triangulate, undistort both views' centroids with the shared k and call
:func:`dropwatch.geometry.stereo.triangulate` with the fitted P and Q:
:meth:`MirrorFit.triangulate`
does exactly that.

Sign convention of the plane: the normal points out of the reflecting face, i.e. the real
camera centre C lies on the positive side (n·C > d).

Errors are named by their space: reprojection errors in image pixels (px), 3-D errors in stage
micrometres (µm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from dropwatch.geometry import refinement, stereo
from dropwatch.geometry.refinement import DISTORTION_SCALE_PX

# Each point gives 4 equations (u, v in two views) for 14 (+k) unknowns, so 4 points already
# over-determine the plane + P model (16 ≥ 14; 15 with k1; 16 = 16 with k2, which is exactly
# determined and leaves no residual, so k2 needs 5). The start, however, is a DLT pair, which
# needs geometry.MIN_CALIBRATION_POINTS (6) non-coplanar points unless P0 and Q0 are supplied.
MIN_MIRROR_POINTS = 4
# Smallest-to-largest singular value of the column-normalised Jacobian at the solution below
# which a parameter combination is not determined by the points. With a central-difference
# Jacobian, coplanar targets (a true null direction) measured ≤ 2e-10 and sound sets ≥ 6e-3
# (6–27 cube targets, radial 0–2, with and without distortion): 1e-7 splits them with margin.
JACOBIAN_RANK_TOL = 1e-7


def reflection_matrix(normal, distance_um: float) -> np.ndarray:
    """The 4×4 homogeneous reflection about the plane {X : n·X = d}: X ↦ X − 2(n·X − d) n.

    ``normal`` need not be unit length on input; it is normalised (and ``distance_um`` with it,
    so the plane is the one given)."""
    n = np.asarray(normal, dtype=float).reshape(3)
    norm = np.linalg.norm(n)
    if not np.isfinite(norm) or norm == 0:
        raise stereo.GeometryError(f"mirror normal {n.tolist()} is zero or not finite")
    n = n / norm
    d = float(distance_um) / norm
    M = np.eye(4)
    M[:3, :3] -= 2.0 * np.outer(n, n)
    M[:3, 3] = 2.0 * d * n
    return M


def camera_centre_um(P: np.ndarray) -> np.ndarray:
    """Camera centre C (µm) of a finite 3×4 projection: the right null vector of P,
    dehomogenised (Hartley & Zisserman §6.2.4)."""
    P = np.asarray(P, dtype=float)
    _, _, vt = np.linalg.svd(P)
    c = vt[-1]
    if abs(c[3]) < 1e-12 * np.linalg.norm(c[:3]):
        raise stereo.GeometryError("the projection has its centre at infinity (an affine "
                                     "camera); cannot place a mirror between two such centres")
    return c[:3] / c[3]


def _oriented_plane(normal, distance_um: float, camera_um) -> tuple[np.ndarray, float]:
    """Unit normal and distance, signed so the camera centre is on the positive side."""
    n = np.asarray(normal, dtype=float)
    norm = np.linalg.norm(n)
    n, d = n / norm, float(distance_um) / norm
    if n @ np.asarray(camera_um, dtype=float) - d < 0:
        n, d = -n, -d
    return n, d


def mirror_plane_from_pair(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, float]:
    """An initial mirror plane ``(normal, distance_um)`` from two independent matrices (e.g.
    the DLT pair): the perpendicular bisector of the real camera centre C = null(P) and the
    virtual one C' = null(Q), since C' is the reflection of C in the mirror.

    Signed so n·C > d (the normal points out of the reflecting face, toward the camera).
    Only a starting point: the DLT's centres are its least determined part (their depth along
    the optical axis), so the plane is refined by :func:`fit_mirror_model`.
    """
    C = camera_centre_um(P)
    C_virtual = camera_centre_um(Q)
    baseline = C_virtual - C
    length = np.linalg.norm(baseline)
    if not np.isfinite(length) or length == 0:
        raise stereo.GeometryError("the two camera centres coincide; P and Q do not look like "
                                     "a camera and its mirror image")
    n = baseline / length
    return _oriented_plane(n, float(n @ (C + C_virtual) / 2.0), C)


def mirror_plane_from_blocks(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, float]:
    """An initial mirror plane ``(normal, distance_um)`` from the matrices' blocks instead of
    their centres: Q ∝ P·M gives Q₃ₓ₃ = λ P₃ₓ₃ H with H = I − 2nnᵀ, so n is the eigenvector
    of the (symmetrised) P₃ₓ₃⁻¹ Q₃ₓ₃ / λ for the eigenvalue −1 (λ from det H = −1), and d
    follows from the last columns, λ q₄ − p₄ = 2d P₃ₓ₃ n (least squares). Signed as
    :func:`mirror_plane_from_pair`. It does not use the camera centres, the least determined
    part of a few-point DLT, so it is a second, independent start."""
    P = np.asarray(P, dtype=float)
    Q = np.asarray(Q, dtype=float)
    try:
        A = np.linalg.solve(P[:, :3], Q[:, :3])
    except np.linalg.LinAlgError as exc:
        raise stereo.GeometryError("P has a singular left 3×3 block (an affine camera)") from exc
    det = np.linalg.det(A)
    if not np.isfinite(det) or det == 0:
        raise stereo.GeometryError("Q has a singular left 3×3 block")
    lam = -np.cbrt(det)
    H = A / lam
    _, vectors = np.linalg.eigh((H + H.T) / 2.0)
    n = vectors[:, 0]  # the smallest eigenvalue, ≈ −1 (the others ≈ +1)
    g = P[:, :3] @ n
    d_um = float(g @ (lam * Q[:, 3] - P[:, 3]) / (2.0 * (g @ g)))
    return _oriented_plane(n, d_um, camera_centre_um(P))


def _scaled_like_dlt(P: np.ndarray, world_um: np.ndarray) -> np.ndarray:
    """``P`` scaled as :func:`geometry.dlt_projection` scales its output: unit-norm third-row
    direction and positive mean depth of ``world_um``. The projection is unchanged; the scale
    matters for :func:`geometry.triangulate`, whose algebraic rows are weighted by it."""
    P = P / np.linalg.norm(P[2, :3])
    if (stereo.to_homogeneous(world_um) @ P[2]).mean() < 0:
        P = -P
    return P


def _tangent_basis(n: np.ndarray) -> np.ndarray:
    """Two unit vectors (2×3) orthogonal to the unit vector ``n`` and to each other."""
    helper = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1)])


@dataclass(frozen=True)
class MirrorFit:
    """A fitted mirror model and how the fit went.

    ``P`` and ``Q`` (= P·M) are scaled like the DLT's output (unit-norm third-row direction,
    positive depth) and project *undistorted* pixels: remove ``k`` from centroids first
    (:meth:`undistort`, or :meth:`triangulate` which does it). ``rms_px`` is the reprojection
    RMS in pixels per view of the fitted model (with its distortion); ``rms_before_px`` that of
    the starting pair P0, Q0 (no distortion). ``evaluations`` counts residual evaluations;
    ``n_params`` the parameters estimated (14 + number of radial coefficients). ``converged``
    and ``message`` are the solver's (a fit that did not converge raises instead).
    """

    P: np.ndarray
    Q: np.ndarray
    normal: np.ndarray
    distance_um: float
    k: np.ndarray
    centre_px: tuple[float, float]
    scale_px: float
    rms_px: dict[str, float]
    rms_before_px: dict[str, float]
    converged: bool
    message: str
    evaluations: int
    n_params: int

    @property
    def M(self) -> np.ndarray:
        """The 4×4 reflection about the fitted mirror plane."""
        return reflection_matrix(self.normal, self.distance_um)

    def undistort(self, uv_real_px, uv_mirror_px) -> tuple[np.ndarray, np.ndarray]:
        """Observed centroids (…×2) of both views with the shared radial distortion removed."""
        if not np.any(self.k):
            return (np.asarray(uv_real_px, dtype=float), np.asarray(uv_mirror_px, dtype=float))
        return tuple(refinement.undistort_px(uv, self.k, self.centre_px, self.scale_px)
                     for uv in (uv_real_px, uv_mirror_px))

    def triangulate(self, uv_real_px, uv_mirror_px,
                    view_sigma_px: tuple[float, float] = (1.0, 1.0),
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Stage positions (…×3, µm) and the RMS reprojection residual (px, of the undistorted
        centroids) from observed centroids (…×2): :meth:`undistort`, then the linear
        triangulation of :class:`geometry.StereoPair` with the fitted P and Q (``view_sigma_px``
        as there; the default is :func:`geometry.triangulate`)."""
        pair = stereo.StereoPair(self.P, self.Q, view_sigma_px)
        return pair.triangulate(*self.undistort(uv_real_px, uv_mirror_px))


def _check_points(world_um, uv_real_px, uv_mirror_px, n_params: int) -> None:
    """Raise :class:`geometry.GeometryError` saying what is wrong with the point sets."""
    if world_um.ndim != 2 or world_um.shape[1] != 3:
        raise stereo.GeometryError(f"world points must be N×3, got shape {world_um.shape}")
    n = world_um.shape[0]
    for name, uv in (("real", uv_real_px), ("mirror", uv_mirror_px)):
        if uv.shape != (n, 2):
            raise stereo.GeometryError(f"{name}-view image points must be N×2 matching {n} "
                                         f"world points, got shape {uv.shape}")
    bad = ~(np.isfinite(world_um).all(axis=1) & np.isfinite(uv_real_px).all(axis=1)
            & np.isfinite(uv_mirror_px).all(axis=1))
    if bad.any():
        raise stereo.GeometryError(f"calibration points {np.flatnonzero(bad).tolist()} are not "
                                     "finite (NaN or inf)")
    # Strictly more equations than unknowns, so the residual can say how well the model fits.
    needed = max(MIN_MIRROR_POINTS, n_params // 4 + 1)
    if n < needed:
        raise stereo.GeometryError(
            f"{n} calibration points give {4 * n} equations for the mirror model's {n_params} "
            f"parameters; it needs at least {needed} points")


def _default_centre_px(P0, uv_real_px, uv_mirror_px, *, check: bool) -> tuple[float, float]:
    """The principal point of ``P0`` as distortion centre, refused (when ``check``) if it lies
    outside the imaged region (the box around both views' centroids, grown by half its size on
    every side). Through a magnifying lens the field is a degree or two wide and the DLT's
    principal point is barely determined: on the simulated rig it came out ~700 px from the
    true one without distortion and ~6500 px away with it (k1 = 0.05), and a distortion centre
    that far off makes k meaningless (k1 came out 1/3 of the truth at a centre 150–250 px off,
    within 4 % at 25 px off)."""
    centre = refinement.principal_point_px(P0)
    if check:
        uv = np.concatenate([uv_real_px, uv_mirror_px])
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        margin = (hi - lo) / 2.0
        if np.any(np.asarray(centre) < lo - margin) or np.any(np.asarray(centre) > hi + margin):
            raise stereo.GeometryError(
                f"the starting matrix's principal point ({centre[0]:.0f}, {centre[1]:.0f}) px is "
                "far outside the imaged region, so it cannot serve as the distortion centre "
                "(a narrow-field lens does not determine it); pass centre_px, e.g. the image "
                "centre")
    return centre


def _solve(residuals, x0: np.ndarray):
    """Levenberg–Marquardt (MINPACK) from ``x0``; raise GeometryError if it fails. Measured
    on 240 noisy few-point fits it converged more often and in fewer evaluations than the
    trust-region reflective method, which the problem (no bounds, ≤ 16 parameters) allows."""
    try:
        with np.errstate(all="ignore"):
            result = least_squares(residuals, x0, method="lm", x_scale="jac", xtol=1e-15,
                                   ftol=1e-15, gtol=1e-15, max_nfev=50 * len(x0))
    except ValueError as exc:  # e.g. non-finite residuals at the start
        raise stereo.GeometryError(f"the mirror-model fit failed: {exc}") from exc
    if not np.all(np.isfinite(result.x)) or not np.all(np.isfinite(result.fun)):
        raise stereo.GeometryError("the mirror-model fit diverged (non-finite parameters)")
    if not result.success:
        raise stereo.GeometryError(f"the mirror-model fit did not converge after "
                                     f"{result.nfev} evaluations: {result.message}")
    return result


def _central_jacobian(residuals, x: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of ``residuals`` at ``x`` (error O(h²): accurate enough that
    a true null direction stands out from a merely weak one, which forward differences blur)."""
    h = np.cbrt(np.finfo(float).eps) * np.maximum(1.0, np.abs(x))
    columns = []
    for i in range(len(x)):
        step = np.zeros_like(x)
        step[i] = h[i]
        columns.append((residuals(x + step) - residuals(x - step)) / (2 * h[i]))
    return np.stack(columns, axis=1)


def _check_determined(residuals, x: np.ndarray, n_points: int, n_params: int) -> None:
    """Raise GeometryError if the points leave a parameter combination undetermined: a
    direction in parameter space the residuals do not feel (rank-deficient Jacobian). The
    columns are normalised first so the parameters' different units do not pass for it."""
    J = _central_jacobian(residuals, x)
    col = np.linalg.norm(J, axis=0)
    if not np.all(np.isfinite(J)) or np.any(col == 0):
        raise stereo.GeometryError("the points do not determine the mirror model (a parameter "
                                     "has no effect on the reprojection)")
    sv = np.linalg.svd(J / col, compute_uv=False)
    if sv[-1] / sv[0] < JACOBIAN_RANK_TOL:
        raise stereo.GeometryError(
            f"the {n_points} points do not determine the mirror model's {n_params} "
            f"parameters (Jacobian condition {sv[0] / sv[-1]:.1e}); spread them in 3-D")


def _check_physical(P: np.ndarray, n: np.ndarray, d_um: float, world_um: np.ndarray) -> None:
    """Raise GeometryError for a solution no mirror rig can have (a false minimum): the points
    must be in front of the camera, their reflections too (in front of the virtual camera),
    and on the camera's side of the mirror (a mirror only shows what is in front of its
    reflecting face)."""
    Xh = stereo.to_homogeneous(world_um)
    if np.any(Xh @ P[2] <= 0) or np.any(Xh @ (P @ reflection_matrix(n, d_um))[2] <= 0):
        raise stereo.GeometryError("the mirror-model fit put calibration points (or their "
                                     "mirror images) behind the camera (a false minimum); check "
                                     "the point correspondences")
    if np.any(world_um @ n - d_um <= 0):
        raise stereo.GeometryError("the mirror-model fit put calibration points behind the "
                                     "mirror (a false minimum); check the point correspondences "
                                     "or supply a better start (P0, Q0)")


def fit_mirror_model(world_um, uv_real_px, uv_mirror_px, *, P0=None, Q0=None,
                     radial: bool | int = 0, centre_px=None,
                     scale_px: float = DISTORTION_SCALE_PX, weights=None) -> MirrorFit:
    """Fit P, the mirror plane and (``radial`` ≥ 1) shared radial distortion to the centroids of
    ``world_um`` (N×3) in the direct (``uv_real_px``) and mirror (``uv_mirror_px``) views.

    Minimises the reprojection error in pixels of both views, Σ |distort(P X) − u|²/σ_real² +
    |distort(P M X) − u'|²/σ_mirror², over:

    * P, 11 dof, in Hartley-normalised coordinates (Pn = T P U⁻¹, its largest entry held
      fixed for scale) as :func:`dropwatch.geometry.refinement.refine_projection` does;
    * the plane, 3 dof: the unit normal moves in the tangent plane of its start (2 dof) and
      the distance is measured from the points' centroid in normalised units (so turning the
      normal pivots the plane near the points rather than about the stage origin);
    * ``radial`` 1 or 2 coefficients (k1, k2) shared by both views, about one fixed centre:
      ``centre_px``, by default the principal point of P0 (the mirror view's principal point is
      the same, as Q = K R H [I | −C']); ``scale_px`` as in :mod:`dropwatch.geometry.refinement`.
      Through a
      magnifying lens that principal point is poorly determined (often hundreds to thousands
      of px off), so pass the image centre or the lens's known centre; the default is refused
      with :class:`geometry.GeometryError` when it falls outside the imaged region.

    Start: ``P0``/``Q0``, each computed by :func:`geometry.dlt_projection` when not given; the
    plane both from :func:`mirror_plane_from_pair` and from :func:`mirror_plane_from_blocks`
    (both are fitted, the lower cost wins; ``evaluations`` counts both). ``weights``: optional
    per-view centroid σ in px ``(real, mirror)``; only their ratio changes the solution (e.g. a
    defocused, noisier mirror view counts for less).

    Points needed: each gives 4 equations, so the 14 (+k) parameters need at least 4 points
    (5 with k2) to be over-determined — when P0 and Q0 are supplied (4 points in general
    position then recover the model exactly). Without them the DLT start needs 6 non-coplanar
    points. Coplanar points do not determine the model even with the mirror's second view
    (measured: a cube face fits to zero residual with a wrong P); such configurations are
    detected from the rank of the Jacobian at the solution.

    With ``radial`` ≥ 1 the projective model is fitted first and the distortion added from its
    solution (more robust from a poor few-point DLT start). Measured on a rig-like synthetic
    pair (σ 0.05 px, k1 0 or 0.1, radial 0–2, 6, 7, 9 and 27 cube targets): no failure in
    1600 fits; a fit takes 15–55 ms (median), up to ~1.5 s from a poor 6-point start.

    Raises :class:`geometry.GeometryError` for too few, non-finite or degenerate points, or a
    fit that fails (no convergence, or a false minimum with points behind the camera or the
    mirror); ``ValueError`` for a bad ``radial`` or ``weights``.
    """
    world_um = np.asarray(world_um, dtype=float)
    uv_real_px = np.asarray(uv_real_px, dtype=float)
    uv_mirror_px = np.asarray(uv_mirror_px, dtype=float)
    n_radial = refinement.radial_terms(radial)
    n_params = 14 + n_radial
    sigma = np.ones(2) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if sigma.shape != (2,) or not np.all(np.isfinite(sigma) & (sigma > 0)):
        raise ValueError(f"weights must be two positive pixel σ (real, mirror), got {weights!r}")
    _check_points(world_um, uv_real_px, uv_mirror_px, n_params)

    # The DLT start (it raises GeometryError for < 6 or coplanar points, with its own message).
    P0 = stereo.dlt_projection(world_um, uv_real_px) if P0 is None else np.asarray(P0, float)
    Q0 = stereo.dlt_projection(world_um, uv_mirror_px) if Q0 is None else np.asarray(Q0, float)
    centre = (_default_centre_px(P0, uv_real_px, uv_mirror_px, check=n_radial > 0)
              if centre_px is None else tuple(float(v) for v in centre_px))
    rms_before = {"real": stereo.rms(stereo.reprojection_errors_px(P0, world_um, uv_real_px)),
                  "mirror": stereo.rms(stereo.reprojection_errors_px(Q0, world_um,
                                                                         uv_mirror_px))}
    weight = np.repeat(1.0 / sigma, len(world_um))[:, None]  # per residual row: its view's 1/σ
    observed = np.concatenate([uv_real_px, uv_mirror_px])  # 2N×2

    # Two starting planes from the same pair: the bisector of the camera centres and the
    # reflection in Q0's left block. A few-point DLT misplaces its centres along the optical axis
    # (a 6-point one by up to ~2×), tilting the bisector by 15–40°; from there the fit ended in
    # a false minimum (the plane receding to infinity) in ~1 of 10 distorted 6-point sets, and
    # the block start then converged in all of them. Both are run; the better valid fit wins.
    starts, errors = [], []
    for plane_from in (mirror_plane_from_pair, mirror_plane_from_blocks):
        try:
            starts.append(plane_from(P0, Q0))
        except stereo.GeometryError as exc:
            errors.append(str(exc))
    fits = []
    for n0, d0 in starts:
        problem = _Problem(world_um, observed, weight, P0, n0, d0, centre, scale_px)
        try:
            fits.append(problem.solve(n_radial))
        except stereo.GeometryError as exc:
            errors.append(str(exc))
    if not fits:
        raise stereo.GeometryError("; ".join(dict.fromkeys(errors)))
    problem, x, result, _ = min(fits, key=lambda fit: fit[2].cost)
    evaluations = sum(fit[3] for fit in fits)

    _check_determined(problem.residuals, x, len(world_um), n_params)
    P, n, d_um, k = problem.unpack(x)
    P = _scaled_like_dlt(P, world_um)
    n, d_um = _oriented_plane(n, d_um, camera_centre_um(P))
    Q = _scaled_like_dlt(P @ reflection_matrix(n, d_um), world_um)
    k = np.concatenate([k, np.zeros(2 - len(k))])  # (k1, k2), zeros where not estimated
    errors_px = np.linalg.norm((result.fun.reshape(-1, 2) / weight), axis=1)
    n_pts = len(world_um)
    return MirrorFit(
        P=P, Q=Q, normal=n, distance_um=float(d_um), k=k, centre_px=centre,
        scale_px=float(scale_px),
        rms_px={"real": stereo.rms(errors_px[:n_pts]),
                "mirror": stereo.rms(errors_px[n_pts:])},
        rms_before_px=rms_before, converged=bool(result.success),
        message=str(result.message), evaluations=evaluations, n_params=n_params)


class _Problem:
    """The least-squares problem from one start: parameters x = (11 entries of the
    Hartley-normalised P, 2 tangent steps of the normal, the plane's normalised distance from
    the points' centroid, k)."""

    def __init__(self, world_um, observed_px, weight, P0, n0, d0_um, centre_px, scale_px):
        self.world_um, self.observed_px, self.weight = world_um, observed_px, weight
        self.centre_px, self.scale_px = centre_px, scale_px
        # Normalisation (H&Z §4.4.4): the direct view's pixels and the world points. U is a
        # similarity Xn = s (X − c), so the plane n·X = d is n·Xn = s (d − n·c) in normalised
        # units: turning the normal then pivots the plane near the points, not the stage origin.
        n_pts = len(world_um)
        self.T_inv = np.linalg.inv(stereo.hartley_normalisation(observed_px[:n_pts]))
        self.U = stereo.hartley_normalisation(world_um)
        self.s_world = self.U[0, 0]
        self.centroid_um = world_um.mean(axis=0)
        Pn0 = (np.linalg.inv(self.T_inv) @ P0 @ np.linalg.inv(self.U)).ravel()
        self.Pn0 = Pn0 / np.linalg.norm(Pn0)
        self.fixed = int(np.argmax(np.abs(self.Pn0)))  # held fixed: the scale of P
        self.free = np.delete(np.arange(12), self.fixed)
        self.n0, self.tangent = n0, _tangent_basis(n0)
        self.x0 = np.concatenate([self.Pn0[self.free], np.zeros(2),
                                  [self.s_world * (d0_um - n0 @ self.centroid_um)]])

    def unpack(self, x):
        pn = np.empty(12)
        pn[self.fixed] = self.Pn0[self.fixed]
        pn[self.free] = x[:11]
        P = self.T_inv @ pn.reshape(3, 4) @ self.U
        n = self.n0 + x[11:13] @ self.tangent
        n = n / np.linalg.norm(n)
        d_um = x[13] / self.s_world + n @ self.centroid_um
        return P, n, d_um, x[14:]

    def residuals(self, x):
        """Weighted reprojection errors (px/σ) of both views, real then mirror, u and v."""
        P, n, d_um, k = self.unpack(x)
        Q = P @ reflection_matrix(n, d_um)
        uv = np.concatenate([stereo.project(P, self.world_um),
                             stereo.project(Q, self.world_um)])
        uv = refinement.distort_px(uv, k, self.centre_px, self.scale_px)
        return ((uv - self.observed_px) * self.weight).ravel()

    def solve(self, n_radial: int):
        """(self, x, result, evaluations), staged: the projective model first, then the
        distortion from its solution (from a distorted few-point DLT start the joint fit fell
        into false minima more often). Raises GeometryError for a failed or unphysical fit."""
        x, evaluations = self.x0, 0
        for stage_radial in sorted({0, n_radial}):
            x = np.concatenate([x, np.zeros(stage_radial - (len(x) - 14))])
            result = _solve(self.residuals, x)
            x, evaluations = result.x, evaluations + int(result.nfev)
        P, n, d_um, _ = self.unpack(x)
        P = _scaled_like_dlt(P, self.world_um)
        _check_physical(P, *_oriented_plane(n, d_um, camera_centre_um(P)), self.world_um)
        return self, x, result, evaluations


def triangulate(fit: MirrorFit, uv_real_px, uv_mirror_px) -> tuple[np.ndarray, np.ndarray]:
    """Stage positions (…×3, µm) and RMS reprojection residuals (px) of droplets seen at the
    observed centroids ``uv_real_px``, ``uv_mirror_px`` (…×2): see
    :meth:`MirrorFit.triangulate`."""
    return fit.triangulate(uv_real_px, uv_mirror_px)

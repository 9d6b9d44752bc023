"""Geometric optics of the simulated catadioptric rig: pure numpy, no state, no I/O.

World frame: the stage frame in micrometres, X and Y horizontal, Z up. The real camera looks
along +Y; a flat mirror to its right, at ``mirror_angle_deg`` to the optical axis, shows the scene
a second time. Seen through the mirror, a world point X is imaged exactly where the real camera
images the mirror reflection of X, so the "virtual camera" is the real camera reflected in the
mirror plane (same K, improper rotation R·H, centre reflect(C)); its longer path is what
defocuses the mirror view.

Image coordinates are full-frame pixels, pixel centres at integers (OpenCV), u right, v down.

Lens distortion: the magnifying lens may add Brown radial distortion about the principal point
(:class:`RadialDistortion`). It belongs to the lens, so it acts on the pixel coordinates of both
views alike (the mirror view is the same lens imaging the reflected point): an observed pixel is
``distort(project(X))``, :meth:`CatadioptricRig.image_px`. The form and scale are those of
:func:`dropwatch.geometry.refinement.distort_px`, so a calibration refined with ``radial=1`` and
the frame
centre as ``centre_px`` can remove it exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

VIEWS = ("real", "mirror")
# Radius that makes the distortion coefficients dimensionless: k1 is the fractional radial shift
# 1000 px from the centre. The same value as dropwatch.geometry.refinement.DISTORTION_SCALE_PX
# (restated, not
# imported, so the simulated lens cannot change when the core's model does).
DISTORTION_SCALE_PX = 1000.0


def _points(X) -> tuple[np.ndarray, bool]:
    """(N, 3) float array and whether the input was a single point."""
    arr = np.asarray(X, dtype=float)
    single = arr.ndim == 1
    return np.atleast_2d(arr), single


@dataclass(frozen=True)
class PinholeCamera:
    """x ~ K·R·(X − C). ``R`` maps world to camera axes (x right, y down, z forward); it is a
    proper rotation for a real camera and has determinant −1 for a mirror-reflected one."""

    K: np.ndarray
    R: np.ndarray
    C: np.ndarray

    @property
    def P(self) -> np.ndarray:
        """The 3×4 projection matrix K·R·[I | −C]."""
        return self.K @ self.R @ np.hstack([np.eye(3), -self.C.reshape(3, 1)])

    def to_camera(self, X) -> np.ndarray:
        pts, single = _points(X)
        xc = (pts - self.C) @ self.R.T
        return xc[0] if single else xc

    def depth_um(self, X) -> np.ndarray | float:
        """Distance of X in front of the camera along its optical axis."""
        xc = np.atleast_2d(self.to_camera(X))
        z = xc[:, 2]
        return float(z[0]) if np.asarray(X).ndim == 1 else z

    def project(self, X) -> np.ndarray:
        """Pixel coordinates (u, v) of world point(s) X: shape (2,) or (N, 2)."""
        pts, single = _points(X)
        xc = (pts - self.C) @ self.R.T
        h = xc @ self.K.T
        uv = h[:, :2] / h[:, 2:3]
        return uv[0] if single else uv

    def jacobian(self, X) -> np.ndarray:
        """∂(u, v)/∂X (2×3, px per µm) at one world point: (M₀,₁ − u·M₂)/h₂ with M = K·R."""
        M = self.K @ self.R
        h = M @ (np.asarray(X, dtype=float) - self.C)
        uv = h[:2] / h[2]
        return (M[:2] - np.outer(uv, M[2])) / h[2]


@dataclass(frozen=True)
class Mirror:
    """The plane n·X = offset_um, ``normal`` a unit vector."""

    normal: np.ndarray
    offset_um: float

    @classmethod
    def through(cls, point_um, normal) -> "Mirror":
        n = np.asarray(normal, dtype=float)
        n = n / np.linalg.norm(n)
        return cls(n, float(n @ np.asarray(point_um, dtype=float)))

    @property
    def householder(self) -> np.ndarray:
        """The linear part H = I − 2·n·nᵀ of the reflection (H·H = I, det H = −1)."""
        return np.eye(3) - 2.0 * np.outer(self.normal, self.normal)

    def signed_distance_um(self, X) -> np.ndarray | float:
        pts, single = _points(X)
        d = pts @ self.normal - self.offset_um
        return float(d[0]) if single else d

    def reflect(self, X) -> np.ndarray:
        """Mirror image of world point(s) X across the plane."""
        pts, single = _points(X)
        d = pts @ self.normal - self.offset_um
        out = pts - 2.0 * d[:, None] * self.normal
        return out[0] if single else out


def reflect_camera(camera: PinholeCamera, mirror: Mirror) -> PinholeCamera:
    """The virtual camera: project(reflect(X)) through ``camera`` equals its projection of X."""
    return PinholeCamera(camera.K, camera.R @ mirror.householder, mirror.reflect(camera.C))


def intrinsics(focal_px: float, cx_px: float, cy_px: float) -> np.ndarray:
    return np.array([[focal_px, 0.0, cx_px], [0.0, focal_px, cy_px], [0.0, 0.0, 1.0]])


def look_along_y(roll_deg: float = 0.0) -> np.ndarray:
    """World→camera rotation for a camera looking along +Y with Z up in the image (before roll:
    u grows with +X, v with −Z), rolled by ``roll_deg`` about its optical axis (positive turns
    the image content clockwise on screen)."""
    base = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    c, s = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return roll @ base


def mirror_normal(angle_deg: float, tilt_deg: float = 0.0) -> np.ndarray:
    """Unit normal of a vertical mirror whose plane makes ``angle_deg`` with the +Y camera axis
    (45° sends the axis to −X, toward a scene on the camera's left of the mirror), then tilted
    ``tilt_deg`` about its horizontal in-plane direction (tilt mixes Z into the mirror view)."""
    a, t = math.radians(angle_deg), math.radians(tilt_deg)
    return np.array([math.cos(a) * math.cos(t), math.sin(a) * math.cos(t), math.sin(t)])


def defocus_blur_diameter_px(depth_um, focus_depth_um: float, aperture_um: float,
                             um_per_px: float):
    """Thin-lens blur-circle diameter in pixels (paper Eq. 4 written in object space).

    With entrance pupil diameter A, focus at distance s_f, an object at s is imaged as a disk of
    diameter A·v·|1/s − 1/s_f| on the sensor, which is A·|s − s_f|/s at the focus plane's
    scale; the focal length drops out.
    """
    depth = np.asarray(depth_um, dtype=float)
    return aperture_um * np.abs(depth - focus_depth_um) / depth / um_per_px


def blur_sigma_px(blur_diameter_px, psf_sigma_px: float):
    """Gaussian sigma equivalent to a uniform blur disk (same second moment: σ = radius/2),
    combined in quadrature with the in-focus optical PSF."""
    return np.sqrt((np.asarray(blur_diameter_px) / 4.0) ** 2 + psf_sigma_px**2)


def radial_distort_px(uv, k, centre_px, scale_px: float = DISTORTION_SCALE_PX) -> np.ndarray:
    """Brown radial distortion of ideal (pinhole) pixel coordinates ``uv`` (…×2)::

        u_d = c + (u − c)·(1 + k1·ρ² + k2·ρ⁴),   ρ = |u − c| / scale_px

    ``k`` = (k1, k2); positive k1 is pincushion (points move outward), negative barrel."""
    k1, k2 = (float(x) for x in k)
    c = np.asarray(centre_px, dtype=float)
    d = np.asarray(uv, dtype=float) - c
    r2 = np.sum(d**2, axis=-1, keepdims=True) / scale_px**2
    return c + d * (1.0 + k1 * r2 + k2 * r2**2)


def radial_distortion_jacobian(uv, k, centre_px, scale_px: float = DISTORTION_SCALE_PX,
                               ) -> np.ndarray:
    """∂u_d/∂u (2×2) of :func:`radial_distort_px` at one ideal pixel ``uv``: f·I + f'·d·dᵀ with
    f = 1 + k1ρ² + k2ρ⁴ and f' = 2(k1 + 2k2ρ²)/scale². Maps an image direction at ``uv`` to the
    distorted image's direction there (the nozzle axis)."""
    k1, k2 = (float(x) for x in k)
    d = np.asarray(uv, dtype=float) - np.asarray(centre_px, dtype=float)
    r2 = float(d @ d) / scale_px**2
    f = 1.0 + k1 * r2 + k2 * r2**2
    return f * np.eye(2) + (2.0 * (k1 + 2.0 * k2 * r2) / scale_px**2) * np.outer(d, d)


def corner_radius_px(width_px: int, height_px: int) -> float:
    """Distance from the frame centre to the centre of a corner pixel, px."""
    return math.hypot((width_px - 1) / 2.0, (height_px - 1) / 2.0)


def k1_for_corner_shift(corner_shift_px: float, corner_radius_px: float,
                        scale_px: float = DISTORTION_SCALE_PX) -> float:
    """The k1 (at ``scale_px``) that moves a point at ``corner_radius_px`` from the centre by
    ``corner_shift_px`` radially: the shift is r·k1·(r/scale)², so k1 = shift·scale²/r³.

    E.g. a 640×480 frame (corner radius 399.3 px) with 1 px at the corner: k1 = 0.01571.
    """
    return corner_shift_px * scale_px**2 / corner_radius_px**3


@dataclass(frozen=True)
class RadialDistortion:
    """The lens's radial distortion about ``centre_px`` (:func:`radial_distort_px`)."""

    centre_px: tuple[float, float]
    k: tuple[float, float] = (0.0, 0.0)
    scale_px: float = DISTORTION_SCALE_PX

    @classmethod
    def from_corner_shift(cls, corner_shift_px: float, width_px: int, height_px: int,
                          ) -> "RadialDistortion":
        """One-coefficient (k1) distortion about the frame centre that moves a point imaged at
        the frame corner by ``corner_shift_px`` radially (positive outward: pincushion)."""
        centre = ((width_px - 1) / 2.0, (height_px - 1) / 2.0)
        k1 = k1_for_corner_shift(corner_shift_px, corner_radius_px(width_px, height_px))
        return cls(centre, (k1, 0.0))

    @property
    def is_identity(self) -> bool:
        return self.k[0] == 0.0 and self.k[1] == 0.0

    def apply(self, uv) -> np.ndarray:
        """Observed pixels of ideal pixels ``uv`` (…×2). Without distortion the input comes
        back unchanged to the bit (c + (u − c) can differ from u by rounding), so a rig without
        distortion renders exactly as a pure pinhole does."""
        if self.is_identity:
            return np.asarray(uv, dtype=float)
        return radial_distort_px(uv, self.k, self.centre_px, self.scale_px)

    def jacobian(self, uv) -> np.ndarray:
        """∂(observed)/∂(ideal) at one pixel; exactly the identity without distortion."""
        if self.is_identity:
            return np.eye(2)
        return radial_distortion_jacobian(uv, self.k, self.centre_px, self.scale_px)


@dataclass(frozen=True)
class CatadioptricRig:
    """The real camera, the mirror, the virtual camera, the defocus model of both views and the
    lens distortion both share (None: an exact pinhole)."""

    real: PinholeCamera
    mirror: Mirror
    virtual: PinholeCamera
    focus_depth_um: float
    aperture_um: float
    um_per_px: float
    psf_sigma_px: float
    distortion: RadialDistortion | None = None

    def camera(self, view: str) -> PinholeCamera:
        if view == "real":
            return self.real
        if view == "mirror":
            return self.virtual
        raise KeyError(f"unknown view {view!r}; expected one of {VIEWS}")

    def projection_matrices(self) -> dict[str, np.ndarray]:
        """The true 3×4 matrices P (real) and Q (mirror) of paper Eq. 2, world µm → pixels: the
        pinhole part only; with lens distortion the observed pixels are :meth:`image_px`."""
        return {v: self.camera(v).P for v in VIEWS}

    def distort(self, uv) -> np.ndarray:
        """Observed pixels of ideal (pinhole) pixels ``uv`` (…×2) through the lens."""
        if self.distortion is None:
            return np.asarray(uv, dtype=float)
        return self.distortion.apply(uv)

    def distortion_jacobian(self, uv) -> np.ndarray:
        """∂(observed)/∂(ideal) (2×2) at one ideal pixel."""
        if self.distortion is None:
            return np.eye(2)
        return self.distortion.jacobian(uv)

    def image_jacobian(self, view: str, point_um) -> np.ndarray:
        """∂(observed u, v)/∂X (2×3, px per µm) at one world point: the lens's Jacobian times
        the pinhole's. It maps a small body about the point to its image (a sphere of radius r
        to the ellipse r·J·Jᵀ, its obliquity off the axis included)."""
        cam = self.camera(view)
        X = np.asarray(point_um, dtype=float)
        return self.distortion_jacobian(cam.project(X)) @ cam.jacobian(X)

    def image_px(self, view: str, X) -> np.ndarray:
        """Where world point(s) X are observed in ``view``: distort(project(X)), (2,) or (N, 2)."""
        return self.distort(self.camera(view).project(X))

    def centres_px(self, point_um) -> dict[str, tuple[float, float]]:
        """Exact observed image centres (u, v) of a world point in both views, full-frame pixels
        (lens distortion included)."""
        out = {}
        for v in VIEWS:
            uv = self.image_px(v, np.asarray(point_um, dtype=float))
            out[v] = (float(uv[0]), float(uv[1]))
        return out

    def depth_um(self, view: str, point_um) -> float:
        return self.camera(view).depth_um(np.asarray(point_um, dtype=float))

    def scale_px_per_um(self, view: str, point_um) -> float:
        """Image size in pixels of 1 µm seen in ``view`` at the depth of ``point_um``."""
        return float(self.real.K[0, 0]) / self.depth_um(view, point_um)

    def blur_sigma_px(self, view: str, point_um) -> float:
        d = defocus_blur_diameter_px(self.depth_um(view, point_um), self.focus_depth_um,
                                     self.aperture_um, self.um_per_px)
        return float(blur_sigma_px(d, self.psf_sigma_px))


def design_rig(*, width_px: int, height_px: int, um_per_px: float, working_distance_um: float,
               aperture_um: float, aim_um, real_target_px, mirror_target_px,
               mirror_angle_deg: float = 45.0, mirror_tilt_deg: float = 0.0,
               mirror_yaw_error_deg: float = 0.0, camera_roll_deg: float = 0.0,
               focus_offset_um: float = 0.0, psf_sigma_px: float = 0.0,
               mirror_distance_um: float | None = None,
               distortion_corner_px: float = 0.0) -> CatadioptricRig:
    """Place camera and mirror as an operator aligning the rig would.

    The camera (principal point at the frame centre, focal length working_distance/um_per_px
    pixels) is shifted sideways so ``aim_um`` images at ``real_target_px``, and focused at the aim
    depth plus ``focus_offset_um``. The mirror, at the nominal angle, is placed so the aim's
    reflection images at ``mirror_target_px`` in u (unless ``mirror_distance_um``, the distance
    from the aim to the mirror plane, is given). Then the misalignments the operator did not
    notice are applied: mirror yaw and tilt about the plane's foot point, and camera roll.
    ``distortion_corner_px`` gives the lens radial distortion about the principal point
    (:meth:`RadialDistortion.from_corner_shift`); the alignment aims with the pinhole part, as
    the view targets are near the centre where the distortion is smallest.
    """
    aim = np.asarray(aim_um, dtype=float)
    cx, cy = (width_px - 1) / 2.0, (height_px - 1) / 2.0
    focal_px = working_distance_um / um_per_px
    K = intrinsics(focal_px, cx, cy)
    R0 = look_along_y(0.0)
    # Camera centre such that the aim lands on the target with an un-rolled camera.
    C = aim + np.array([-(real_target_px[0] - cx) * um_per_px, -working_distance_um,
                        (real_target_px[1] - cy) * um_per_px])
    n0 = mirror_normal(mirror_angle_deg)
    if mirror_distance_um is None:
        # Reflection of the aim across a plane at distance s along n0 is aim + 2·s·n0; solve
        # u(aim + 2·s·n0) = target u, which is linear in s.
        x0 = R0 @ (aim - C)
        m = R0 @ n0
        du = mirror_target_px[0] - cx
        denom = 2.0 * (du * m[2] - focal_px * m[0])
        mirror_distance_um = (focal_px * x0[0] - du * x0[2]) / denom
    foot = aim + mirror_distance_um * n0
    mirror = Mirror.through(foot, mirror_normal(mirror_angle_deg + mirror_yaw_error_deg,
                                                mirror_tilt_deg))
    real = PinholeCamera(K, look_along_y(camera_roll_deg), C)
    distortion = (RadialDistortion.from_corner_shift(distortion_corner_px, width_px, height_px)
                  if distortion_corner_px != 0.0 else None)
    return CatadioptricRig(real=real, mirror=mirror, virtual=reflect_camera(real, mirror),
                           focus_depth_um=working_distance_um + focus_offset_um,
                           aperture_um=aperture_um, um_per_px=um_per_px,
                           psf_sigma_px=psf_sigma_px, distortion=distortion)


def view_centre_px(x_px: int, y_px: int, w_px: int, h_px: int) -> tuple[float, float]:
    """Centre of a pixel rectangle in pixel-centre coordinates."""
    return x_px + (w_px - 1) / 2.0, y_px + (h_px - 1) / 2.0


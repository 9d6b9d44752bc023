"""The rig's optics for many world points at once: a head's jet images dozens of droplets per
view, and one array operation per quantity costs what one point's does. The formulas are
:class:`.optics.CatadioptricRig`'s pointwise ones; the two agree to rounding, not to the bit
(a matrix product of N rows rounds differently from N products of one), so the one-nozzle
frames keep the pointwise path and stay as they were."""

from __future__ import annotations

import numpy as np

from .optics import CatadioptricRig, blur_sigma_px, defocus_blur_diameter_px


class ViewOptics:
    """What ``view`` makes of the points ``X`` ((N, 3) µm): observed pixels ``uv`` (N, 2),
    the scale ``scale_px_per_um`` and blur ``sigma_px`` at each point's depth (N,), and the
    observed-image Jacobians ``jacobian`` (N, 2, 3), as ``rig.image_px``,
    ``rig.scale_px_per_um``, ``rig.blur_sigma_px`` and ``rig.image_jacobian`` give them."""

    def __init__(self, rig: CatadioptricRig, view: str, X: np.ndarray) -> None:
        cam = rig.camera(view)
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        M = cam.K @ cam.R
        h = (X - cam.C) @ M.T
        ideal = h[:, :2] / h[:, 2:3]
        self.uv = rig.distort(ideal)
        depth = ((X - cam.C) @ cam.R.T)[:, 2]
        self.scale_px_per_um = float(rig.real.K[0, 0]) / depth
        self.sigma_px = blur_sigma_px(
            defocus_blur_diameter_px(depth, rig.focus_depth_um, rig.aperture_um,
                                     rig.um_per_px), rig.psf_sigma_px)
        pinhole = (M[None, :2, :] - ideal[:, :, None] * M[None, 2:3, :]) / h[:, 2, None, None]
        self.jacobian = _distortion_jacobians(rig, ideal) @ pinhole


def _distortion_jacobians(rig: CatadioptricRig, ideal: np.ndarray) -> np.ndarray:
    """(N, 2, 2) ∂(observed)/∂(ideal) at the ideal pixels (N, 2): f·I + f'·d·dᵀ, as
    :func:`.optics.radial_distortion_jacobian`."""
    eye = np.broadcast_to(np.eye(2), (len(ideal), 2, 2))
    dist = rig.distortion
    if dist is None or dist.is_identity:
        return eye
    k1, k2 = (float(x) for x in dist.k)
    d = ideal - np.asarray(dist.centre_px, dtype=float)
    r2 = np.einsum("ni,ni->n", d, d) / dist.scale_px**2
    f = 1.0 + k1 * r2 + k2 * r2**2
    fp = 2.0 * (k1 + 2.0 * k2 * r2) / dist.scale_px**2
    return f[:, None, None] * eye + fp[:, None, None] * d[:, :, None] * d[:, None, :]

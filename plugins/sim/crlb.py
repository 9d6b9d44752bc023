"""Cramér–Rao lower bound of the droplet's position from one simulated frame: pure functions.

The bound is computed from the renderer's own noiseless image μ(θ) (electrons) and its own noise
model, so it is the physical limit for *this* simulated rig: no unbiased estimator working on one
frame can have a smaller covariance.

Noise model (per pixel, pixels independent), matching :meth:`.render.Renderer.add_noise` and
:meth:`.render.Renderer.quantise`:

    var(pixel) = μ + σ_r² + Δ²/12      [electrons²]

Poisson shot noise (variance μ) plus Gaussian read noise σ_r, treated as one Gaussian of that
variance, plus the quantisation of the ADC as uniform noise of one step Δ = full_well / max_code
electrons. The Fisher information is then the standard approximation

    I_ij = Σ_pixels (∂μ/∂θ_i)(∂μ/∂θ_j) / var(pixel)

which drops the information carried by the dependence of the variance on θ (the term
½·Σ (∂var/∂θ_i)(∂var/∂θ_j)/var², smaller by ~1/μ, i.e. < 0.1 % here), and ignores clipping at
code 0 and at full scale (the frames never reach either). The derivatives are central differences
of μ, with a step checked for convergence by halving it.

Two bounds are given:

- the 3-D bound, θ = the droplet's world position (X, Y, Z) in µm, everything else in the scene
  (nozzle, flash, droplet size) fixed: the droplet's image moves, changes size and blur in both
  views together;
- the per-view image-space bound, θ = the droplet disk's image centre (u, v) in px in one view,
  the disk's radius and blur fixed: what a detector's centroid precision should be compared with.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .optics import VIEWS, CatadioptricRig
from .render import Look, Renderer, ViewContent

DEFAULT_STEP_UM = 0.02  # 0.008 px in the image; halved once for the convergence check
DEFAULT_STEP_PX = 0.008
CONVERGENCE_TOLERANCE = 0.01  # relative change of the bound when the step is halved

MeanImage = Callable[[np.ndarray], np.ndarray]  # parameters → expected image in electrons


@dataclass(frozen=True)
class NoiseModel:
    """Per-pixel variance of the sensor in electrons²: μ + σ_r² + Δ²/12."""

    read_noise_e: float
    quantum_e: float  # electrons per digital number (the ADC step Δ)

    @classmethod
    def of(cls, look: Look) -> "NoiseModel":
        max_code = (1 << look.bit_depth) - 1
        return cls(float(look.read_noise_e), float(look.full_well_e) / max_code)

    def variance_e2(self, mean_e: np.ndarray) -> np.ndarray:
        return (np.maximum(np.asarray(mean_e, dtype=np.float64), 0.0) + self.read_noise_e**2 +
                self.quantum_e**2 / 12.0)


def mean_derivatives(mean: MeanImage, theta0, step: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """μ(θ0) and the central differences (μ(θ0 + h·e_i) − μ(θ0 − h·e_i)) / 2h, float64."""
    theta0 = np.asarray(theta0, dtype=float)
    mu0 = np.asarray(mean(theta0), dtype=np.float64)
    derivs = []
    for i in range(theta0.size):
        e = np.zeros_like(theta0)
        e[i] = step
        plus = np.asarray(mean(theta0 + e), dtype=np.float64)
        minus = np.asarray(mean(theta0 - e), dtype=np.float64)
        derivs.append((plus - minus) / (2.0 * step))
    return mu0, derivs


def fisher_information(derivs: Sequence[np.ndarray], variance: np.ndarray) -> np.ndarray:
    """I_ij = Σ_pixels d_i·d_j / variance for independent Gaussian pixels."""
    d = np.stack([np.asarray(x, dtype=np.float64).ravel() for x in derivs])
    w = 1.0 / np.asarray(variance, dtype=np.float64).ravel()
    return (d * w) @ d.T


def converged_fisher(mean: MeanImage, theta0, noise: NoiseModel, step: float,
                     ) -> tuple[np.ndarray, float, float]:
    """(Fisher matrix, step used, relative change of the bound σ's on halving the step).

    The Fisher matrix is computed at ``step`` and ``step/2``; the finer one is returned. The
    change is max_i |σ_i(h/2)/σ_i(h) − 1| over the diagonal of I⁻¹.
    """
    results = []
    for h in (step, step / 2.0):
        mu0, derivs = mean_derivatives(mean, theta0, h)
        results.append(fisher_information(derivs, noise.variance_e2(mu0)))
    s = [np.sqrt(np.diag(np.linalg.inv(f))) for f in results]
    change = float(np.max(np.abs(s[1] / s[0] - 1.0)))
    return results[1], step / 2.0, change


def shift_droplet(contents: Sequence[ViewContent], view: str, du_px: float,
                  dv_px: float) -> list[ViewContent]:
    """The scene with the droplet (the first disk) of ``view`` moved by (du, dv) pixels."""
    out = []
    for c in contents:
        if c.view == view and c.disks:
            d = c.disks[0]
            moved = dataclasses.replace(d, u_px=d.u_px + du_px, v_px=d.v_px + dv_px)
            c = dataclasses.replace(c, disks=(moved, *c.disks[1:]))
        out.append(c)
    return out


def _bound(fisher: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cov = np.linalg.inv(fisher)
    cov = (cov + cov.T) / 2.0
    return cov, np.sqrt(np.diag(cov))


def position_crlb(renderer: Renderer, scene_at: Callable[[np.ndarray], Sequence[ViewContent]],
                  point_um, *, rig: CatadioptricRig | None = None,
                  step_um: float = DEFAULT_STEP_UM, step_px: float = DEFAULT_STEP_PX) -> dict:
    """The CRLB of the droplet's 3-D position and of its image centre in each view, one frame.

    ``scene_at(point_um)`` gives the scene (as :meth:`Renderer.render_electrons` takes it) with
    the droplet at ``point_um``; the first disk of each view must be the droplet. ``rig``, if
    given, adds ``sigma_um_geometric``: the 3-D bound from the per-view image bounds propagated
    through the projections only (no information from the image's size or blur changing with
    depth), a cross-check of the direct one.

    Returns a dict of plain floats/lists:

    - ``sigma_um``: (σ_X, σ_Y, σ_Z) in µm; ``cov_um2``: the 3×3 covariance I⁻¹;
      ``fisher_per_um2``: I;
    - ``views``: per view ``sigma_px`` (σ_u, σ_v), ``cov_px2`` (2×2), ``centre_px``;
    - ``noise``: the noise model (``read_noise_e``, ``quantum_e``, ``model``);
    - ``step_um``, ``step_px``, ``convergence``: steps used and the relative change of the
      bounds on halving them (``converged`` is whether all are under 1 %).
    """
    point = np.asarray(point_um, dtype=float)
    noise = NoiseModel.of(renderer.look)

    def mean3(theta):
        return renderer.render_electrons(scene_at(theta))

    fisher3, h_um, change3 = converged_fisher(mean3, point, noise, step_um)
    cov3, sigma3 = _bound(fisher3)

    base = list(scene_at(point))
    views, changes = {}, {"xyz": change3}
    fisher_uv = {}
    for view in VIEWS:
        content = next((c for c in base if c.view == view and c.disks), None)
        if content is None:
            continue
        disk = content.disks[0]

        def mean2(t, view=view):
            return renderer.render_electrons(shift_droplet(base, view, float(t[0]), float(t[1])))

        f2, h_px, change2 = converged_fisher(mean2, np.zeros(2), noise, step_px)
        cov2, sigma2 = _bound(f2)
        fisher_uv[view] = f2
        changes[view] = change2
        views[view] = {"sigma_px": tuple(float(s) for s in sigma2), "cov_px2": cov2.tolist(),
                       "centre_px": (float(disk.u_px), float(disk.v_px))}

    out = {
        "point_um": tuple(float(x) for x in point),
        "sigma_um": tuple(float(s) for s in sigma3),
        "cov_um2": cov3.tolist(),
        "fisher_per_um2": fisher3.tolist(),
        "views": views,
        "noise": {"read_noise_e": noise.read_noise_e, "quantum_e": noise.quantum_e,
                  "model": "var = mu + read_noise_e**2 + quantum_e**2/12 (electrons); "
                           "I_ij = sum (dmu/dtheta_i)(dmu/dtheta_j)/var"},
        "step_um": h_um,
        "step_px": h_px if views else None,
        "convergence": changes,
        "converged": all(c < CONVERGENCE_TOLERANCE for c in changes.values()),
    }
    if rig is not None and fisher_uv:
        fg = np.zeros((3, 3))
        for view, f2 in fisher_uv.items():
            J = projection_jacobian(rig, view, point)
            fg += J.T @ f2 @ J
        out["sigma_um_geometric"] = tuple(float(s) for s in _bound(fg)[1])
    return out


def projection_jacobian(rig: CatadioptricRig, view: str, point_um, step_um: float = 1.0,
                        ) -> np.ndarray:
    """∂(u, v)/∂(X, Y, Z) of ``view`` at ``point_um``, px per µm (2×3), of the observed image
    position (lens distortion included, as the rendered droplet)."""
    p = np.asarray(point_um, dtype=float)
    cols = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = step_um
        cols.append((rig.image_px(view, p + e) - rig.image_px(view, p - e)) / (2.0 * step_um))
    return np.stack(cols, axis=1)

"""Maximum-likelihood fit of a blurred droplet disk to raw pixels: pure functions of arrays.

The image model of one droplet in a window of raw grey levels ``z`` is

    μ(x, y) = black + L·S(x, y)·(1 + A·D(x, y))

* ``S``: the shading of the light (vignetting, the mirror's reflectance) relative to the window's
  reference pixel, known from the view's smooth background fit; the droplet's contrast scales with
  the light just as the ground does, so a tilt of the light does not tilt the droplet (left free,
  a tilt would be nearly degenerate with the centre and cost precision);
* ``L``: the light above the black level at the reference pixel; ``A``: the droplet's contrast
  (−1 < A < 0 for a backlit, dark droplet; A > 0 for a front-lit, bright one);
* ``D``: the droplet disk of centre ``(x0, y0)`` and radius ``R``, swept by ``ℓ`` px along the
  columns (its fall during the flash; summed by the midpoint rule, :func:`sweep_offsets`),
  integrated over each pixel's square (:func:`pixel_coverage`), then blurred by a Gaussian of
  ``σ`` sampled on the pixel grid (:func:`gaussian_kernel`).

That is the optics the simulator renders (``plugins/sim/render.py``: supersampled pixel coverage
of the disk at sweep steps of at most 0.5 px, then ``cv2.GaussianBlur``), and the structure of a
real one: the edge carries the position, and for an in-focus edge (σ ≈ 0.5 px) an erfc profile
at the pixel centres, or a Gaussian standing in for the sweep, misses the pixel's area, the
sampled kernel and the sweep by a few % of the contrast: enough to lock the centre to the pixel
grid by ±0.005 px and to cost a third of the precision along the sweep. For σ ≳ 0.8 px the sampled
kernel equals a continuous Gaussian PSF integrated over the pixel.

Noise: the pixels are independent with variance ∝ ``max(μ − black, 0) + floor`` (shot noise grows
with the signal; ``floor`` is the read noise and quantisation in grey levels of signal variance).
The constant of proportionality (the camera's gain) drops out of the maximum-likelihood position,
so the detector does not need to know it. The fit minimises Σ (z − μ)²/var(μ) by Gauss–Newton with
the variance taken from the current model (iteratively reweighted), i.e. it solves the score
equations of the Gaussian likelihood without the small term from the variance's own dependence on
the parameters (smaller by ~1/signal; the Cramér–Rao bound of :mod:`dropwatch_plugins.sim.crlb`
drops the same term). Weights from the model, not the data, keep the estimating equations unbiased.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

MIN_SIGMA_PX = 0.05  # narrower blurs are not resolved by the pixel grid (the simulator skips them)
KERNEL_REACH_SIGMA = 4.0  # the sampled Gaussian reaches this many σ (cv2.GaussianBlur's, float)
SWEEP_STEPS = 2  # the sweep is summed at this many positions at least (see sweep_offsets)
SWEEP_STEP_PX = 0.5  # … and at steps of at most this (the simulator's rule): more for a long one
START_SWEEP_PX = 0.75  # the sweep's start, a typical one
SWEEP_MAX_SIGMA_PX = 1.5  # the sweep is fitted only for a blur up to this (see fit_disk)
MAX_HALVINGS = 12  # step halvings before a Gauss–Newton iteration gives up
BOX_MIN = 1e-3  # the pixel square's projection on an edge normal, floored (axis-aligned edges)
EDGE_REACH_PX = 0.5 * math.sqrt(2.0) + 1e-9  # a pixel farther from the edge is wholly in or out
N_SHAPE = 5  # the shape parameters x0, y0, R, σ, ℓ² come first; then A and L


@dataclass(frozen=True)
class DiskFit:
    """A fitted disk, in the window's pixel coordinates; ``converged`` False with the reason in
    ``message`` when the iterations ran out or no step lowered the cost."""

    x_px: float
    y_px: float
    radius_px: float
    sigma_px: float  # the Gaussian blur of the edge
    sweep_px: float  # the length the disk was swept along the columns during the flash
    contrast: float  # A: the droplet's relative contrast
    level_grey: float  # L: the light above the black level at the reference pixel
    converged: bool
    evaluations: int
    message: str = ""
    # Standard error of each centre coordinate (RMS of the two) from the inverse Fisher matrix,
    # the unknown gain taken from the residuals (reduced χ²): NaN unless converged.
    sigma_centre_px: float = float("nan")


def pixel_coverage(d_px: np.ndarray, a: np.ndarray, b: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Fraction of each pixel's square inside a straight edge at signed distance ``d_px`` from its
    centre (positive: the centre is outside), and its derivative by ``d_px``.

    ``a = |cos θ|``, ``b = |sin θ|`` of the edge normal: the square projected on the normal is the
    sum of two uniform widths ``a`` and ``b`` (a trapezoid), whose distribution function is a
    second difference of the ramp ``max(t, 0)²/2``. The disk's curvature (R ≫ 1 px) is ignored.
    """
    a = np.maximum(a, BOX_MIN)
    b = np.maximum(b, BOX_MIN)
    p, q = 0.5 * (a + b), 0.5 * (a - b)
    t = -np.asarray(d_px, dtype=np.float64)
    cov = np.zeros_like(t)
    slope = np.zeros_like(t)
    for off, sign in ((p, 1.0), (q, -1.0), (-q, -1.0), (-p, 1.0)):  # four terms, not pixels
        r = np.maximum(t + off, 0.0)
        cov += sign * 0.5 * r * r
        slope -= sign * r
    inv = 1.0 / (a * b)
    return np.clip(cov * inv, 0.0, 1.0), slope * inv


def gaussian_kernel(sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The normalised Gaussian of ``sigma_px`` sampled at integer offsets out to
    :data:`KERNEL_REACH_SIGMA` σ, and its derivative by σ (both 1-D, float64)."""
    s = max(float(sigma_px), MIN_SIGMA_PX)
    r = max(1, int(math.ceil(KERNEL_REACH_SIGMA * s)))
    i2 = np.arange(-r, r + 1, dtype=np.float64) ** 2
    k = np.exp(-0.5 * i2 / (s * s))
    k /= k.sum()
    dk = k * (i2 - float((k * i2).sum())) / s**3
    return k, dk


def sweep_offsets(steps: int) -> np.ndarray:
    """Where along the sweep the disk is summed, as fractions of its length: the midpoints of
    ``steps`` equal steps (the midpoint rule for the flash's uniform sweep). The count is held
    through a fit, so that the model stays smooth in ``ℓ``: one that grew with ``ℓ`` would jump,
    and stall the fit where ``ℓ`` is barely determined."""
    n = max(1, int(steps))
    return (np.arange(n) + 0.5) / n - 0.5


def sweep_steps(sweep_px: float) -> int:
    """Steps of at most :data:`SWEEP_STEP_PX` over a sweep of ``sweep_px`` (at least
    :data:`SWEEP_STEPS`): the simulator's own rule, and fine enough for any edge."""
    return max(SWEEP_STEPS, int(math.ceil(max(float(sweep_px), 0.0) / SWEEP_STEP_PX - 1e-9)))


def disk_image(shape: tuple[int, int], x0: float, y0: float, radius_px: float, sigma_px: float,
               sweep_px: float, with_derivatives: bool = True,
               steps: int | None = None) -> list[np.ndarray]:
    """``D`` over an array of ``shape`` (pixel centres at integer coordinates) and, if asked, its
    derivatives by ``x0``, ``y0``, ``radius_px``, ``sigma_px`` and ``sweep_px``: a list of 1 or 6
    arrays. The sweep is summed in ``steps`` steps (default :func:`sweep_steps`).

    The coverage is computed on the array padded by the kernel's reach, so the blur sees the
    whole disk however close the array's border is (a border-clipped view is a crop of the same
    image). The blur is linear, so the sweep's positions are summed before it."""
    k, dk = gaussian_kernel(sigma_px)
    r = (k.size - 1) // 2
    h, w = shape
    xs = np.arange(-r, w + r, dtype=np.float64)[None, :] - x0
    offsets = sweep_offsets(sweep_steps(sweep_px) if steps is None else steps)
    parts = np.zeros((5 if with_derivatives else 1, h + 2 * r, w + 2 * r))
    for f in offsets:  # a loop over the sweep's positions (one or a few), not pixels
        ys = np.arange(-r, h + r, dtype=np.float64)[:, None] - (y0 + f * sweep_px)
        rho = np.sqrt(xs * xs + ys * ys)
        d = rho - radius_px
        # Only pixels the edge crosses (|d| < half the square's diagonal) are partly covered;
        # the rest are wholly in or out, with no derivative.
        ring = np.abs(d) < EDGE_REACH_PX
        parts[0] += d <= -EDGE_REACH_PX
        iy, ix = np.nonzero(ring)
        ex, ey = xs[0, ix], ys[iy, 0]
        safe = np.maximum(rho[iy, ix], 1e-9)
        cov, slope = pixel_coverage(d[iy, ix], np.abs(ex) / safe, np.abs(ey) / safe)
        parts[0][iy, ix] += cov
        if with_derivatives:
            # d = ρ − R: ∂d/∂x0 = −(x − x0)/ρ, ∂d/∂R = −1 (the normal's angle moves too,
            # negligibly: left out, which slows the iterations a little but moves no solution)
            dy = -slope * ey / safe
            parts[1][iy, ix] -= slope * ex / safe
            parts[2][iy, ix] += dy
            parts[3][iy, ix] -= slope
            parts[4][iy, ix] += f * dy
    parts /= offsets.size
    crop = (slice(r, r + h), slice(r, r + w))

    def blur(image, kx=k, ky=k):
        return cv2.sepFilter2D(image, cv2.CV_64F, kx, ky,
                               borderType=cv2.BORDER_CONSTANT)[crop]

    out = [blur(parts[0])]
    if with_derivatives:
        out += [blur(parts[1]), blur(parts[2]), blur(parts[3]),
                blur(parts[0], dk, k) + blur(parts[0], k, dk), blur(parts[4])]
    return out


def fit_disk(values: np.ndarray, use: np.ndarray, shading: np.ndarray,
             start: tuple[float, float, float, float], *, black_grey: float = 0.0,
             floor_grey: float = 5.0, tolerance_px: float = 1e-4,
             max_evaluations: int = 50) -> DiskFit:
    """Maximum-likelihood disk (see the module's docstring) fitted to the raw grey levels
    ``values`` where ``use`` is true; ``shading`` is S over the same array (1 at the reference).

    ``start = (x0, y0, R, σ)`` in the array's pixel coordinates; the sweep starts at
    :data:`START_SWEEP_PX` (and is held at none for a start σ beyond :data:`SWEEP_MAX_SIGMA_PX`),
    the level and contrast at their weighted least-squares values for that disk. Converged when
    a full Gauss–Newton step moves the centre by less than ``tolerance_px``; a sweep found too
    long for its steps is fitted again with more. At most ``max_evaluations`` model evaluations.
    """
    z = np.asarray(values, dtype=np.float64)[use] - black_grey
    sh = np.asarray(shading, dtype=np.float64)[use]
    floor = max(float(floor_grey), 1e-6)

    def var_of(signal):  # the noise variance up to the camera's gain
        return np.maximum(signal, 0.0) + floor

    def disk(q, derivatives, steps):
        # The sweep is fitted as ℓ²: D is even in ℓ, so its derivative by ℓ vanishes at ℓ = 0,
        # where Gauss–Newton would stall; by ℓ² it is finite. The length is floored at a hair's
        # breadth so that the derivative keeps its limit, (∂D/∂ℓ)/2ℓ, at ℓ = 0.
        sweep = max(math.sqrt(max(q[4], 0.0)), 1e-3)
        parts = [part[use] for part in disk_image(use.shape, *q[:4], sweep, derivatives, steps)]
        if derivatives:
            parts[5] = parts[5] / (2.0 * sweep)
        return parts

    def evaluate(q, steps, parts=None):
        """Weights, residuals and Jacobian at ``q`` (from the disk's ``parts`` if given)."""
        d, *dd = disk(q, True, steps) if parts is None else parts
        base = q[N_SHAPE + 1] * sh
        amp = q[N_SHAPE]
        mu = base * (1.0 + amp * d)
        wq = 1.0 / var_of(mu)  # weights from the model, not the data: unbiased score equations
        jq = np.stack([base * amp * x for x in dd] + [base * d, sh * (1.0 + amp * d)], axis=1)
        return wq, z - mu, jq

    # A sweep of ≲1 px hardly changes a blurred edge (it adds ~ℓ²/16 to σ² along the columns):
    # there the pixels cannot tell it, and left free it would only wander; it is held at none.
    fit_sweep = float(start[3]) <= SWEEP_MAX_SIGMA_PX
    # A disk larger than its window, or an edge blurred over more than a quarter of it, cannot be
    # told from the background: bounded there, a window with no edge ends the fit instead of
    # growing the blur's kernel without end (gigabytes, and minutes).
    side = float(min(use.shape))
    upper = np.array([np.inf, np.inf, float(np.hypot(*use.shape)) / 2, side / 4,
                      float(max(use.shape)) ** 2, np.inf, np.inf])
    shape0 = np.array([*(float(v) for v in start), START_SWEEP_PX**2 if fit_sweep else 0.0])
    held = np.zeros(N_SHAPE + 2, bool)
    held[4] = not fit_sweep
    steps = SWEEP_STEPS
    parts0 = disk(shape0, True, steps)  # the derivatives too: the first iteration starts here
    # Level and contrast for the start disk: linear, weighted by the data's own noise estimate.
    w = 1.0 / var_of(z)
    basis = np.stack([sh, sh * parts0[0]], axis=1)
    level, lc = np.linalg.solve((basis * w[:, None]).T @ basis + 1e-12 * np.eye(2),
                                (basis * w[:, None]).T @ z)
    p = np.array([*shape0, lc / level, level])
    evaluations = 1
    if not (np.isfinite(level) and level > 0):
        return _result(p, False, evaluations, "no light under the droplet (level ≤ 0)")
    state = evaluate(p, steps, parts0)
    while True:  # Gauss–Newton iterations
        w, res, jac = state
        jw = jac * w[:, None]
        hess = jw.T @ jac
        cost = float((w * res * res).sum())
        step = _bounded_step(p, hess, jw.T @ res, held, upper)
        if float(np.abs(step[:2]).max()) < tolerance_px:
            # The centre is at the optimum to well within its noise; the other parameters are
            # even about the centre, so their last digits cannot move it (and rounding could
            # fail a line search this close).
            p = _bounded(p + step, upper)
            if p[3] >= upper[3] or p[2] >= upper[2]:
                return _result(p, False, evaluations, "no edge in the window: the disk's blur or "
                               "radius grew to the bound its window sets")
            needed = sweep_steps(math.sqrt(p[4]))
            if needed <= steps:
                return _converged(p, evaluations, cost, hess, z.size, held)
            steps = needed  # a long sweep: again with steps of at most SWEEP_STEP_PX
            state = evaluate(p, steps)
            evaluations += 1
            continue
        frac = 1.0
        for _ in range(MAX_HALVINGS):  # halve the step until the cost (at these weights) drops
            if evaluations >= max_evaluations:
                return _result(p, False, evaluations,
                               f"no convergence after {max_evaluations} model evaluations")
            trial = _bounded(p + frac * step, upper)
            if trial[2] > 0 and np.all(np.isfinite(trial)):
                # with the derivatives: an accepted trial (nearly every one) is the next point
                trial_state = evaluate(trial, steps)
                evaluations += 1
                if float((w * trial_state[1] ** 2).sum()) <= cost * (1.0 + 1e-12):
                    break
            frac *= 0.5
        else:
            return _result(p, False, evaluations, "no step lowers the cost")
        p, state = trial, trial_state


LOWER = np.array([-np.inf, -np.inf, 0.0, MIN_SIGMA_PX, 0.0, -np.inf, -np.inf])  # bounds of p


def _bounded(p: np.ndarray, upper: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(p, LOWER), upper)


def _bounded_step(p: np.ndarray, hess: np.ndarray, grad: np.ndarray, held: np.ndarray,
                  upper: np.ndarray) -> np.ndarray:
    """The Gauss–Newton step of the parameters not ``held``, with one that sits on a bound and
    would step past it held there too (a projected step would bounce off the bound: the data may
    want a 'negative' sweep). Jacobi-scaled normal equations with a whisker of damping, for a σ
    or sweep the pixels cannot resolve."""
    free = ~held
    for _ in range(2):  # the full step, then at most once more with the stuck ones held
        h, g = hess[np.ix_(free, free)], grad[free]
        norm = np.sqrt(np.maximum(np.diag(h), 1e-300))
        step = np.zeros(p.size)
        step[free] = np.linalg.solve(h / np.outer(norm, norm) + 1e-9 * np.eye(h.shape[0]),
                                     g / norm) / norm
        stuck = free & (((p <= LOWER) & (step < 0)) | ((p >= upper) & (step > 0)))
        if not stuck.any():
            break
        free &= ~stuck
    return step


def _converged(p: np.ndarray, evaluations: int, cost: float, hess: np.ndarray, n_pixels: int,
               held: np.ndarray) -> DiskFit:
    """The result, with the centre's standard error: var = gain·(signal + floor), the gain
    being the reduced χ² of the fit at unit gain, and the covariance the inverse of the Fisher
    matrix of the parameters fitted."""
    free = ~held
    gain = cost / max(n_pixels - int(free.sum()), 1)
    cov = np.linalg.pinv(hess[np.ix_(free, free)])  # x0, y0 are the first two free ones
    sigma = float(np.sqrt(max(gain * 0.5 * (cov[0, 0] + cov[1, 1]), 0.0)))
    return _result(p, True, evaluations, sigma_centre_px=sigma)


def _result(p: np.ndarray, converged: bool, evaluations: int, message: str = "",
            sigma_centre_px: float = float("nan")) -> DiskFit:
    x, y, radius, sigma, sweep2, contrast, level = (float(v) for v in p)
    return DiskFit(x, y, radius, sigma, math.sqrt(max(sweep2, 0.0)), contrast, level, converged,
                   evaluations, message, sigma_centre_px)

"""The blurred, pixel-integrated ellipse that :mod:`dropwatch.sizing.silhouette_fit` fits, with its
analytic Jacobian.

Coverage of pixel (row y, column x) by the axis-aligned ellipse of centre (u0, v0) and
semi-axes a (along u), b (along v), blurred by a Gaussian σ and averaged over the pixel: chords
at heights v0 + b·sin θ on a midpoint grid in θ (smooth at the poles), each blurred across in
closed form (the mean of Φ over a pixel is a difference of ∫Φ = zΦ(z) + φ(z) at its edges),
each spread down the rows by the Gaussian's mass in each row (a difference of Φ at the row's
edges). Every term is a Gaussian CDF or its integral at the pixels' edges, so the derivatives
are the same functions one order down (φ, Φ) and cost almost nothing beside the model: the fit
gets an exact Jacobian instead of seven more model evaluations per iteration. Evaluating at
the edges (one more than the pixels) rather than at each pixel's two edges halves the special
function calls.
"""

from __future__ import annotations

import math

import numpy as np

SIGMA_MIN_PX = 0.02  # the fit's floor for σ: a sharp edge is still integrated over the pixel
NODES_PER_PX = 2  # quadrature nodes over the ellipse's height, per pixel of height
MIN_NODES = 16
_SQRT_2PI = math.sqrt(2 * math.pi)


def n_nodes(b: float, sigma: float) -> int:
    """Nodes over the height: NODES_PER_PX per px of height, or a spacing of σ at the equator
    when that is coarser. The sum
    converges exponentially once the spacing is under the blur (a spacing of σ is within 1e-8
    of the exact coverage, measured at b = 10 and 30 px), so a blurred droplet needs far fewer
    nodes than a sharp one."""
    spacing = max(math.pi / (2 * NODES_PER_PX), float(sigma))  # at the equator, px
    return max(MIN_NODES, int(math.ceil(math.pi * b / spacing)))


def blurred_ellipse(xx: np.ndarray, yy: np.ndarray, u0: float, v0: float, a: float, b: float,
                    sigma: float) -> np.ndarray:
    """Coverage (0…1) of pixel rows ``yy`` × columns ``xx`` (unit-spaced, increasing) by the
    blurred, pixel-averaged ellipse (see the module's docstring)."""
    return ellipse_and_jacobian(xx, yy, u0, v0, a, b, sigma, jacobian=False)[0]


def ellipse_and_jacobian(xx, yy, u0, v0, a, b, sigma, jacobian=True, nodes=None):
    """The coverage (rows × columns) and, with ``jacobian``, its derivatives with respect to
    (u0, v0, a, b, σ), a (5, rows, columns) array (else None). ``nodes`` fixes the quadrature
    (a fit keeps it constant: a node count that jumps with b or σ makes the model jump)."""
    from scipy.special import ndtr

    sigma = max(float(sigma), SIGMA_MIN_PX)
    n = int(nodes) if nodes else n_nodes(b, sigma)
    theta = (np.arange(n) + 0.5) * (math.pi / n) - math.pi / 2
    sin, cos = np.sin(theta), np.cos(theta)
    half = a * cos
    weight = b * cos * (math.pi / n)
    x_edges = np.append(xx - 0.5, xx[-1] + 0.5)
    y_edges = np.append(yy - 0.5, yy[-1] + 0.5)
    # Across: the chord [u0 - half, u0 + half] blurred and averaged over each pixel column.
    zl = (x_edges[None, :] - u0 + half[:, None]) / sigma  # from the chord's left end
    zr = (x_edges[None, :] - u0 - half[:, None]) / sigma  # from its right end
    cl, cr = ndtr(zl), ndtr(zr)
    pl, pr = np.exp(-0.5 * zl * zl) / _SQRT_2PI, np.exp(-0.5 * zr * zr) / _SQRT_2PI
    across = sigma * np.diff(zl * cl + pl - zr * cr - pr, axis=1)
    # Along: the part of each node's line that the Gaussian puts into each pixel row.
    zd = (y_edges[:, None] - (v0 + b * sin)[None, :]) / sigma
    cd = ndtr(zd)
    along = np.diff(cd, axis=0)
    left = along * weight[None, :]
    model = left @ across
    if not jacobian:
        return model, None
    pd = np.exp(-0.5 * zd * zd) / _SQRT_2PI
    d_along_dv = -np.diff(pd, axis=0) / sigma  # d along / d (the node's height)
    d_along_ds = -np.diff(pd * zd, axis=0) / sigma
    dcl, dcr = np.diff(cl, axis=1), np.diff(cr, axis=1)
    d_across_du = dcr - dcl
    d_across_dhalf = dcl + dcr
    d_across_ds = np.diff(pl - pr, axis=1)
    sw = across.shape[1]
    right = left @ np.hstack([d_across_du, d_across_ds])
    down = np.vstack([d_along_dv * weight, d_along_dv * (weight * sin)
                      + along * (cos * (math.pi / n)), d_along_ds * weight]) @ across
    sh = model.shape[0]
    jac = np.empty((5,) + model.shape)
    jac[0] = right[:, :sw]
    jac[1] = down[:sh]
    jac[2] = (left * cos) @ d_across_dhalf
    jac[3] = down[sh:2 * sh]
    jac[4] = down[2 * sh:] + right[:, sw:]
    return model, jac


def fit_bounded(fun_jac, x0, lo, hi, xtol=1e-6, ftol=1e-6, max_iter=60):
    """Levenberg–Marquardt on the normal equations, for the few parameters of a silhouette,
    within bounds (a parameter at a bound that the gradient pushes out of is held there).
    ``fun_jac(x)`` gives (residuals, Jacobian). scipy's least_squares spends most of its time
    on an SVD of the m × 7 Jacobian and its scaling at every step; with 7 parameters, JᵀJ is
    7 × 7 and each step costs one product. Returns (x, converged, evaluations)."""
    x = np.clip(np.asarray(x0, dtype=np.float64), lo, hi)
    r, jac = fun_jac(x)
    cost = float(r @ r)
    lam, evals = 1e-3, 1
    for _ in range(max_iter):
        g = jac.T @ r
        a = jac.T @ jac
        free = ~(((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0)))
        af, gf = a[np.ix_(free, free)], g[free]
        diag = np.maximum(np.diag(af), 1e-12 * max(float(np.diag(af).max()), 1e-300))
        while True:
            try:
                step_f = np.linalg.solve(af + lam * np.diag(diag), -gf)
            except np.linalg.LinAlgError:
                step_f = None
            if step_f is not None and np.all(np.isfinite(step_f)):
                step = np.zeros_like(x)
                step[free] = step_f
                xn = np.clip(x + step, lo, hi)
                rn, jn = fun_jac(xn)
                evals += 1
                cn = float(rn @ rn)
                if np.isfinite(cn) and cn <= cost:
                    break
            lam *= 4.0
            if lam > 1e12:
                return x, True, evals  # no step lowers the cost: at the minimum
        dx, dcost = xn - x, cost - cn
        x, r, jac, cost = xn, rn, jn, cn
        lam = max(lam / 3.0, 1e-9)
        if np.all(np.abs(dx) <= xtol * (xtol + np.abs(x))) or dcost <= ftol * cost:
            return x, True, evals
    return x, False, evals

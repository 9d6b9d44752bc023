"""A satellite seen in one view only: placed on the main droplet's trajectory by its own view's
ray, for the defocused view often shows a satellite close behind the droplet merged with the
droplet's blurred blob, where the sharp view still separates them.

The ray is the view's back-projection of the blob's (undistorted) centre: through the view's
camera centre (the right null vector of its projection) and the pseudo-inverse's point; the
satellite is the ray's point nearest the trajectory line (the trajectory's direction through
the main droplet), and the two lines' distance says how far off the trajectory the blob is.
"""

from __future__ import annotations

import numpy as np

from dropwatch.geometry.droplet_size import camera_centre_h


def ray_point_nearest_line(P, uv_ideal_px, point_um, direction) -> tuple[np.ndarray, float]:
    """The point (µm) of the ray of ``P`` through the ideal pixel ``uv_ideal_px`` nearest the
    line through ``point_um`` along ``direction``, and the distance between the two lines (µm).
    Raises ValueError for an affine view or a ray parallel to the line."""
    P = np.asarray(P, float)
    centre = camera_centre_h(P)
    if abs(centre[3]) < 1e-12 * np.linalg.norm(centre[:3]):
        raise ValueError("the view is affine: its rays have no centre")
    c = centre[:3] / centre[3]
    x = np.linalg.pinv(P) @ np.array([uv_ideal_px[0], uv_ideal_px[1], 1.0])
    # pinv(P)·x is on the ray, unless it is the centre itself; move along the null vector if so
    x = x if abs(x[3]) > 1e-12 * np.linalg.norm(x[:3]) else x + centre
    d = x[:3] / x[3] - c
    q, e = np.asarray(point_um, float), np.asarray(direction, float)
    e = e / np.linalg.norm(e)
    d = d / np.linalg.norm(d)
    w = c - q
    b = float(d @ e)
    denom = 1.0 - b * b
    if denom < 1e-9:
        raise ValueError("the ray runs along the trajectory")
    s = (b * float(w @ e) - float(w @ d)) / denom
    t = (float(w @ e) - b * float(w @ d)) / denom
    on_ray, on_line = c + s * d, q + t * e
    return on_ray, float(np.linalg.norm(on_ray - on_line))

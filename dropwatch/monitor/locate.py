"""From a frame to a located droplet: detection guarded against plugin faults, then Eq. 10.

Pure apart from calling the detector plugin; shared by the live loop and the offline commands.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from dropwatch.types import (DetectStatus, Droplet, DropletStatus, Frame, Polarity, ViewRect,
                             ViewResult)


def detect_views(detector, image: np.ndarray, views: Sequence[ViewRect],
                 polarity: Polarity) -> list[ViewResult]:
    """The detector's results, one per view; an exception or a malformed answer becomes an
    ``error`` result per view instead of stopping the caller."""
    try:
        results = list(detector.detect(image, views, polarity))
    except Exception as exc:  # a detector fault is one frame's problem, not the run's
        message = f"{type(exc).__name__}: {exc}"
        return [ViewResult(v.name, DetectStatus.ERROR, message=message) for v in views]
    if len(results) != len(views) or not all(isinstance(r, ViewResult) for r in results):
        return [ViewResult(v.name, DetectStatus.ERROR,
                           message=f"detector returned {len(results)} results for "
                                   f"{len(views)} views") for v in views]
    return results


def droplet_status(results: Sequence[ViewResult]) -> DropletStatus:
    if all(r.status is DetectStatus.NONE for r in results):
        return DropletStatus.MISSING
    if all(r.ok for r in results):
        return DropletStatus.OK
    return DropletStatus.UNDETECTED


def locate(results: Sequence[ViewResult], pair, *, cycle: int, frame: Frame,
           search: str = "full") -> Droplet:
    """Triangulate the droplet of one frame from its two view results (``real``, ``mirror``)
    through the calibration's pair (:meth:`dropwatch.geometry.calibration.Calibration.pair`);
    ``search`` says where it was looked for (:class:`dropwatch.monitor.tracking.Search`)."""
    status = droplet_status(results)
    base = dict(cycle=cycle, frame_index=frame.index, t_s=frame.t_s, delay_us=frame.delay_us,
                views=tuple(results), search=search)
    if status is not DropletStatus.OK:
        return Droplet(status=status, **base)
    by_view = {r.view: r for r in results}
    real, mirror = by_view["real"], by_view["mirror"]
    x, y, z, residual = pair.triangulate_one(real.u_px, real.v_px, mirror.u_px, mirror.v_px)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
            and math.isfinite(residual)):  # the solver's NaN: degenerate or non-finite input
        return Droplet(status=DropletStatus.UNLOCATED, **base)
    return Droplet(status=status, x_um=x, y_um=y, z_um=z, residual_px=residual, **base)


def unlocated_reason(droplet: Droplet) -> str:
    """Why an ``unlocated`` droplet has no position, naming its centroids."""
    where = ", ".join(f"{r.view} ({r.u_px:g}, {r.v_px:g}) px" for r in droplet.views)
    return f"the centroids {where} triangulate to no finite position"

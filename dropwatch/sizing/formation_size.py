"""A droplet's size beside its satellites: the silhouette refuses a window with a second blob in
it (a satellite 32 px behind a 24 px droplet is inside the 96 px window), so the size is taken
again from the frame with every other blob of each view painted over with that view's fitted
background, out to each blob's blur reach.

The paint is the background model itself, without noise: a window's noise (from its border
ring) is then a little low where the ring crosses a painted blob, and so is the size's standard
error; the size itself is the droplet's alone.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dropwatch.sizing.fitted_size import droplet_size
from dropwatch.sizing.formation import view_blobs
from dropwatch.sizing.silhouette_fit import SilhouetteStatus
from dropwatch.types import Polarity, ViewRect, ViewResult


def blocked_by_blobs(size) -> bool:
    """Whether ``size`` failed only because a silhouette window held several blobs."""
    sils = getattr(size, "silhouettes", None) or {}
    states = [s.status for s in sils.values()]
    return (not size.ok and SilhouetteStatus.SEVERAL in states
            and all(s in (SilhouetteStatus.SEVERAL, SilhouetteStatus.OK) for s in states))


def without_other_blobs(image: np.ndarray, views: Sequence[ViewRect],
                        results: Sequence[ViewResult], polarity: Polarity) -> np.ndarray:
    """A copy of ``image`` with every blob but each view's main droplet (the one at its
    detection) painted over with the view's background, as far as each blob's reach."""
    out = np.array(image, copy=True)
    by_view = {r.view: r for r in results}
    for rect in views:
        result = by_view.get(rect.name)
        if result is None or not result.ok:
            continue
        vb, _ = view_blobs(image, rect, result, polarity)
        if vb is None or vb.owner is None:
            continue
        main = vb.label_at(result.u_px, result.v_px)
        paint = (vb.owner > 0) & (vb.owner != main)
        if not paint.any():
            continue
        rows, cols = rect.slices()
        patch = out[rows, cols]
        level = vb.background[paint]
        if out.dtype.kind in "ui":
            info = np.iinfo(out.dtype)
            level = np.clip(np.rint(level), info.min, info.max)
        patch[paint] = level.astype(out.dtype)
    return out


def size_beside_satellites(image, views, results, polarity, cal, position_um, size=None):
    """:func:`droplet_size`, taken again without the other blobs when the first try
    (``size``, or one made here) was refused for several blobs in a window."""
    if size is None:
        size = droplet_size(image, views, results, polarity, cal, position_um)
    if not blocked_by_blobs(size):
        return size
    clean = without_other_blobs(image, views, results, polarity)
    return droplet_size(clean, views, results, polarity, cal, position_um)

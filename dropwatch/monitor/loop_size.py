"""Each located droplet's size in the monitoring loop: the ``monitor.size`` switch, and a sizer
that can fail on a frame without costing the droplet, its record or the loop.

The loop hands :meth:`LoopSizer.sized` every located droplet of the cycles it sizes (every
``every_n``-th); the droplet comes back with ``diameter_um``, ``volume_pl`` and
``volume_se_pl`` set, or NaN and ``size_why`` saying why. The sizer itself
(:class:`dropwatch.sizing.droplet_sizer.DropletSizer`) never raises for a frame; an
exception that escapes it anyway (a bug) is caught here and becomes that droplet's ``size_why``.
"""

from __future__ import annotations

import logging
from typing import Sequence

import numpy as np

from dropwatch.config import SizeSection
from dropwatch.sizing.droplet_sizer import DropletSizer
from dropwatch.types import Droplet, DropletStatus, ViewRect, ViewResult

log = logging.getLogger(__name__)


class LoopSizer:
    """The loop's sizing: ``sizer`` (anything with DropletSizer's ``size``) on the droplets
    of every ``section.every_n``-th cycle."""

    def __init__(self, section: SizeSection, sizer) -> None:
        self.every_n = section.every_n
        self.sizer = sizer
        self._logged: set[str] = set()  # exception types already logged with a traceback

    @classmethod
    def for_rig(cls, section: SizeSection, polarity, calibration) -> "LoopSizer | None":
        """The sizer of a rig (None when ``monitor.size.enabled`` is false)."""
        if not section.enabled:
            return None
        return cls(section, DropletSizer(polarity, calibration))

    def due(self, cycle: int) -> bool:
        return cycle % self.every_n == 0

    def sized(self, droplet: Droplet, image: np.ndarray, views: Sequence[ViewRect],
              results: Sequence[ViewResult]) -> Droplet:
        """``droplet``, just located and not yet shared, with its size set; unchanged when it
        is not located."""
        if droplet.status is not DropletStatus.OK:
            return droplet
        try:  # the position as a tuple: the sizer reads three floats, an array costs more
            size = self.sizer.size(image, views, results,
                                   (droplet.x_um, droplet.y_um, droplet.z_um))
            why, d, v, se = size.why, size.diameter_um, size.volume_pl, size.volume_se_pl
        except Exception as exc:  # a sizer's bug costs this droplet's size, never the loop
            name = type(exc).__name__
            if name not in self._logged:
                self._logged.add(name)
                log.exception("droplet size failed at cycle %d", droplet.cycle)
            why, d, v, se = f"size: {name}: {exc}", np.nan, np.nan, np.nan
        if not why and not (v == v and v > 0):  # never a number that is not a volume
            why, d, v, se = f"size: no volume ({v!r})", np.nan, np.nan, np.nan
        # Set in place, in one write (as ViewResult sets its fields): the droplet is the loop's
        # own, just made by locate and seen by no one yet, and dataclasses.replace would cost
        # half as much as the fast sizer itself (64 µs against 126 µs, measured here).
        droplet.__dict__.update(diameter_um=float(d), volume_pl=float(v),
                                volume_se_pl=float(se), size_why=why)
        return droplet

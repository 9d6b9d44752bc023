"""Tracking mode: look for each strobe delay's droplet in a small window around where the last
droplet at that delay was seen, instead of in the whole view.

A droplet at a fixed delay lands within a fraction of a pixel of the last one (its jitter is
≪ 1 px), so a window a few droplet diameters wide holds it; the detector is the same one, given
the windows as its views. When a window misses (the droplet moved, or is cut by the window's
edge), the loop searches the full views again and says so in the record. Pure apart from the
tracker's memory of the last centroids.
"""

from __future__ import annotations

import enum
from typing import Mapping, Sequence

from dropwatch.types import DetectStatus, ViewRect, ViewResult


class Search(str, enum.Enum):
    """Where a droplet was looked for: what the record's ``search`` column says."""

    FULL = "full"  # the whole views: no track yet (first frame, tracking off)
    WINDOW = "window"  # the tracking windows, and the droplet was found in both
    MISSED = "full_after_miss"  # a window missed; the whole views were searched again


def window_views(centres_px: Mapping[str, tuple[float, float]], views: Sequence[ViewRect],
                 size_px: int) -> tuple[ViewRect, ...]:
    """A ``size_px`` square per view, centred on that view's last centroid and kept inside the
    view (a view smaller than the window is used whole); views without a centroid are used
    whole."""
    out = []
    for v in views:
        c = centres_px.get(v.name)
        if c is None:
            out.append(v)
            continue
        w, h = min(size_px, v.w_px), min(size_px, v.h_px)
        x = min(max(int(round(c[0])) - w // 2, v.x_px), v.x_px + v.w_px - w)
        y = min(max(int(round(c[1])) - h // 2, v.y_px), v.y_px + v.h_px - h)
        out.append(ViewRect(v.name, x, y, w, h))
    return tuple(out)


class Tracker:
    """The last centroids per strobe delay, and the windows they give for the next frame.

    A droplet at a fixed delay stays within a pixel, so its windows rarely move: they are made
    again only when a centroid's rounded pixel changes (or the views do), and the same windows
    object is handed out meanwhile (a detector may key its cached geometry on it)."""

    def __init__(self, window_px: int) -> None:
        self.window_px = int(window_px)
        # per delay: [the last results, their centroids' rounded pixels, views, windows made
        # for them]
        self._tracks: dict[float, list] = {}

    def windows(self, delay_us: float, views: Sequence[ViewRect]) -> tuple[ViewRect, ...] | None:
        """Windows for the next frame at ``delay_us``, or None when there is no track."""
        track = self._tracks.get(delay_us)
        if track is None:
            return None
        if track[3] is None or track[2] is not views:
            centres = {r.view: (r.u_px, r.v_px) for r in track[0]}
            track[2], track[3] = views, window_views(centres, views, self.window_px)
        return track[3]

    def update(self, delay_us: float, results: Sequence[ViewResult]) -> bool:
        """Keep the centroids of a frame found in every view and say True; any other frame
        ends the track (the next one at this delay searches the full views): False."""
        ok = DetectStatus.OK
        pixels = []
        for r in results:  # a plain loop: this runs for every frame
            if r.status is not ok:
                self._tracks.pop(delay_us, None)
                return False
            pixels.append((round(r.u_px), round(r.v_px)))
        if not pixels:
            self._tracks.pop(delay_us, None)
            return False
        track = self._tracks.get(delay_us)
        if track is not None and track[1] == pixels:
            track[0] = results  # the same windows
        else:
            self._tracks[delay_us] = [results, pixels, None, None]
        return True

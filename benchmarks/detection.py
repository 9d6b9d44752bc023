"""Detection of both views of a 640×480 frame, every method on the same frames, interleaved.

Entries (each one call per frame, timed alone):

- ``memory_floor``: ``cv2.sumElems`` of the whole frame — one plain read of every pixel, the
  least any method that looks at the full frame can cost;
- ``paper_plain``: the paper's method written plainly with OpenCV over each full view:
  Gaussian filter, threshold at 50 % between the background and the droplet's level, centroid
  of the cut by ``cv2.moments`` (:func:`paper_plain`; the baseline, not product code);
- ``hough``: ``cv2.HoughCircles`` on each full view, the strongest circle (:func:`hough`);
- ``paper_detector``: our ``paper`` plugin on the full views;
- ``cold``: the ``fast`` plugin on the full views;
- ``tracking_detect``: ``fast`` on two ``WINDOW_PX`` windows around the previous centroids of the
  frame's strobe delay (a frame whose windows lose the droplet is detected cold, within the
  same timed call, and counted);
- ``tracking_uncached``: ``tracking`` on frames not in the core's L2 cache (fresh from memory,
  as a zero-copy capture gives them); every other entry gets each frame just captured (read
  whole, untimed, right before the call: the camera plugins write the frames they return);
- ``tracking``: ``tracking_detect`` plus the triangulation of its centroids through
  ``cal.pair().triangulate_one`` — tracking-mode detection and location of one droplet, as
  the loop runs them.

Until ``fast`` is installed, ``cold`` and ``tracking*`` use ``paper`` and say so in their label.
Every entry's centroids are checked against the frames' exact centres: a fast but wrong method
shows in ``max_error_px`` / ``found``.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import cv2
import numpy as np

from dropwatch.monitor.tracking import Tracker as CoreTracker
from dropwatch.types import Polarity, ViewRect, ViewResult

from . import timing
from .frames import FAST, WINDOW_PX, Bench, fast_or_paper, make_detector

NAN2 = (math.nan, math.nan)

# --- the baselines, written plainly ------------------------------------------------------------

PLAIN_SIGMA_PX = 1.5
PLAIN_MARGIN_PX = 8  # the second cut's region: the first cut's box grown by this


def paper_plain(image: np.ndarray, views: Sequence[ViewRect], dark: bool = True
                ) -> list[tuple[float, float]]:
    """The paper's detector (§2.2.1), plainly: per view, Gaussian filter; a first cut halfway
    between the view's mean level (the background) and its extreme finds the blobs' outlines;
    the droplet is the largest one not touching the top edge (that one is the nozzle); a second
    cut halfway between the background and the droplet's own extreme, over the droplet's box
    grown by a margin, and the centroid of that cut by ``cv2.moments``. Full-frame (u, v) per
    view, NaN if none."""
    out = []
    mode = cv2.THRESH_BINARY_INV if dark else cv2.THRESH_BINARY
    for view in views:
        crop = image[view.slices()]
        blur = cv2.GaussianBlur(crop, (0, 0), PLAIN_SIGMA_PX)
        background = cv2.mean(blur)[0]
        lo, hi, _, _ = cv2.minMaxLoc(blur)
        _, cut = cv2.threshold(blur, (background + (lo if dark else hi)) / 2, 255, mode)
        contours, _ = cv2.findContours(cut, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        boxes = [cv2.boundingRect(c) for c in contours]
        blobs = [(cv2.contourArea(c), b) for c, b in zip(contours, boxes) if b[1] > 0]
        if not blobs:
            out.append(NAN2)
            continue
        x, y, w, h = max(blobs, key=lambda t: t[0])[1]
        m = PLAIN_MARGIN_PX
        x0, y0 = max(x - m, 0), max(y - m, 0)
        roi = blur[y0:y + h + m, x0:x + w + m]
        lo, hi, _, _ = cv2.minMaxLoc(roi)
        _, cut = cv2.threshold(roi, (background + (lo if dark else hi)) / 2, 1, mode)
        mo = cv2.moments(cut, binaryImage=True)
        if mo["m00"] == 0:
            out.append(NAN2)
            continue
        out.append((view.x_px + x0 + mo["m10"] / mo["m00"],
                    view.y_px + y0 + mo["m01"] / mo["m00"]))
    return out


# HoughCircles on the raw 8-bit view: these find the droplet in both views of the sim rig (the
# defocused mirror view too); the droplet is about 24 px across.
HOUGH = dict(method=cv2.HOUGH_GRADIENT, dp=1, minDist=40, param1=60, param2=20, minRadius=6,
             maxRadius=30)


def hough(image: np.ndarray, views: Sequence[ViewRect]) -> list[tuple[float, float]]:
    """``cv2.HoughCircles`` on each full view; the strongest circle's centre, NaN if none."""
    out = []
    for view in views:
        circles = cv2.HoughCircles(image[view.slices()], **HOUGH)
        if circles is None:
            out.append(NAN2)
        else:
            cx, cy, _ = circles[0, 0]
            out.append((view.x_px + float(cx), view.y_px + float(cy)))
    return out


# --- tracking windows ----------------------------------------------------------------------------

class Tracker:
    """Tracking mode as the loop runs it (:class:`dropwatch.monitor.tracking.Tracker`): detect in
    windows around the previous centroids of the same strobe delay; re-acquire on the full
    views when a window loses the droplet."""

    def __init__(self, detector, views, polarity, size_px: int, seed: dict[float, list]):
        self.detector, self.views, self.polarity = detector, views, polarity
        self.track = CoreTracker(size_px)
        for delay_us, results in seed.items():
            self.track.update(delay_us, results)
        self.reacquired = 0

    def detect(self, frame) -> list[ViewResult]:
        windows = self.track.windows(frame.delay_us, self.views)
        if windows is not None:
            results = self.detector.detect(frame.image, windows, self.polarity)
            if self.track.update(frame.delay_us, results):
                return results
        self.reacquired += 1
        results = self.detector.detect(frame.image, self.views, self.polarity)
        self.track.update(frame.delay_us, results)
        return results


# --- the benchmark -------------------------------------------------------------------------------

def _centres(result: Any, view_names: Sequence[str]) -> dict[str, tuple[float, float]]:
    """(u, v) per view name from a list of ViewResults (by their ``view``) or of (u, v) pairs
    (in view order); NaN where a view is not ok."""
    if result is None:
        return {}
    if isinstance(result, tuple) and len(result) == 2 and isinstance(result[0], list):
        result = result[0]  # (view results, triangulated point)
    if result and isinstance(result[0], ViewResult):
        return {r.view: (r.u_px, r.v_px) if r.ok else NAN2 for r in result}
    return {name: (float(u), float(v)) for name, (u, v) in zip(view_names, result)}


def check(frames, results: list, view_names: Sequence[str]) -> dict[str, float]:
    """Found-rate and centroid error against the frames' exact centres."""
    errors, found, total = [], 0, 0
    for frame, result in zip(frames, results):
        centres = _centres(result, view_names)
        truth = frame.truth["centres_px"]
        for name in view_names if centres else ():
            total += 1
            u, v = centres.get(name, NAN2)
            if math.isfinite(u) and math.isfinite(v):
                found += 1
                tu, tv = truth[name]
                errors.append(math.hypot(u - tu, v - tv))
    if total == 0:
        return {}
    e = np.asarray(errors)
    return {"found": found / total,
            "max_error_px": float(e.max()) if e.size else math.nan,
            "mean_error_px": float(e.mean()) if e.size else math.nan}


def run(bench: Bench, rounds: int, warmup_rounds: int = 1, window_px: int = WINDOW_PX) -> dict:
    """Time every entry over all of ``bench.frames``; per entry its label, timing summary (µs)
    and accuracy check, plus how tracking went."""
    rig, frames, views = bench.rig, bench.frames, bench.views
    polarity = rig.polarity
    dark = Polarity(polarity) is Polarity.DARK
    paper = make_detector(bench.registry, rig, "paper")
    fast, fast_type, fallback = fast_or_paper(bench.registry, rig)
    pair = bench.calibration.pair()
    names = [v.name for v in views]

    # seed the trackers with a cold detection of each delay's last frame (untimed)
    seed = {}
    for frame in frames:
        results = fast.detect(frame.image, views, polarity)
        if all(r.ok for r in results):
            seed[frame.delay_us] = results
    # one tracker per entry, made before timing (as the loop makes its one per run)
    trackers = {key: Tracker(fast, views, polarity, window_px, seed)
                for key in ("detect", "locate", "uncached")}
    track_detect, track_locate = trackers["detect"], trackers["locate"]

    def tracking_detect(i: int):
        return track_detect.detect(frames[i])

    def locate(tracker: Tracker, i: int):
        results = tracker.detect(frames[i])
        by_view = {r.view: r for r in results}
        real, mirror = by_view["real"], by_view["mirror"]
        X = pair.triangulate_one(real.u_px, real.v_px, mirror.u_px, mirror.v_px)
        return results, X

    methods: dict[str, Callable[[int], Any]] = {
        "memory_floor": lambda i: cv2.sumElems(frames[i].image),
        "paper_plain": lambda i: paper_plain(frames[i].image, views, dark),
        "hough": lambda i: hough(frames[i].image, views),
        "paper_detector": lambda i: paper.detect(frames[i].image, views, polarity),
        "cold": lambda i: fast.detect(frames[i].image, views, polarity),
        "tracking_detect": tracking_detect,
        "tracking": lambda i: locate(track_locate, i),
        "tracking_uncached": lambda i: locate(trackers["uncached"], i),
    }
    labels = {
        "memory_floor": "cv2.sumElems of the frame (one plain read)",
        "paper_plain": "paper's method in plain OpenCV, full views",
        "hough": "cv2.HoughCircles, full views",
        "paper_detector": "`paper` plugin, full views",
        "cold": f"`{FAST}` plugin, full views{fallback}",
        "tracking_detect": f"`{FAST}`, two {window_px} px windows{fallback}",
        "tracking": f"tracking_detect + cal.pair().triangulate_one{fallback}",
        "tracking_uncached": f"tracking, the frame not in the core's cache{fallback}",
    }
    # Every method gets each frame as the loop does: just captured. The camera plugins write
    # the frame they return (the sim renders it, OpenCV decodes or converts it, the replay
    # camera reads it), so it is in the core's cache when detection starts; here each frame is
    # read whole, untimed, right before each call. ``tracking_uncached`` is not: its pass
    # starts with no frame in L2 (a frame fresh from memory, as from a zero-copy capture).
    def captured(i: int) -> None:
        cv2.sumElems(frames[i].image)

    times, last = timing.interleaved(
        methods, len(frames), rounds, warmup_rounds, before_method=timing.l2_evictor(),
        prepare={name: captured for name in methods if name != "tracking_uncached"})
    entries = {}
    for name in methods:
        entry = {"label": labels[name], **timing.summary_us(times[name])}
        if name != "memory_floor":
            entry.update(check(frames, last[name], names))
        entries[name] = entry
    entries["cold"]["detector"] = entries["tracking"]["detector"] = fast_type
    entries["tracking_detect"]["detector"] = entries["tracking_uncached"]["detector"] = fast_type
    calls = rounds + warmup_rounds
    for key, name in (("detect", "tracking_detect"), ("locate", "tracking"),
                      ("uncached", "tracking_uncached")):
        entries[name]["reacquired"] = trackers[key].reacquired
        entries[name]["reacquired_fraction"] = trackers[key].reacquired / (calls * len(frames))
    frame_bytes = sum(f.image.nbytes for f in frames)
    return {"entries": entries, "frames": len(frames), "rounds": rounds,
            "warmup_rounds": warmup_rounds, "frame_set_mb": frame_bytes / 2**20,
            "window_px": window_px, "detector_under_test": fast_type}


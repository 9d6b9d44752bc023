"""Detection on 2048×1536 frames, as a large sensor gives them: every method on the same frames,
interleaved, as ratios (a_vs_b: b's median time over a's).

    python benchmarks/large_frames.py [--rounds N] [--frames N]

The frames are the corpus's real-looking 2048×1536 scene (nozzle plate, meniscus, satellites,
vignetting to black, saturated lensing spot, JPEG), with its ligament (``real``) and without it
(``clean``, where a tracking window holds nothing but the droplet), moved a little from frame to
frame. Entries, each one call per frame:

- ``memory_floor``: ``cv2.sumElems`` of the frame, one plain read of every pixel;
- ``hough``: ``cv2.HoughCircles`` on the frame (radii for its 122 px droplet), the strongest
  circle: the baseline;
- ``paper_full``: the ``paper`` plugin on the whole frame at full resolution;
- ``paper_cold``: the ``paper`` plugin as it is, coarse to fine;
- ``fast_cold``: the ``fast`` plugin on the whole frame (it hands the ligament to paper's cut);
- ``fast_tracking``: the ``fast`` plugin in a window of 2.5 droplet diameters around the
  droplet's last position (``clean`` frames; windows up to 320 px are its window mode).

Every entry's centres are checked against the frames' true ones (``found``: within 1 px).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import cv2
import numpy as np

if __package__ in (None, ""):  # run as a script: import the package from the checkout
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

from benchmarks import timing  # noqa: E402
from dropwatch.api import Polarity, ViewRect  # noqa: E402
from dropwatch.plugin_host import build_registry, make_plugin_manager  # noqa: E402
from dropwatch_plugins.sim.shadowgraph import render_shadowgraph  # noqa: E402
from dropwatch_plugins.sim.shadowgraph_corpus import CASES  # noqa: E402

REAL = next(c for c in CASES if c.name == "real-like 2048×1536")
WINDOW_DIAMETERS = 2.5
TARGETS = {
    "large_paper_cold_vs_paper_full": (2.0, "coarse-to-fine search ≥ 2× the full-resolution one"),
    "large_fast_tracking_vs_hough": (50.0, "fast tracking ≥ 50× faster than HoughCircles"),
    "large_fast_tracking_vs_memory_floor": (1.0, "fast tracking no slower than one plain read"),
}


def scenes(n: int) -> list[tuple[str, object]]:
    out = []
    for i in range(n):
        moved = dataclasses.replace(REAL.scene, u_px=REAL.scene.u_px + 0.37 * i,
                                    v_px=REAL.scene.v_px + 0.53 * i)
        out.append(("real", moved))
        out.append(("clean", dataclasses.replace(moved, ligament_px=0.0)))
    return out


def hough(image: np.ndarray, diameter_px: float):
    circles = cv2.HoughCircles(image, cv2.HOUGH_GRADIENT, 1, diameter_px, param1=100,
                               param2=30, minRadius=int(0.35 * diameter_px),
                               maxRadius=int(0.65 * diameter_px))
    return (math.nan, math.nan) if circles is None else tuple(map(float, circles[0, 0, :2]))


def run(rounds: int = 5, n_frames: int = 4) -> dict:
    registry = build_registry(make_plugin_manager())
    context = REAL.context()
    view = context.views[0]

    def make(name, **settings):
        reg = registry.get("detector", name)
        return reg.factory(reg.settings().model_copy(update=settings), context)

    paper, paper_full = make("paper"), make("paper", coarse_search_above_px=0)
    window_max = int(math.ceil(WINDOW_DIAMETERS * REAL.scene.diameter_px)) + 16
    fast = make("fast", window_max_px=window_max)
    rendered = [(kind, *render_shadowgraph(scene, seed)) for seed, (kind, scene)
                in enumerate(scenes(n_frames))]
    images = [img for _, img, _ in rendered]
    truths = [t.centre_px for _, _, t in rendered]
    clean = [i for i, (kind, _, _) in enumerate(rendered) if kind == "clean"]
    half = WINDOW_DIAMETERS * REAL.scene.diameter_px / 2
    windows = {}
    for i in clean:  # the window the tracker would hand: around the last frame's droplet
        u, v = truths[i][0] - 0.4, truths[i][1] - 0.6
        windows[i] = (ViewRect("real", int(u - half), int(v - half), int(2 * half),
                               int(2 * half)),)

    def one(results):
        return (results[0].u_px, results[0].v_px) if results[0].ok else (math.nan, math.nan)

    methods = {
        "memory_floor": lambda i: cv2.sumElems(images[i]),
        "hough": lambda i: hough(images[i], REAL.scene.diameter_px),
        "paper_full": lambda i: one(paper_full.detect(images[i], (view,), Polarity.DARK)),
        "paper_cold": lambda i: one(paper.detect(images[i], (view,), Polarity.DARK)),
        "fast_cold": lambda i: one(fast.detect(images[i], (view,), Polarity.DARK)),
        "fast_tracking": lambda i: one(fast.detect(images[clean[i % len(clean)]],
                                                   windows[clean[i % len(clean)]],
                                                   Polarity.DARK)),
    }
    times, last = timing.interleaved(methods, len(images), rounds, 1)
    entries = {}
    for name in methods:
        entry = timing.summary_us(times[name])
        if name != "memory_floor":
            truth = [truths[clean[i % len(clean)]] if name == "fast_tracking" else truths[i]
                     for i in range(len(images))]
            err = [math.hypot(f[0] - t[0], f[1] - t[1]) for f, t in zip(last[name], truth)]
            entry["found"] = float(np.mean([e <= 1.0 for e in err]))
            entry["max_error_px"] = float(np.nanmax(err)) if np.isfinite(err).any() else math.nan
        entries[name] = entry
    r = timing.ratio
    ratios = {
        "large_paper_cold_vs_paper_full": r(entries["paper_cold"], entries["paper_full"]),
        "large_paper_cold_vs_hough": r(entries["paper_cold"], entries["hough"]),
        "large_fast_cold_vs_hough": r(entries["fast_cold"], entries["hough"]),
        "large_fast_cold_vs_memory_floor": r(entries["fast_cold"], entries["memory_floor"]),
        "large_fast_tracking_vs_hough": r(entries["fast_tracking"], entries["hough"]),
        "large_fast_tracking_vs_memory_floor": r(entries["fast_tracking"],
                                                 entries["memory_floor"]),
    }
    return {"frames": len(images), "rounds": rounds, "frame_px": [2048, 1536],
            "window_px": int(2 * half), "entries": entries, "ratios": ratios}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--frames", type=int, default=4, help="scenes (each with and without its "
                                                          "ligament)")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    out = run(args.rounds, args.frames)
    print(f"{out['frames']} frames of 2048×1536 × {out['rounds']} rounds, one core")
    print("| entry | median ms | found | max error px |")
    print("|---|---|---|---|")
    for name, e in out["entries"].items():
        print(f"| {name} | {e['median_us'] / 1e3:.2f} | {e.get('found', math.nan):.2f} | "
              f"{e.get('max_error_px', math.nan):.2f} |")
    for key, value in out["ratios"].items():
        target = TARGETS.get(key)
        mark = "" if target is None else (" (target ≥ %g: %s)" % (
            target[0], "met" if value >= target[0] else "MISSED"))
        print(f"{key}: {value:.2f}{mark}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

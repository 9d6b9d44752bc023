"""Many droplets per frame: the hot path of a head, 1, 8, 32 and 128 droplets in one frame.

    python benchmarks/many_droplets.py [--rounds N] [--frames N]

The frames (1024×1024, the real view left, the mirror view right, aimed 1 mm below the plate)
are rendered through the sim camera's renderer (:mod:`benchmarks.head_frames`) at the positions
of a head's nozzles: 16 rows of 8 at 45° (160 µm pitch: 113 µm, 45 px, apart in X in the real
view and in Y in the mirror view; a row spans the ±400 µm the mirror view's depth of field
holds), each row staggered by a sixteenth of the pitch along the line and fired at its own
time, so its droplets fly at their own height (110 µm, 44 px, apart); N droplets are the first
N nozzles' (1, one row, 4 rows, 16 rows). A capillary at every nozzle. Entries, each one call
per frame, interleaved:

- ``memory_floor``: ``cv2.sumElems`` of the frame, one plain read of every pixel;
- ``detect``: the ``fast`` detector's ``detect_all`` on both full views;
- ``locate``: ``detect_all_views`` + ``locate_all`` (detection, the two views' correspondence
  through the calibration, attribution to the nozzles): what the loop runs per frame.

``droplets_per_s`` is N over ``locate``'s median time, one core (the process holds OpenCV to
one thread), ``droplets_per_s_best`` over its fastest call (on a shared machine the median
holds the other processes' share of the core); ``vs_memory_floor`` the floor's median over
``locate``'s. Every frame's result is
checked: ``located`` (the fraction of droplets ok and attributed to their own nozzle) and
``max_error_um`` (their positions against the truth).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np

if __package__ in (None, ""):  # run as a script: import the package from the checkout
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

from benchmarks import timing  # noqa: E402
from benchmarks.head_frames import HeadCamera, diagonal_head  # noqa: E402
from dropwatch.monitor.locate_many import detect_all_views, locate_all  # noqa: E402
from dropwatch.plugin_host import build_registry, make_plugin_manager  # noqa: E402
from dropwatch.types import DropletStatus, Frame, Polarity  # noqa: E402
from dropwatch_plugins.detectors.fast import FastDetector  # noqa: E402

COUNTS = (1, 8, 32, 128)
PER_ROW, ROWS, PITCH_UM = 8, 16, 160.0
ROW_DROP_UM = 110.0  # how much further each later-fired row's droplets have flown
FIRST_UM = 250.0  # the first row's droplets below the plate
WIDTH_PX, HEIGHT_PX = 1024, 1024
AIM_UM = (0.0, 0.0, -1000.0)
JITTER_UM = 1.0  # droplet-to-droplet scatter per axis, frame to frame
TARGETS = {"many_droplets_per_s_32": (50000.0, "≥ 50,000 droplets/s per core at 32 droplets "
                                               "per frame, correspondence included")}


def head():
    step = PITCH_UM / ROWS * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0])
    return diagonal_head(ROWS, PER_ROW, PITCH_UM, row_step_um=tuple(step))


def run(rounds: int = 5, n_frames: int = 4, counts=COUNTS) -> dict:
    registry = build_registry(make_plugin_manager())
    cam = HeadCamera(registry, width_px=WIDTH_PX, height_px=HEIGHT_PX, span_um=2000.0,
                     aim_um=AIM_UM)
    det = FastDetector(None, cam.context)
    layout = head()
    reference = (0.0, 0.0, 0.0)
    nozzles = layout.positions_um(reference)
    row = np.arange(len(nozzles)) // PER_ROW
    nominal = nozzles - (FIRST_UM + ROW_DROP_UM * row)[:, None] * (0.0, 0.0, 1.0)
    frame = Frame(image=None, index=0, t_s=0.0, delay_us=0.0)
    out = {"frame_px": [WIDTH_PX, HEIGHT_PX], "rounds": rounds, "frames": n_frames,
           "pitch_um": PITCH_UM, "per_row": PER_ROW, "by_count": {}}
    rng = np.random.default_rng(17)
    for n in counts:
        fired = layout.ids[:n]
        shots = []
        for _ in range(n_frames):
            drops = nominal[:n] + rng.normal(0.0, JITTER_UM, (n, 3))
            shots.append((cam.shoot(nozzles, drops, rng), drops))
        images = [s.image for s, _ in shots]

        def locate(i):
            per_view = detect_all_views(det, images[i], cam.views, Polarity.DARK)
            return locate_all(per_view, cam.pair, layout, reference, fired, cycle=0,
                              frame=frame)

        methods = {"memory_floor": lambda i: cv2.sumElems(images[i]),
                   "detect": lambda i: det.detect_all(images[i], cam.views, Polarity.DARK),
                   "locate": locate}
        times, last = timing.interleaved(methods, n_frames, rounds, 1)
        entries = {name: timing.summary_us(times[name]) for name in methods}
        located, errors = [], []
        for result, (_, drops) in zip(last["locate"], shots):
            for k, d in enumerate(result.droplets):
                good = d.status is DropletStatus.OK and d.nozzle == fired[k]
                located.append(good)
                if good:
                    errors.append(float(np.linalg.norm(d.position_um - drops[k])))
        loc = entries["locate"]["median_us"]
        best = entries["locate"]["min_us"]
        out["by_count"][str(n)] = {
            "entries": entries,
            "droplets_per_s": n / (loc * 1e-6) if loc > 0 else math.nan,
            # the fastest call: what the code does when it has the core (a shared machine's
            # median holds the other processes' share of it)
            "droplets_per_s_best": n / (best * 1e-6) if best > 0 else math.nan,
            "vs_memory_floor": timing.ratio(entries["locate"], entries["memory_floor"]),
            "located": float(np.mean(located)),
            "max_error_um": max(errors) if errors else math.nan}
    by = out["by_count"]
    out["figures"] = {f"many_droplets_per_s_{n}": by[str(n)]["droplets_per_s"]
                      for n in counts if str(n) in by}
    out["figures"].update({f"many_droplets_{n}_vs_memory_floor": by[str(n)]["vs_memory_floor"]
                           for n in counts if str(n) in by})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--frames", type=int, default=4)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    out = run(args.rounds, args.frames)
    print(f"{WIDTH_PX}×{HEIGHT_PX} frames, {args.frames} per count × {args.rounds} rounds, "
          "one core")
    print("| droplets/frame | floor µs | detect µs | locate µs | droplets/s | best droplets/s | "
          "vs floor | located | max error µm |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n, e in out["by_count"].items():
        m = e["entries"]
        print(f"| {n} | {m['memory_floor']['median_us']:.0f} | {m['detect']['median_us']:.0f} "
              f"| {m['locate']['median_us']:.0f} | {e['droplets_per_s']:,.0f} | "
              f"{e['droplets_per_s_best']:,.0f} | "
              f"{e['vs_memory_floor']:.3f} | {e['located']:.2f} | {e['max_error_um']:.2f} |")
    for key, (target, what) in TARGETS.items():
        value = out["figures"].get(key, math.nan)
        print(f"{key}: {value:,.0f} ({what}: {'met' if value >= target else 'MISSED'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Silhouette measurement (issue 16's size): ms per 96 px window, and its cost beside tracking.

Two parts, both in one process:

- ``cases``: :func:`dropwatch.sizing.silhouette_fit.measure_silhouette` on a 96×96 window of
  one droplet rendered by the simulated rig's renderer (a disk of r px blurred by σ px, dark,
  8 bit), per case its median ms and the width error it made (a fast but wrong fit shows there);
- ``frames`` (with a bench's frames): tracking detection and location of a frame (as
  :mod:`.detection`'s ``tracking`` entry), the loop's size of it
  (:class:`dropwatch.sizing.fitted_size.DropletSizer`: the moments, with its blur-aware fit
  once in ``REFIT_EVERY`` droplets, that share included) and the full fit of both views
  (``fit``: what the hot path would cost without the moments), interleaved on the same frames.
  ``size_cost_fraction`` is the loop's size's mean time over tracking's median (a mean, so the
  rare fit counts): issue 16's target is ≤ 0.2 (size costs ≤ 20 % of the tracking time).

    python benchmarks/silhouette.py [--calls N] [--no-frames]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy is imported: one core

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

if __package__ in (None, ""):  # run as a script: import the package from the checkout
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

from benchmarks import timing  # noqa: E402
from dropwatch.sizing.droplet_sizer import REFIT_EVERY, DropletSizer  # noqa: E402
from dropwatch.sizing.silhouette_fit import measure_silhouette  # noqa: E402
from dropwatch.types import Polarity  # noqa: E402

WINDOW_PX = 96
CASES = ((10, 0.0), (10, 1.0), (10, 6.0), (20, 0.0), (20, 3.0), (30, 6.0))  # (r px, σ px)
SIZE_CEILING = 0.2  # issue 16: size in the tracking hot path ≤ 20 % of the tracking time
BG, CONTRAST = 200.0, 0.85


def case_image(r: float, sigma: float, n: int = WINDOW_PX) -> np.ndarray:
    """A dark 8-bit droplet of radius r blurred by σ, off-centre by a fraction of a pixel."""
    from dropwatch_plugins.sim.render import Disk, disk_coverage

    row0, col0, cov = disk_coverage(Disk(n / 2 - 0.7, n / 2 + 0.6, r, sigma))
    full = np.zeros((n, n))
    r0, c0 = max(row0, 0), max(col0, 0)
    r1, c1 = min(row0 + cov.shape[0], n), min(col0 + cov.shape[1], n)
    full[r0:r1, c0:c1] = cov[r0 - row0:r1 - row0, c0 - col0:c1 - col0]
    return np.clip(np.rint(BG * (1 - CONTRAST * full)), 0, 255).astype(np.uint8)


def run_cases(calls: int = 20) -> dict:
    out = {}
    for r, sigma in CASES:
        img = case_image(r, sigma)
        n = img.shape[0]

        def one():
            return measure_silhouette(img, n // 2, n // 2, Polarity.DARK, n)

        sil = one()
        ns = timing.time_calls(one, calls, warmup=2)
        s = timing.summary_us(ns)
        out[f"r{r:g}_sigma{sigma:g}"] = {
            "r_px": r, "sigma_px": sigma, "median_ms": s["median_us"] / 1e3,
            "p99_ms": s["p99_us"] / 1e3, "status": sil.status.value,
            "width_error_px": sil.width_px - 2 * r, "blur_px": sil.blur_px}
    return out


def run_frames(bench, rounds: int = 3, window_px: int = WINDOW_PX) -> dict:
    """Tracking (detect + triangulate) and the size of both views, interleaved per frame."""
    from benchmarks.detection import Tracker
    from benchmarks.frames import WINDOW_PX as TRACK_PX, fast_or_paper

    rig, frames, views = bench.rig, bench.frames, bench.views
    fast, fast_type, _ = fast_or_paper(bench.registry, rig)
    pair = bench.calibration.pair()
    seed = {}
    for frame in frames:
        results = fast.detect(frame.image, views, rig.polarity)
        if all(r.ok for r in results):
            seed[frame.delay_us] = results
    tracker = Tracker(fast, views, rig.polarity, TRACK_PX, seed)
    centres = [frame.truth["centres_px"] for frame in frames]

    def tracking(i: int):
        results = tracker.detect(frames[i])
        by_view = {r.view: r for r in results}
        real, mirror = by_view["real"], by_view["mirror"]
        return results, pair.triangulate_one(real.u_px, real.v_px, mirror.u_px, mirror.v_px)

    located = [tracking(i) for i in range(len(frames))]
    sizer = DropletSizer(rig.polarity, bench.calibration)
    sizer.size(frames[0].image, views, located[0][0], located[0][1][:3])  # its first fit

    def size(i: int):
        results, xyz = located[i]
        return sizer.size(frames[i].image, views, results, xyz[:3])

    def fit(i: int):
        return [measure_silhouette(frames[i].image, u, v, rig.polarity, window_px)
                for u, v in centres[i].values()]

    times, last = timing.interleaved({"tracking": tracking, "size": size, "fit": fit},
                                     len(frames), rounds)
    entries = {name: timing.summary_us(times[name]) for name in times}
    sizes = last["size"]
    ok = sum(d.ok for d in sizes) / max(len(sizes), 1)
    # The hot path's size: its moments on every droplet, one fit in REFIT_EVERY.
    moments_us = entries["size"]["median_us"]
    size_us = moments_us + entries["fit"]["median_us"] / REFIT_EVERY
    fraction = size_us / entries["tracking"]["median_us"]
    return {"entries": entries, "size_ok_fraction": ok, "detector": fast_type,
            "window_px": window_px, "size_us": size_us, "refit_every": REFIT_EVERY,
            "size_cost_fraction": fraction,
            "fit_cost_fraction": entries["fit"]["median_us"] / entries["tracking"]["median_us"],
            "size_target": SIZE_CEILING, "size_target_met": bool(fraction <= SIZE_CEILING)}


def run(bench=None, calls: int = 20, rounds: int = 3) -> dict:
    out = {"cases": run_cases(calls)}
    if bench is not None:
        out["frames"] = run_frames(bench, rounds)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=20, help="timed calls per case")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds over the frames")
    ap.add_argument("--cycles", type=int, default=8, help="cycles of frames rendered")
    ap.add_argument("--no-frames", action="store_true", help="the synthetic cases only")
    a = ap.parse_args(argv)
    bench = None
    if not a.no_frames:
        from benchmarks import frames

        bench = frames.setup(None, a.cycles)
    try:
        res = run(bench, a.calls, a.rounds)
    finally:
        if bench is not None:
            bench.close()
    for name, c in res["cases"].items():
        print(f"{name:>14}: {c['median_ms']:8.2f} ms/window  (p99 {c['p99_ms']:.2f})  "
              f"{c['status']}  width error {c['width_error_px']:+.3f} px  "
              f"σ {c['blur_px']:.2f}")
    if "frames" in res:
        f = res["frames"]
        e = f["entries"]
        print(f"tracking {e['tracking']['median_us']:.1f} µs/frame, loop's size "
              f"{f['size_us']:.1f} µs/frame ({100 * f['size_ok_fraction']:.0f} % ok; moments "
              f"{e['size']['median_us']:.1f} µs, a fit of both views {e['fit']['median_us']:.0f}"
              f" µs once in {f['refit_every']}): size_cost_fraction "
              f"{f['size_cost_fraction']:.3f} (target ≤ {SIZE_CEILING}); the fit on every "
              f"droplet would be {f['fit_cost_fraction']:.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

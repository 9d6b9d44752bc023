"""Batch triangulation of 10⁴ droplets, and one droplet at a time for contrast.

The droplets are random points in the calibration cube, imaged through the calibration itself
(lens included), so the answer is known: every entry's largest 3-D error is reported beside its
time. Entries, interleaved over rounds:

- ``pair_batch``: ``cal.pair().triangulate`` on all of them at once — undistortion of both
  views, then the weighted Eq. 10 (what the loop calls);
- ``stereo_batch``: ``geometry.StereoPair.triangulate`` alone (the same pair's Eq. 10 solver)
  on the ideal, undistorted image points;
- ``pair_single``: ``cal.pair().triangulate`` called once per droplet (``single_n`` of them);
- ``pair_one``: ``cal.pair().triangulate_one`` once per droplet on plain floats, the loop's
  compiled path (:mod:`dropwatch.geometry.compiled_triangulation`).
"""

from __future__ import annotations

import numpy as np

from dropwatch.geometry import stereo as geometry

from . import timing
from .frames import Bench

N_DROPLETS = 10_000


def run(bench: Bench, rounds: int, single_n: int = 1000, warmup_rounds: int = 1,
        seed: int = 0) -> dict:
    cal = bench.calibration
    c = bench.config.core.calibration
    rng = np.random.default_rng(seed)
    world = np.asarray(c.centre_um) + rng.uniform(-c.cube_um / 2, c.cube_um / 2,
                                                  (N_DROPLETS, 3))
    uv_real, uv_mirror = cal.project("real", world), cal.project("mirror", world)
    ideal_real, ideal_mirror = geometry.project(cal.P, world), geometry.project(cal.Q, world)
    pair = cal.pair()
    stereo = pair.stereo  # the geometry.StereoPair inside it, with the same view weights
    single_n = min(single_n, N_DROPLETS)

    methods = {
        "pair_batch": lambda i: pair.triangulate(uv_real, uv_mirror),
        "stereo_batch": lambda i: stereo.triangulate(ideal_real, ideal_mirror),
        # one call per droplet: item i of a round is droplet i
        "pair_single": lambda i: pair.triangulate(uv_real[i], uv_mirror[i]),
        "pair_one": lambda i: pair.triangulate_one(*floats[i]),
    }
    floats = [(*map(float, a), *map(float, b)) for a, b in zip(uv_real, uv_mirror)]
    batch = {k: methods[k] for k in ("pair_batch", "stereo_batch")}
    times, last = timing.interleaved(batch, 1, rounds, warmup_rounds)
    single_times, single_last = timing.interleaved(
        {k: methods[k] for k in ("pair_single", "pair_one")}, single_n, max(1, rounds // 5),
        warmup_rounds)
    times.update(single_times)
    X_single = {"pair_single": np.array([X for X, _ in single_last["pair_single"]]),
                "pair_one": np.array([r[:3] for r in single_last["pair_one"]])}

    out = {"droplets": N_DROPLETS, "rounds": rounds, "single_n": single_n}
    for name in batch:
        s = timing.summary_us(times[name])
        X = last[name][0][0]
        out[name] = {**s, "per_droplet_us": s["median_us"] / N_DROPLETS,
                     "droplets_per_s": N_DROPLETS / (s["median_us"] * 1e-6),
                     "max_error_um": float(np.max(np.linalg.norm(X - world, axis=1)))}
    for name in ("pair_single", "pair_one"):
        s = timing.summary_us(times[name])
        out[name] = {**s, "per_droplet_us": s["median_us"],
                     "droplets_per_s": 1e6 / s["median_us"],
                     "max_error_um": float(np.max(np.linalg.norm(
                         X_single[name] - world[:single_n], axis=1)))}
    out["batch_vs_single_per_droplet"] = (out["pair_single"]["per_droplet_us"]
                                          / out["pair_batch"]["per_droplet_us"])
    return out

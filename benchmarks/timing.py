"""Measurement helpers: each call timed alone with ``time.perf_counter_ns``, warm-up rounds
thrown away, and the compared methods run in interleaved rounds, so that whatever the machine
does meanwhile (another process on a shared core, frequency changes) lands on all of them alike.

A round runs every method once over every item (frame, droplet batch …), one method after the
other; the order of the methods rotates from round to round, so none always runs first (cold)
or always right after a particular other one. The garbage collector is off while a round is
timed, as ``timeit`` does: the figures are the methods' own cost, not a collection that happens
to land inside one of them (the loop benchmark runs with it on).

``before_method`` runs (untimed) before each method's pass over the items: the detection
benchmark reads a buffer larger than the core's L2 cache there, so that no method finds the
frames' pixels in L2 because the method before it read the same ones (a tracking pass leaves
its windows' lines there, a full-frame pass does not).
"""

from __future__ import annotations

import gc
import math
import time
from typing import Any, Callable, Mapping

import numpy as np


def summary_us(ns) -> dict[str, float]:
    """Median, 99th percentile, mean, min and max of per-call times given in ns, in µs."""
    a = np.asarray(ns, dtype=float) / 1e3
    if a.size == 0:
        return {"n": 0, "median_us": math.nan, "p99_us": math.nan, "mean_us": math.nan,
                "min_us": math.nan, "max_us": math.nan}
    return {"n": int(a.size), "median_us": float(np.median(a)),
            "p99_us": float(np.percentile(a, 99)), "mean_us": float(a.mean()),
            "min_us": float(a.min()), "max_us": float(a.max())}


def ratio(a: Mapping[str, float], b: Mapping[str, float]) -> float:
    """``a_vs_b``: b's median time over a's (above 1: a is faster)."""
    if not (a["median_us"] > 0):
        return math.nan
    return float(b["median_us"] / a["median_us"])


def interleaved(methods: Mapping[str, Callable[[int], Any]], n_items: int, rounds: int,
                warmup_rounds: int = 1, before_round: Callable[[int], None] | None = None,
                before_method: Callable[[], None] | None = None,
                prepare: Mapping[str, Callable[[int], Any]] | None = None
                ) -> tuple[dict[str, np.ndarray], dict[str, list]]:
    """Time ``method(i)`` for every method and item ``i`` in ``range(n_items)``, ``rounds``
    times after ``warmup_rounds`` untimed ones.

    ``prepare[name](i)``, when given, runs untimed right before each timed ``method(i)``.
    Returns, per method, the per-call times in ns (``rounds * n_items`` of them) and the
    method's return values of the last round (for checking what it found)."""
    prepare = prepare or {}
    names = list(methods)
    times = {name: np.empty(rounds * n_items, dtype=np.int64) for name in names}
    last: dict[str, list] = {name: [None] * n_items for name in names}
    clock = time.perf_counter_ns
    for r in range(-warmup_rounds, rounds):
        if before_round:
            before_round(r)
        k = r % len(names)
        order = names[k:] + names[:k]
        was_enabled = gc.isenabled()
        gc.disable()
        try:
            for name in order:
                if before_method:
                    before_method()
                fn = methods[name]
                prep = prepare.get(name)
                out = last[name]
                t = times[name]
                base = r * n_items
                for i in range(n_items):
                    if prep is not None:
                        prep(i)
                    t0 = clock()
                    result = fn(i)
                    t1 = clock()
                    if r >= 0:
                        t[base + i] = t1 - t0
                        out[i] = result
        finally:
            if was_enabled:
                gc.enable()
    return times, last


def l2_evictor(mb: float = 16.0) -> Callable[[], None]:
    """A function that reads ``mb`` MB (more than a core's L2 cache): what was in L2 before is
    then in L3 or memory, as a frame fresh from a camera is."""
    buffer = np.ones(int(mb * 2**20), np.uint8)
    return lambda: float(buffer.sum(dtype=np.uint64))


def time_calls(fn: Callable[[], Any], n: int, warmup: int = 3) -> np.ndarray:
    """Per-call times (ns) of ``n`` calls of ``fn()`` after ``warmup`` untimed ones."""
    clock = time.perf_counter_ns
    for _ in range(warmup):
        fn()
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out

"""Memory of a long run, simulated by replaying frames through the full loop (the same setup as
:mod:`.loop`: recording on, alarms dispatched): the process's resident set (``VmRSS`` from
``/proc/self/status``) and the Python heap (``tracemalloc``) sampled as the cycles go by.

A run of an hour at the loop's own rate is far more cycles than a benchmark can wait for, so the
run is capped (``max_seconds``) and the output says what was covered. The figure that matters is
the slope of the RSS: MB per 10⁵ cycles of a straight line fitted to the samples of the run's
second half (the first half holds the warm-up, SQLite's page cache filling). The loop's bounded
history of cycle times (``RunStats.total_s``, 10⁵ cycles) is filled before the run starts, as an
hour-long run has it. Flat means that slope is below ``FLAT_MB_PER_1E5``; with fewer than
``MIN_SECOND_HALF_CYCLES`` cycles in the second half there is no verdict. tracemalloc's
snapshots at the start and the end of its run's second half name the code that grew.
"""

from __future__ import annotations

import gc
import math
import resource
import time
import tracemalloc

import numpy as np

from .frames import Bench
from .loop import replay_monitor

FLAT_MB_PER_1E5 = 1.0  # slope below which the run counts as flat


def _status_mb(key: str) -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key):
                    return int(line.split()[1]) / 1024  # kB
    except OSError:
        pass
    return math.nan


def rss_mb() -> float:
    """Resident set size now, MB (``VmRSS``)."""
    return _status_mb("VmRSS:")


def peak_rss_mb() -> float:
    """Largest resident set of the process so far, MB (``VmHWM``, else ``ru_maxrss``)."""
    peak = _status_mb("VmHWM:")
    return peak if math.isfinite(peak) else resource.getrusage(
        resource.RUSAGE_SELF).ru_maxrss / 1024


def slope_mb_per_1e5(cycles, mb) -> float:
    cycles, mb = np.asarray(cycles, float), np.asarray(mb, float)
    if len(cycles) < 3 or np.ptp(cycles) == 0:
        return math.nan
    return float(np.polyfit(cycles, mb, 1)[0] * 1e5)


def prefill_history(stats) -> int:
    """Fill the loop's bounded history of cycle times (``RunStats.total_s``, a deque with a
    ``maxlen``) with distinct floats, as a run of more than ``maxlen`` cycles has it: the
    replayed run then starts in the steady state of an hour-long one instead of spending its
    first ``maxlen`` cycles filling a bounded buffer. Returns how many entries were added."""
    history = getattr(stats, "total_s", None)
    maxlen = getattr(history, "maxlen", None)
    if not maxlen:
        return 0
    n = maxlen - len(history)
    history.extend(float(i) * 1e-9 for i in range(n))
    return n


def _replay(bench: Bench, target: int, seconds: float, samples: int, sample, window_px):
    """Replay up to ``target`` cycles for at most ``seconds``, calling ``sample(cycles, when)``
    about ``samples`` times evenly in time (``when``: "mid" at the start of the second half,
    "end" after the last cycle, else ""); returns (cycles, elapsed s, monitor info, samples, the
    cycle at which the second half starts)."""
    clock = time.perf_counter
    state = {"next": 0.0, "mid": None}
    rows = []
    dt = seconds / samples

    def on_cycle(record, stats) -> None:
        now = clock() - state["t0"]
        if now < state["next"]:
            return
        state["next"] = now + dt
        n = stats.cycles
        if state["mid"] is None and (now >= seconds / 2 or n >= target / 2):
            state["mid"] = n
        rows.append((n, *sample(n, "mid" if state["mid"] == n else "")))

    with replay_monitor(bench, window_px=window_px) as (monitor, info):
        info["history_prefilled"] = prefill_history(monitor.stats)
        state["t0"] = clock()
        monitor.run(target, on_cycle=on_cycle,
                    should_stop=lambda: clock() - state["t0"] >= seconds)
        elapsed = clock() - state["t0"]
        cycles = monitor.stats.cycles
        rows.append((cycles, *sample(cycles, "end")))  # while the monitor still lives
    mid = state["mid"] if state["mid"] is not None else cycles
    return cycles, elapsed, info, np.array(rows, dtype=float), mid


MIN_SECOND_HALF_CYCLES = 20_000  # fewer: bounded caches may still be filling; no verdict


def run(bench: Bench, *, hours: float, rate_cycles_per_s: float, max_seconds: float,
        max_cycles: int | None = None, samples: int = 200, use_tracemalloc: bool = True,
        real_rate_hz: float = 100.0, window_px: int | None = None) -> dict:
    """Replay cycles for ``hours`` at ``rate_cycles_per_s`` (the loop's measured rate), capped
    at ``max_cycles`` and ``max_seconds``; ``real_rate_hz`` is the cycle rate of a rig, to say
    how long a real run the cycles stand for.

    Two runs: the RSS one (three quarters of the time, tracemalloc off: its own bookkeeping
    would grow the RSS), which gives the verdict; then a shorter one under tracemalloc (which
    slows the loop several times over) for the Python heap and the lines that grew in its
    second half — a diagnosis, too few cycles for a verdict of its own."""
    wanted = max(int(hours * 3600 * rate_cycles_per_s), 1)
    target = wanted if max_cycles is None else max(min(wanted, max_cycles), 1)
    rss_seconds = max_seconds * (0.75 if use_tracemalloc else 1.0)
    gc.collect()
    cycles, elapsed, info, rows, mid = _replay(
        bench, target, rss_seconds, samples, lambda n, when: (rss_mb(),), window_px)
    xs, rss = rows[:, 0], rows[:, 1]
    second = xs >= mid
    out = {
        "detector": info["detector"], "tracking": info.get("tracking"),
        "cycles": cycles, "droplets": len(bench.delays_us) * cycles, "seconds": elapsed,
        "cycles_per_s_here": cycles / elapsed,
        "history_prefilled": info["history_prefilled"],
        "hours_asked": hours, "rate_used_cycles_per_s": rate_cycles_per_s,
        "wanted_cycles": wanted, "covered_fraction": cycles / wanted,
        "capped_by": ("time" if cycles < target else "cycles" if target < wanted else "none"),
        "real_rate_hz": real_rate_hz, "real_minutes_equivalent": cycles / real_rate_hz / 60,
        "samples": len(xs), "second_half_from_cycle": mid,
        "start_rss_mb": float(rss[0]), "end_rss_mb": float(rss[-1]),
        "max_sample_rss_mb": float(rss.max()), "peak_rss_mb": peak_rss_mb(),
        "slope_mb_per_1e5_cycles": slope_mb_per_1e5(xs, rss),
        "second_half_slope_mb_per_1e5_cycles": slope_mb_per_1e5(xs[second], rss[second]),
        "second_half_growth_mb": float(rss[second][-1] - rss[second][0]),
        "flat_threshold_mb_per_1e5": FLAT_MB_PER_1E5,
    }
    if use_tracemalloc:
        snaps = {}

        def sample(n, when):
            if when:
                gc.collect()
                snaps[when] = tracemalloc.take_snapshot()
            return (tracemalloc.get_traced_memory()[0] / 2**20,)

        gc.collect()
        tracemalloc.start(1)
        try:
            h_cycles, h_elapsed, _, h_rows, h_mid = _replay(
                bench, target, max_seconds - rss_seconds, samples, sample, window_px)
            heap_peak = tracemalloc.get_traced_memory()[1] / 2**20
        finally:
            tracemalloc.stop()
        hx, heap = h_rows[:, 0], h_rows[:, 1]
        h_second = hx >= h_mid
        heap_slope = slope_mb_per_1e5(hx[h_second], heap[h_second])
        growth = (snaps["end"].compare_to(snaps["mid"], "lineno")[:3] if "mid" in snaps else [])
        out["heap"] = {
            "cycles": h_cycles, "seconds": h_elapsed, "start_mb": float(heap[0]),
            "end_mb": float(heap[-1]), "peak_mb": heap_peak,
            "second_half_slope_mb_per_1e5_cycles": heap_slope,
            "second_half_growth_kb": float(heap[h_second][-1] - heap[h_second][0]) * 1024,
            "top_growth_second_half": [
                {"where": str(g.traceback[0]), "kb": g.size_diff / 1024, "blocks": g.count_diff}
                for g in growth]}
    rss_cycles = int(np.ptp(xs[second])) if second.any() else 0
    if rss_cycles < MIN_SECOND_HALF_CYCLES:
        out["flat"] = None
        out["verdict"] = (f"inconclusive: {rss_cycles} cycles in the measured half (< "
                          f"{MIN_SECOND_HALF_CYCLES}); bounded caches such as SQLite's page "
                          "cache may still be filling")
    else:
        slope = out["second_half_slope_mb_per_1e5_cycles"]
        out["flat"] = bool(math.isfinite(slope) and abs(slope) < FLAT_MB_PER_1E5)
        out["verdict"] = "flat" if out["flat"] else "grows"
    return out

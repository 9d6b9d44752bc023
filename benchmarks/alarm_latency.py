"""Droplet to alarm: the time from a cycle's last frame in hand to its event accepted by a
loopback target, with the record on a normal disk.

The real :class:`dropwatch.monitor.loop.Monitor` runs on the benchmark's pre-rendered frames
(the replay camera of :mod:`.loop`), recording every cycle to a temporary SQLite file and
delivering through its outbox; every ``every``-th cycle is made to raise an
``out_of_tolerance`` (its tolerance box is shrunk to nothing for that cycle). Two targets take
each event: the ``modbus_server`` plugin (its registers hold the event when ``deliver``
returns: what a PLC polling it then reads) and the ``log`` plugin (the line is handed to a
logging handler). The latency of one event is ``deliver`` returned minus the cycle's last
``grab`` returned, both ``time.perf_counter``; p50 and p99 per target. The loop runs flat out
(no pacing: the worst case for the delivery thread, which shares the interpreter with it) or,
with ``pace_hz``, at a rig's rate.

    python benchmarks/alarm_latency.py [--events N] [--every K] [--pace-hz HZ]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: import the package from the checkout
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

from benchmarks import frames, loop  # noqa: E402
from dropwatch.hookspecs import RigContext  # noqa: E402
from dropwatch.types import EventKind  # noqa: E402

TARGET_P99_MS = 2.0
RIG_RATE_HZ = 500.0  # cycles/s of a rig at 1000 droplets/s (two strobe delays a cycle)
# a ceiling, unlike the other targets (floors): run.py checks value <= target for these
CEILINGS = {"alarm_latency_p99_ms": (TARGET_P99_MS, "droplet to alarm accepted at 500 cycles/s "
                                                    "(1000 droplets/s), p99 ≤ 2 ms")}


class Stamped:
    """A target wrapped to stamp when each event's ``deliver`` returned (its acceptance)."""

    def __init__(self, name: str, target) -> None:
        self.name, self.target = name, target
        self.accepted: dict[int, float] = {}

    def deliver(self, event) -> None:
        self.target.deliver(event)
        if event.kind is EventKind.OUT_OF_TOLERANCE:
            self.accepted.setdefault(event.cycle, time.perf_counter())

    def observe(self, record) -> None:
        observe = getattr(self.target, "observe", None)
        if observe is not None:
            observe(record)

    def close(self) -> None:
        self.target.close()


class StampedCamera:
    def __init__(self, camera, grabs: list[float]) -> None:
        self.camera, self.grabs = camera, grabs

    def grab(self, timeout_s: float):
        frame = self.camera.grab(timeout_s)
        self.grabs.append(time.perf_counter())
        return frame

    def close(self) -> None:
        self.camera.close()


def _targets(bench) -> list[tuple[str, Stamped]]:
    ctx = RigContext(polarity=bench.rig.polarity, views=bench.rig.views, config_dir=Path("."))
    out = []
    for name, settings in (("modbus_server", {"port": 0, "measurements": True}),
                           ("log", {"level": "debug", "logger": "dropwatch.bench.alarm"})):
        reg = bench.registry.get("alarm", name)
        out.append((name, Stamped(name, reg.factory(reg.settings(**settings), ctx))))
    return out


def run(bench, events: int = 400, every: int = 5, pace_hz: float | None = None) -> dict:
    """Measure ``events`` alarms, one every ``every`` cycles; the figures per target."""
    targets = _targets(bench)
    grabs: list[float] = []
    per_cycle = len(bench.config.core.monitor.delays_us)
    tight = bench.config.core.monitor.tolerance.model_copy(
        update={"box_um": {"x": (1e9, 1e9 + 1), "y": (1e9, 1e9 + 1), "z": (1e9, 1e9 + 1)}})
    loose = bench.config.core.monitor.tolerance
    bench_rig = dataclasses.replace(bench.rig, alarms=targets)
    bench = dataclasses.replace(bench, rig=bench_rig)
    cycles = loop.WARMUP_CYCLES + events * every
    with loop.replay_monitor(bench) as (monitor, info):
        monitor.rig = dataclasses.replace(monitor.rig,
                                          camera=StampedCamera(monitor.rig.camera, grabs))
        base = monitor.monitor

        def on_cycle(record, stats) -> None:
            n = record.cycle + 1  # the next cycle's box: shrunk for every every-th cycle
            alarm = n >= loop.WARMUP_CYCLES and (n - loop.WARMUP_CYCLES) % every == 0
            monitor.monitor = base.model_copy(update={"tolerance": tight if alarm else loose})
            if pace_hz:
                time.sleep(max(0.0, 1.0 / pace_hz - record.timing_s["total_s"]))

        t0 = time.perf_counter()
        monitor.run(cycles, on_cycle=on_cycle)
        wall = time.perf_counter() - t0
        monitor.dispatcher.close()  # let the last events through before reading the stamps
    out = {"events": events, "every_cycles": every, "pace_hz": pace_hz, "cycles": cycles,
           "cycles_per_s": cycles / wall, "record": info["record"], "targets": {}}
    for name, target in targets:
        lat_ms = [1e3 * (t - grabs[(c + 1) * per_cycle - 1]) for c, t in target.accepted.items()
                  if (c + 1) * per_cycle - 1 < len(grabs)]
        a = np.array(lat_ms) if lat_ms else np.array([math.nan])
        out["targets"][name] = {"n": len(lat_ms), "p50_ms": float(np.median(a)),
                                "p99_ms": float(np.percentile(a, 99)),
                                "max_ms": float(np.max(a))}
    out["p99_ms"] = max(t["p99_ms"] for t in out["targets"].values())
    out["complete"] = all(t["n"] == events for t in out["targets"].values())
    return out


def run_both(bench, events: int) -> dict:
    """At a rig's rate (the target) and flat out (the worst case), ``events`` alarms each."""
    return {"rig_rate": run(bench, events, pace_hz=RIG_RATE_HZ), "flat_out": run(bench, events)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config", nargs="?", help="a simulated rig config (default: sim.yaml)")
    ap.add_argument("--events", type=int, default=400)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--pace-hz", type=float, default=None,
                    help=f"cycles per second (default: flat out; a rig: {RIG_RATE_HZ:g})")
    a = ap.parse_args(argv)
    bench = frames.setup(a.config, 16)
    try:
        result = run(bench, a.events, a.every, a.pace_hz)
    finally:
        bench.rig.close()
    for name, t in result["targets"].items():
        print(f"{name:14s} n={t['n']:4d}  p50 {t['p50_ms']:.3f} ms  p99 {t['p99_ms']:.3f} ms  "
              f"max {t['max_ms']:.3f} ms")
    print(f"loop {result['cycles_per_s']:.0f} cycles/s; target p99 ≤ {TARGET_P99_MS} ms: "
          f"{'met' if result['p99_ms'] <= TARGET_P99_MS else 'MISSED'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

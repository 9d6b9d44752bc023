"""The monitoring loop on a head of many nozzles: which nozzles it watches and where the stage
parks for them (:mod:`.loop_head_watch`), and one cycle of them (:class:`HeadMonitoring`).

Each cycle fires one of the monitored nozzles' firing patterns (``head.fire_every``: the
field's patterns, cut to the monitored nozzles, in turn; one pattern when every nozzle fires
at once), and per strobe delay: one frame, every droplet of each view
(:func:`dropwatch.monitor.locate_many.detect_all_views`), matched and traced back to the fired
nozzles (``locate_all``): one droplet per fired nozzle, ``Droplet.nozzle`` set. Each located
droplet is sized unless another droplet's centroid lies in its sizing window in either view
(the moments would sum both). Per nozzle: the velocity from its two delays, the tolerance checks
(the box taken at the nozzle's place from the field's centre, as if it stood there), and its
process (:class:`dropwatch.process.head_process.HeadProcess`). The head is watched in full
views: no tracking windows.
"""

from __future__ import annotations

import importlib
import logging
from dataclasses import replace
from typing import Sequence

import numpy as np

from dropwatch.geometry import stereo
from dropwatch.monitor.loop_head_watch import HeadWatch
from dropwatch.monitor.tolerance import cycle_events
from dropwatch.sizing.fitted_size import WINDOW_PX
from dropwatch.types import (CycleRecord, DetectStatus, Droplet, DropletStatus, Event, EventKind,
                             NozzleCycle, Velocity, ViewResult)

log = logging.getLogger(__name__)

CROWDED_WHY = "size: another droplet's centroid in its sizing window"


def pair_velocity(first: Droplet, second: Droplet) -> Velocity | None:
    """The velocity from two droplets of one nozzle (None unless both are located and it is
    finite: not measured, rather than out of tolerance)."""
    if first.status is not DropletStatus.OK or second.status is not DropletStatus.OK:
        return None
    v = stereo.velocity_m_s(first.position_um, second.position_um, first.delay_us,
                            second.delay_us)
    if not np.isfinite(v).all():
        return None
    return Velocity(*map(float, v))


def nozzle_velocities(nozzles: Sequence[tuple[str, Sequence[Droplet]]]
                      ) -> dict[str, Velocity | None]:
    """Each nozzle's velocity from its first two droplets, all nozzles in one array step (as
    :func:`pair_velocity` takes them one by one)."""
    ok = [n for n, d in nozzles
          if d[0].status is DropletStatus.OK and d[1].status is DropletStatus.OK]
    out: dict[str, Velocity | None] = dict.fromkeys((n for n, _ in nozzles), None)
    if not ok:
        return out
    by = dict(nozzles)
    first = np.array([(by[n][0].x_um, by[n][0].y_um, by[n][0].z_um) for n in ok])
    second = np.array([(by[n][1].x_um, by[n][1].y_um, by[n][1].z_um) for n in ok])
    v = stereo.velocity_m_s(first, second, by[ok[0]][0].delay_us, by[ok[0]][1].delay_us)
    for n, row in zip(ok, v.tolist()):
        if all(map(np.isfinite, row)):
            out[n] = Velocity(*row)
    return out


def crowded(droplet: Droplet, per_view: Sequence[Sequence[ViewResult]], half_px: float) -> bool:
    """Whether another droplet's centroid (any found in a view, matched or not) lies in
    ``droplet``'s sizing window (``2·half_px`` square) in either view."""
    own = {r.view: (r.u_px, r.v_px) for r in droplet.views}
    for results in per_view:
        for r in results:
            if not r.ok or r.view not in own:
                continue
            u, v = own[r.view]
            if (r.u_px, r.v_px) != (u, v) and abs(r.u_px - u) <= half_px \
                    and abs(r.v_px - v) <= half_px:
                return True
    return False


def _tagged(event: Event, nozzle: str) -> Event:
    return replace(event, message=f"nozzle {nozzle}: {event.message}",
                   details={"nozzle": nozzle, **event.details})


def nozzle_events(nozzle: str, droplets: Sequence[Droplet], velocity: Velocity | None,
                  shift_um, tolerance, cycle: int, t_s: float) -> list[Event]:
    """The tolerance events of one nozzle's droplets, each naming it; the box is checked on the
    first droplet moved by ``-shift_um`` (where it would be from a nozzle at the field's
    centre, as on a rig of one nozzle)."""
    first = droplets[0]
    if tolerance.box_um and first.status is DropletStatus.OK:
        first = replace(first, x_um=first.x_um - shift_um[0], y_um=first.y_um - shift_um[1],
                        z_um=first.z_um - shift_um[2])
    events = cycle_events([first, *droplets[1:]], velocity, tolerance, cycle, t_s)
    return [_tagged(e, nozzle) for e in events]


def _placeholder(nozzle: str, cycle: int, frame_index: int, t_s: float, delay_us: float,
                 status: DropletStatus, views, why: str) -> Droplet:
    results = tuple(ViewResult(v.name, DetectStatus.ERROR, message=why) for v in views)
    return Droplet(cycle=cycle, frame_index=frame_index, t_s=t_s, delay_us=delay_us,
                   status=status, views=results, nozzle=nozzle)


class HeadMonitoring:
    """One cycle of a head's monitored nozzles, on a :class:`dropwatch.monitor.loop.Monitor`'s
    rig, calibration, sizer and process. ``locator``: what has ``detect_all_views`` and
    ``locate_all`` (default: :mod:`dropwatch.monitor.locate_many`)."""

    def __init__(self, watch: HeadWatch, locator=None) -> None:
        self.watch = watch
        self.locator = locator or importlib.import_module("dropwatch.monitor.locate_many")
        self.shifts = dict(zip(watch.ids, watch.shifts_um))

    def cycle(self, monitor, cycle: int) -> CycleRecord:
        t0 = monitor.clock()
        timing = {"capture_s": 0.0, "detect_s": 0.0, "locate_s": 0.0, "size_s": 0.0}
        sizer = monitor.sizer if monitor.sizer is not None and monitor.sizer.due(cycle) else None
        per_delay: list[dict[str, Droplet]] = []
        strays: list[Droplet] = []
        events: list[Event] = []
        patterns = self.watch.patterns
        fired = patterns[cycle % len(patterns)]
        refused = self._select(monitor, fired, cycle, t0) if len(patterns) > 1 else None
        for delay_us in monitor.monitor.delays_us:
            if refused is not None:  # never a droplet of another pattern taken for this one's
                events += [refused] if delay_us == monitor.monitor.delays_us[0] else []
                per_delay.append(self._all(fired, cycle, -1, t0, delay_us,
                                           DropletStatus.UNDETECTED, monitor.rig.views,
                                           f"strobe: {refused.details['error']}"))
                continue
            ta = monitor.clock()
            frame, fault = monitor._grab(delay_us, cycle)
            timing["capture_s"] += monitor.clock() - ta
            if frame is None:
                events += [fault] if fault else []
                per_delay.append(self._all(fired, cycle, -1, monitor.clock(), delay_us,
                                           DropletStatus.NO_FRAME, monitor.rig.views,
                                           "no frame"))
                continue
            verdict, event = monitor._check_trigger(frame, cycle)
            events += [event] if event else []
            if verdict is not None and verdict.mismatch:  # never a position from another flash
                per_delay.append(self._all(fired, cycle, frame.index, frame.t_s, frame.delay_us,
                                           DropletStatus.WRONG_FLASH, monitor.rig.views,
                                           f"not its flash ({verdict.agreement.value})"))
                continue
            found, found_strays, frame_events = self._frame(monitor, frame, fired, cycle, sizer,
                                                           timing)
            per_delay.append(found)
            strays += found_strays
            events += frame_events
        nozzles = [(n, [d[n] for d in per_delay]) for n in fired]
        velocities = nozzle_velocities(nozzles)
        tolerance = monitor.monitor.tolerance
        for n, d in nozzles:
            events += nozzle_events(n, d, velocities[n], self.shifts[n], tolerance, cycle, t0)
        process = monitor.process
        rows = [(n, d, velocities[n]) for n, d in nozzles]
        head, head_sample, samples = ([], None), None, {}
        try:
            head = process.head_droplets(rows)
            in_flight = (monitor.dispatcher.corrections_in_flight()
                         if monitor.dispatcher else 0)
            head_sample, samples, process_events = process.observe(
                rows, cycle, t0, corrections_in_flight=in_flight, head=head)
            events += process_events
        except Exception as exc:  # a broken policy must not stop monitoring
            log.exception("process statistics failed at cycle %d", cycle)
            events.append(Event(EventKind.PLUGIN_FAULT, cycle=cycle, t_s=t0,
                                message=f"process/correction policy failed: "
                                        f"{type(exc).__name__}: {exc}",
                                details={"error": str(exc), "role": "policy"}))
        cycles = tuple(NozzleCycle(n, tuple(d), velocities[n], samples.get(n), process.fault(n))
                       for n, d in nozzles)
        timing["total_s"] = monitor.clock() - t0
        return CycleRecord(cycle=cycle, t_s=t0, droplets=tuple(x for c in cycles
                                                                for x in c.droplets),
                           velocity=head[1], events=tuple(events), timing_s=timing,
                           process=head_sample, nozzles=cycles, strays=tuple(strays))

    @staticmethod
    def _all(fired, cycle, frame_index, t_s, delay_us, status, views, why
             ) -> dict[str, Droplet]:
        return {n: _placeholder(n, cycle, frame_index, t_s, delay_us, status, views, why)
                for n in fired}

    @staticmethod
    def _select(monitor, fired, cycle: int, t_s: float) -> Event | None:
        """Fire pattern ``fired`` this cycle; the plugin_fault when the strobe refuses."""
        try:
            monitor.rig.strobe.select_nozzles(list(fired))
            return None
        except Exception as exc:
            return Event(EventKind.PLUGIN_FAULT, cycle=cycle, t_s=t_s,
                         message=f"strobe select_nozzles({', '.join(fired)}) failed: "
                                 f"{type(exc).__name__}: {exc}; this cycle is not measured",
                         details={"error": f"{type(exc).__name__}: {exc}", "role": "strobe",
                                  "nozzles": list(fired)})

    def _frame(self, monitor, frame, fired, cycle: int, sizer, timing):
        """One frame's droplet per fired nozzle, its strays and its events (ambiguities)."""
        rig, w = monitor.rig, self.watch
        tb = tc = monitor.clock()
        try:
            per_view = self.locator.detect_all_views(rig.detector, frame.image, rig.views,
                                                     rig.polarity)
            tc = monitor.clock()
            located = self.locator.locate_all(per_view, monitor.pair, w.layout, w.reference_um,
                                              fired, cycle=cycle, frame=frame, search="full")
        except Exception as exc:  # a matcher's fault is this frame's, not the run's
            log.exception("locating the head's droplets failed at cycle %d", cycle)
            return (self._all(fired, cycle, frame.index, frame.t_s, frame.delay_us,
                              DropletStatus.UNDETECTED, rig.views,
                              f"locate: {type(exc).__name__}: {exc}"), [], [])
        td = monitor.clock()
        timing["detect_s"] += tc - tb
        timing["locate_s"] += td - tc
        found = {d.nozzle: d for d in located.droplets}
        if sizer is not None:
            half = getattr(getattr(sizer, "sizer", None), "window_px", WINDOW_PX) / 2
        out = {}
        for n in fired:
            d = found.get(n)
            if d is None:  # the matcher owes one droplet per fired nozzle: said, not guessed
                d = _placeholder(n, cycle, frame.index, frame.t_s, frame.delay_us,
                                 DropletStatus.UNDETECTED, rig.views, "locate: no droplet")
            elif sizer is not None and d.status is DropletStatus.OK:
                if crowded(d, per_view, half):
                    d.__dict__.update(size_why=CROWDED_WHY)  # the loop's own, as the sizer's
                else:
                    d = sizer.sized(d, frame.image, rig.views, d.views)
            out[n] = d
        if sizer is not None:
            timing["size_s"] += monitor.clock() - td
        events = []
        if located.ambiguities:
            nozzles = [n for n in fired if out[n].status is DropletStatus.AMBIGUOUS]
            events.append(Event(EventKind.DETECTOR_FAILURE, cycle=cycle, t_s=frame.t_s,
                                message=f"at {frame.delay_us:g} µs: ambiguous: "
                                        f"{'; '.join(located.ambiguities)}",
                                details={"delay_us": frame.delay_us, "nozzles": nozzles,
                                         "ambiguities": list(located.ambiguities)}))
        return out, list(located.strays), events

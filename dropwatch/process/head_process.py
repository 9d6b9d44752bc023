"""The process of a head's monitored nozzles: one :class:`NozzleProcess` per nozzle (its
statistics, control charts, tolerance, health: ``nozzle_fault`` and ``process_drift`` name it in
``details["nozzle"]``) and one for the head, which alone may correct.

Why the head corrects and a nozzle does not: a head offset moves every nozzle at once, so it is
corrected from the monitored nozzles together. The head's process sees, per cycle, the mean of
the nozzles' droplets, each shifted by its nozzle's place from the field's centre (so every
nozzle stands where a rig of one nozzle has its nozzle), and their mean velocity: its landing
error is the nozzles' mean landing error and the policy corrects the head by it (the drive too:
one waveform for the head). Nozzles with a fault (clogged, missing) and those not located in a
cycle are left out of that cycle's mean; one that drops out moves the mean by its own deviation
over the number of nozzles. With firing patterns (``head.fire_every``) the patterns take turns,
and a subgroup of a whole number of turns keeps the mean steady. A single nozzle's drift shows
as its own ``process_drift`` (a speed drift there is the drive trim the survey proposes for
heads that take them), never as a correction.
The correction machinery is the one-nozzle rig's: the head's process is a NozzleProcess with the
policy, the confirmed correction is told to every process (their charts take it out).

Without a process section only the nozzles' health is watched (the section's defaults): a dead
nozzle of a head is an alarm whether or not the process is modelled. Pure.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dropwatch.config import ProcessSection
from dropwatch.process.nozzle_health import NozzleHealth
from dropwatch.process.nozzle_process import NozzleProcess
from dropwatch.types import (Droplet, DropletStatus, Event, ProcessSample, Velocity,
                             sized_mean)

HEAD = "head"  # the head's process's name in events and the record (never a nozzle id: no digit)


class HeadProcess:
    """Per-nozzle processes for ``ids`` (``shifts_um`` (N, 3): each nozzle's place from the
    field's centre, stage frame) and the head's, which has ``policy``. ``section`` None: health
    only."""

    def __init__(self, section: ProcessSection | None, ids: Sequence[str], shifts_um,
                 policy=None) -> None:
        self.section = section
        self.ids = tuple(ids)
        self.shifts_um = {i: np.asarray(o, dtype=float)
                          for i, o in zip(self.ids, np.asarray(shifts_um, dtype=float))}
        self.nozzle = self.label = HEAD
        self.policy = policy
        if section is None:
            self.head = None
            self.processes = {}
            self.healths = {i: NozzleHealth(ProcessSection(nozzle=i)) for i in self.ids}
        else:
            self.head = NozzleProcess(section.model_copy(update={"nozzle": HEAD}), policy)
            self.head.label = HEAD
            self.processes = {i: NozzleProcess(section.model_copy(update={"nozzle": i}))
                              for i in self.ids}
            self.healths = {i: p.health for i, p in self.processes.items()}

    # -- what the run summary and the console read, as of a NozzleProcess --------------------

    @property
    def offset_um(self) -> list[float]:
        return self.head.offset_um if self.head is not None else [0.0, 0.0]

    @property
    def drive_offset_V(self) -> float:
        return self.head.drive_offset_V if self.head is not None else 0.0

    def summary(self) -> dict[str, dict[str, float]]:
        """The head's statistics since the baseline (see NozzleProcess.summary)."""
        return self.head.summary() if self.head is not None else {}

    def fault(self, nozzle: str) -> str:
        """The nozzle's health fault: "" (none), "clogged" or "missing"."""
        h = self.healths[nozzle]
        return "clogged" if h.clogged else "missing" if h.sparse else ""

    def take_correction(self, total_um, drive_V: float) -> None:
        """The head's correction in effect: every nozzle moved by it."""
        for p in (self.head, *self.processes.values()):
            if p is not None:
                p.take_correction(total_um, drive_V)

    # -- one cycle ----------------------------------------------------------------------------

    def observe(self, nozzles: Sequence[tuple[str, Sequence[Droplet], Velocity | None]],
                cycle: int, t_s: float, corrections_in_flight: int = 0, head=None
                ) -> tuple[ProcessSample | None, dict[str, ProcessSample | None], list[Event]]:
        """The head's sample, each nozzle's, and the events: ``nozzles`` holds (id, its
        droplets one per delay, its velocity) for every monitored nozzle, in order; ``head``:
        :meth:`head_droplets` of them, when the caller has it already."""
        events: list[Event] = []
        samples: dict[str, ProcessSample | None] = {}
        if self.head is None:
            for nozzle, droplets, _ in nozzles:
                fault = self.healths[nozzle].observe(droplets[0].status)
                if fault is not None:
                    events.append(fault.event(nozzle, cycle, t_s, f"nozzle {nozzle}"))
                samples[nozzle] = None
            return None, samples, events
        # The head first: a correction it proposes now makes every nozzle's next cycles settle.
        droplets, velocity = head or self.head_droplets(nozzles)
        head_sample, head_events = self.head.observe(droplets, velocity, cycle, t_s,
                                                     corrections_in_flight)
        for nozzle, droplets, velocity in nozzles:
            p = self.processes[nozzle]
            p.hold_until(self.head.settle_until)
            samples[nozzle], nozzle_events = p.observe(droplets, velocity, cycle, t_s,
                                                       corrections_in_flight)
            events += nozzle_events
        return head_sample, samples, head_events + events

    def head_droplets(self, nozzles) -> tuple[list[Droplet], Velocity | None]:
        """The head's droplet per delay and velocity: the mean of the nozzles located at both
        delays and without a fault, each shifted by its place; ``missing`` when no nozzle
        jetted, ``undetected`` (no verdict) when some did but none was measured whole."""
        taken = [(n, d, v) for n, d, v in nozzles
                 if v is not None and all(x.status is DropletStatus.OK for x in d)
                 and not self.fault(n)]
        first = nozzles[0][1]
        if not taken:
            missing = all(d[0].status is DropletStatus.MISSING for _, d, _ in nozzles)
            status = DropletStatus.MISSING if missing else DropletStatus.UNDETECTED
            return [Droplet(cycle=x.cycle, frame_index=x.frame_index, t_s=x.t_s,
                            delay_us=x.delay_us, status=status, nozzle=HEAD)
                    for x in first], None
        out = []
        shift = np.mean([self.shifts_um[n] for n, _, _ in taken], axis=0)
        for k, x in enumerate(first):
            at = [d[k] for _, d, _ in taken]
            # the mean of (position − shift): the mean position less the mean shift
            shifted = np.array([sum(d.x_um for d in at), sum(d.y_um for d in at),
                                sum(d.z_um for d in at)]) / len(at) - shift
            out.append(Droplet(cycle=x.cycle, frame_index=at[0].frame_index, t_s=at[0].t_s,
                               delay_us=at[0].delay_us, status=DropletStatus.OK,
                               x_um=float(shifted[0]), y_um=float(shifted[1]),
                               z_um=float(shifted[2]),
                               residual_px=sum(d.residual_px for d in at) / len(at),
                               volume_pl=sized_mean(at, "volume_pl"),
                               diameter_um=sized_mean(at, "diameter_um"), nozzle=HEAD))
        n = len(taken)
        return out, Velocity(sum(v.vx_m_s for _, _, v in taken) / n,
                             sum(v.vy_m_s for _, _, v in taken) / n,
                             sum(v.vz_m_s for _, _, v in taken) / n)


def for_config(core, ids: Sequence[str], shifts_um, policy=None) -> HeadProcess:
    """The process of a head's monitored nozzles (health only without a process section)."""
    return HeadProcess(core.process, ids, shifts_um, policy)

"""Whether a nozzle still jets: a clog (``clog_cycles`` cycles in a row without a droplet) or a
nozzle that misses more than ``max_missing_fraction`` of its droplets over a window. No
correction fixes either, so each is an alarm for the operator, raised once per fault. Pure."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from dropwatch.config import ProcessSection
from dropwatch.types import DropletStatus, Event, EventKind


@dataclass(frozen=True)
class Fault:
    fault: str  # "clogged" or "missing"
    message: str
    details: dict

    def event(self, nozzle: str, cycle: int, t_s: float, label: str) -> Event:
        """Its ``nozzle_fault`` event: the message begins with ``label`` (``nozzle A5``),
        ``details`` name the nozzle and the fault."""
        return Event(EventKind.NOZZLE_FAULT, cycle=cycle, t_s=t_s,
                     message=f"{label}: {self.message}",
                     details={"nozzle": nozzle, "fault": self.fault, **self.details})


class NozzleHealth:
    def __init__(self, section: ProcessSection) -> None:
        self.section = section
        self._run = 0  # cycles in a row without a droplet
        self._window: deque[bool] = deque(maxlen=section.missing_window_cycles)
        self._missing = 0  # missing cycles in the window
        self.clogged = self.sparse = False

    def observe(self, status: DropletStatus) -> Fault | None:
        """The fault that the cycle's first droplet (by its status) raises, if any."""
        if status not in (DropletStatus.OK, DropletStatus.MISSING):
            return None  # no frame, or undetected: says nothing of the nozzle
        s = self.section
        missing = status is DropletStatus.MISSING
        self._run = self._run + 1 if missing else 0
        if len(self._window) == self._window.maxlen:
            self._missing -= self._window[0]
        self._window.append(missing)
        self._missing += missing
        if self._run >= s.clog_cycles and not self.clogged:
            self.clogged = True
            return Fault("clogged", f"clogged: no droplet in {self._run} cycles in a row",
                         {"cycles": self._run})
        if not missing and self.clogged:
            # cleared: the clog's cycles say nothing of how often the nozzle misses now
            self.clogged = False
            self._window.clear()
            self._missing = 0
        if len(self._window) < self._window.maxlen:
            return None
        fraction = self._missing / len(self._window)
        if fraction <= s.max_missing_fraction:
            self.sparse = False
        elif not self.sparse and not self.clogged:
            self.sparse = True
            return Fault("missing", f"misses {fraction:.0%} of its droplets over "
                         f"{len(self._window)} cycles (max_missing_fraction "
                         f"{s.max_missing_fraction:g})", {"missing_fraction": fraction})
        return None

"""What the status line and the end-of-run summary show of a run: counts, events, cycle times,
the landing error the process scored and the last measured droplet volume."""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from dataclasses import dataclass, field

from dropwatch.nozzles import parse_nozzle_id
from dropwatch.types import CycleRecord, DropletStatus, EventKind, NozzleCycle

UNUSABLE = (DropletStatus.NO_FRAME, DropletStatus.WRONG_FLASH)


@dataclass
class RunStats:
    """What the status line and the summary show."""

    cycles: int = 0
    droplets: int = 0
    located: int = 0
    no_frame: int = 0  # droplets whose frame the camera could not give (or was not its flash)
    last_fault: str = ""  # the last camera_fault's message, for the end-of-run line
    events: Counter = field(default_factory=Counter)
    started_s: float = field(default_factory=time.monotonic)
    last: CycleRecord | None = None
    # Cycle times of the most recent cycles (bounded, so a run of days keeps flat memory).
    total_s: deque = field(default_factory=lambda: deque(maxlen=100_000))

    # Cycles whose landing error is known (process section, target set) and steady (no
    # correction settling), as the process report scores them.
    landed: int = 0
    landing_error_sq_um2: float = 0.0
    landing_error_max_um: float = 0.0
    volume_pl: float = math.nan  # the last sized cycle's mean droplet volume
    # On a head: each monitored nozzle's last cycle (a pattern fires some nozzles per cycle)
    latest: dict[str, NozzleCycle] = field(default_factory=dict)

    def add(self, record: CycleRecord) -> None:
        p = record.process
        if p is not None and not p.settling and p.error_x_um == p.error_x_um:  # not NaN
            e2 = p.error_x_um * p.error_x_um + p.error_y_um * p.error_y_um
            self.landed += 1
            self.landing_error_sq_um2 += e2
            self.landing_error_max_um = max(self.landing_error_max_um, math.sqrt(e2))
        volume = record.volume_pl
        if volume == volume:
            self.volume_pl = volume
        self.cycles += 1
        self.droplets += len(record.droplets)
        self.located += sum(d.status is DropletStatus.OK for d in record.droplets)
        self.no_frame += sum(d.status in UNUSABLE for d in record.droplets)
        for e in record.events:
            if e.kind is EventKind.CAMERA_FAULT:
                self.last_fault = e.message
        self.events.update(e.kind.value for e in record.events)
        if record.nozzles:
            fresh = any(c.nozzle not in self.latest for c in record.nozzles)
            self.latest.update((c.nozzle, c) for c in record.nozzles)
            if fresh:  # in the head's order: rows, then numbers
                self.latest = dict(sorted(self.latest.items(),
                                          key=lambda kv: parse_nozzle_id(kv[0])))
        self.total_s.append(record.timing_s["total_s"])
        self.last = record

    @property
    def every_frame_failed(self) -> bool:
        """No droplet of the run had a frame: the camera gave nothing usable at all."""
        return self.droplets > 0 and self.no_frame == self.droplets

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self.started_s

    @property
    def droplets_per_s(self) -> float:
        return self.droplets / self.elapsed_s if self.elapsed_s > 0 else 0.0

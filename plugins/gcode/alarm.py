"""The gcode alarm target: the configured template per event kind, and corrections as clamped,
rate-limited offsets (``offset_template``) and drive-voltage steps (``drive_template``). Nothing
from an event's text is ever sent: templates are fixed at config time and filled with numbers
only. A correction sends the offset lines only when its head step is not zero and the drive
lines only when its voltage step is not zero, both after clamping.

Delivery is at least once (the core retries what raised). A redelivered event that was already
acknowledged is skipped by its ``event_id``; a retried one that was not is sent again exactly as
rendered the first time (every line: a template may set modal state a later line relies on), so
a retried correction is not counted twice in the running offset or drive-voltage change.
"""

from __future__ import annotations

import logging
import time
from typing import Callable

from dropwatch.api import (Event, EventKind, Governor, RecentEvents, RigContext,
                           correction_numbers, units)

from .axes import AxisMap
from .link import acquire, release
from .settings import GcodeAlarmSettings
from .templates import render

log = logging.getLogger(__name__)
REMEMBERED_EVENTS = 1000


class GcodeAlarm:
    def __init__(self, settings: GcodeAlarmSettings, context: RigContext,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.settings = settings
        self._axes = AxisMap(settings.axes_map)
        self._offset_template = settings.offset_lines_template() if settings.corrections else None
        self._drive_template = settings.drive_template if settings.corrections else None
        self.governor = Governor(max_step_um=settings.max_step_um,
                                 max_offset_um=settings.max_offset_um,
                                 min_interval_s=settings.min_interval_s,
                                 base_offset_um=settings.base_offset_um, clock=clock,
                                 max_drive_step_V=settings.max_drive_step_V,
                                 max_drive_offset_V=settings.max_drive_offset_V)
        self._link = acquire(context, settings)
        self._done = RecentEvents(REMEMBERED_EVENTS)
        self._inflight: tuple[str | None, list[str]] | None = None
        self._warned_no_drive = False

    def deliver(self, event: Event) -> None:
        event_id = event.details.get("event_id")
        if event_id in self._done:
            return  # acknowledged before: acting again would pause or offset twice
        if self._inflight is not None and event_id is not None and self._inflight[0] == event_id:
            lines = self._inflight[1]
            if event.kind is EventKind.CORRECTION:
                self.governor.touch()
        else:
            lines = self._plan(event)
            if not lines:
                return  # not configured, dropped by the rate limit, or nothing to correct
            self._inflight = (event_id, lines)
        self._send(event, lines)
        self._inflight = None
        self._done.add(event_id)

    def close(self) -> None:
        release(self._link)

    def _plan(self, event: Event) -> list[str] | None:
        s = self.settings
        if event.kind is EventKind.CORRECTION:
            return self._plan_correction(event) if self._offset_template else None
        template = s.on_event.get(event.kind.value)
        return render(template, {"cycle": int(event.cycle), "tool": s.tool}) if template else None

    def _plan_correction(self, event: Event) -> list[str] | None:
        s = self.settings
        try:
            *d_stage, d_drive = correction_numbers(event.details).values()
        except ValueError as exc:
            log.error("%s: correction of cycle %d dropped: %s", s.port, event.cycle, exc)
            return None
        if d_drive != 0.0 and self._drive_template is None:
            if not self._warned_no_drive:  # every correction may carry one: say it once
                log.warning("%s: correction of cycle %d has a drive-voltage step of %+.3f V that "
                            "is not sent: set drive_template to send drive-voltage steps (only "
                            "the head offset is sent; this is logged once)", s.port, event.cycle,
                            d_drive)
                self._warned_no_drive = True
            d_drive = 0.0  # not sent, so not counted in the running drive change either
        step, why = self.governor.admit(self._axes.to_printer(d_stage), d_drive_V=d_drive)
        if step is None:
            log.info("%s: correction of cycle %d not sent: %s", s.port, event.cycle, why)
            return None
        if step.clamped:
            log.warning("%s: correction of cycle %d cut to %s µm, %+.3f V (max_step_um %g, "
                        "max_offset_um %g, max_drive_step_V %g, max_drive_offset_V %g)",
                        s.port, event.cycle, {a: round(v, 3) for a, v in step.d_um.items()},
                        step.d_drive_V, s.max_step_um, s.max_offset_um, s.max_drive_step_V,
                        s.max_drive_offset_V)
        values: dict[str, object] = {"cycle": int(event.cycle), "tool": s.tool,
                                     "d_drive_V": step.d_drive_V,
                                     "drive_offset_V": step.drive_offset_V}
        for axis in "XYZ":
            values[f"d{axis.lower()}_mm"] = units.um_to_mm(step.d_um[axis])
            values[f"offset_{axis.lower()}_mm"] = units.um_to_mm(step.offset_um[axis])
        lines = render(self._offset_template, values) if step.moves_head else []
        if step.changes_drive:
            lines += render(self._drive_template, values)
        return lines

    def _send(self, event: Event, lines: list[str]) -> None:
        s = self.settings
        if event.kind is not EventKind.CORRECTION:
            waiting_on = self._link.paused_by()
            if waiting_on is not None:  # already stopped by us; a queue of stale pauses would
                log.warning("%s: %s of cycle %d not sent: the printer still waits for the user "
                            "after %r", s.port, event.kind.value, event.cycle, waiting_on)
                return  # ...stop the print again right after the operator resumes it
        for i, line in enumerate(lines):
            response = self._link.command(line, s.timeout_s, s.max_wait_s)
            if response.errors:  # acknowledged but refused: sending it again changes nothing
                log.error("%s: the printer refused %r (%s of cycle %d): %s", s.port, line,
                          event.kind.value, event.cycle, response.errors[0])
            if response.paused and i + 1 < len(lines):
                log.warning("%s: %r waits for the user; the rest of the template (%s) is not "
                            "sent", s.port, line, lines[i + 1:])
                return

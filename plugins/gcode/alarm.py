"""The gcode alarm target: the configured template per event kind, and corrections as the
core plans them (clamped, numbered, counted once the printer confirmed them) sent as offsets
(``offset_template``) and drive-voltage steps (``drive_template``). Nothing from an event's text
is ever sent: templates are fixed at config time and filled with numbers only.

A printer that answers a line with ``Error:`` or ``Unknown command`` has refused it: the event
is reported refused (:class:`TargetRefused`), never counted as done. Delivery is at least once
(the core retries what raised): a redelivered event that was already acknowledged is skipped by
its ``event_id``; a retried correction is the same command (same numbers) and the preset
templates are absolute, so sending it again is harmless. Marlin and RRF report their offset
(:mod:`.offset_readback`): the core checks its ledger against it when it first reaches them.
"""

from __future__ import annotations

import logging

from dropwatch.api import (CorrectionCommand, CorrectionSpec, Event, EventKind, OffsetReading,
                           RecentEvents, RigContext, TargetRefused, units)

from . import offset_readback
from .axes import AxisMap
from .link import acquire, release
from .settings import GcodeAlarmSettings
from .templates import OFFSET_FIELDS as OFFSET_SAMPLE
from .templates import placeholders, render

log = logging.getLogger(__name__)
REMEMBERED_EVENTS = 1000


class GcodeAlarm:
    def __init__(self, settings: GcodeAlarmSettings, context: RigContext) -> None:
        self.settings = s = settings
        self._axes = AxisMap(s.axes_map)
        self._offset_template = s.offset_lines_template() if s.corrections else None
        self._drive_template = s.drive_template if s.corrections else None
        self.correction_spec = None
        if s.corrections:
            used = placeholders(self._offset_template) | placeholders(s.drive_template or "")
            self.correction_spec = CorrectionSpec(
                mode=s.correction_mode(), head=True, drive=s.drive_template is not None,
                max_step_um=s.max_step_um, max_offset_um=s.max_offset_um,
                max_drive_step_V=s.max_drive_step_V, max_drive_offset_V=s.max_drive_offset_V,
                min_interval_s=s.min_interval_s,
                base_offset_um=self._axes.to_stage(dict(zip("XYZ", s.base_offset_um))),
                dedupes_seq="seq" in used,
                # lines sent one by one: the head's line read back says nothing of the others
                atomic=len(render(self._offset_template, OFFSET_SAMPLE)) == 1
                and s.drive_template is None)
        self._link = acquire(context, s)
        self._done = RecentEvents(REMEMBERED_EVENTS)

    def deliver(self, event: Event) -> None:
        if event.kind is EventKind.CORRECTION:
            return  # corrections come through apply_correction, if this target takes them
        event_id = event.details.get("event_id")
        if event_id in self._done:
            return  # acknowledged before: acting again would pause twice
        template = self.settings.on_event.get(event.kind.value)
        if template:
            lines = render(template, {"cycle": int(event.cycle), "tool": self.settings.tool})
            self._send(event.kind.value, event.cycle, lines, check_paused=True)
        self._done.add(event_id)

    def apply_correction(self, command: CorrectionCommand) -> None:
        """Send one planned correction; returns once the printer acknowledged every line."""
        s = self.settings
        values: dict[str, object] = {"cycle": int(command.cycle), "tool": s.tool,
                                     "seq": command.seq, "d_drive_V": command.d_drive_V,
                                     "drive_offset_V": command.drive_offset_V}
        step, offset = self._axes.to_printer(command.step_um), self._axes.to_printer(
            command.offset_um)
        for axis in "XYZ":
            values[f"d{axis.lower()}_mm"] = units.um_to_mm(step[axis])
            values[f"offset_{axis.lower()}_mm"] = units.um_to_mm(offset[axis])
        lines = render(self._offset_template, values) if command.moves_head else []
        if command.changes_drive and self._drive_template is not None:
            lines += render(self._drive_template, values)
        self._send(f"correction {command.seq}", command.cycle, lines, check_paused=False)

    def read_offset(self) -> OffsetReading | None:
        """The printer's offset read back (Marlin ``M503``'s M206 line, RRF ``G10 P<tool>``),
        in stage axes; None where the firmware cannot report it over serial (Klipper)."""
        s = self.settings
        report = offset_readback.read_offset(self._link, s.flavor, s.tool, s.timeout_s)
        if report is None or set(report.offset_um) != set("XYZ"):
            return None  # not readable here, or partly (a delta's Z alone): not a reading
        return OffsetReading(self._axes.to_stage(report.offset_um), report.resolution_um)

    def close(self) -> None:
        release(self._link)

    def _send(self, what: str, cycle: int, lines: list[str], check_paused: bool) -> None:
        s = self.settings
        if check_paused:
            waiting_on = self._link.paused_by()
            if waiting_on is not None:  # already stopped by us; a queue of stale pauses would
                log.warning("%s: %s of cycle %d not sent: the printer still waits for the user "
                            "after %r", s.port, what, cycle, waiting_on)
                return  # ...stop the print again right after the operator resumes it
        for i, line in enumerate(lines):
            response = self._link.command(line, s.timeout_s, s.max_wait_s)
            if response.errors:  # acknowledged but refused: sending it again changes nothing
                raise TargetRefused(f"{s.port}: the printer refused {line!r} ({what} of cycle "
                                    f"{cycle}): {response.errors[0]}")
            if response.paused and i + 1 < len(lines):
                log.warning("%s: %r waits for the user; the rest of the template (%s) is not "
                            "sent", s.port, line, lines[i + 1:])
                return

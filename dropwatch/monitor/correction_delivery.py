"""Corrections to one target, exactly once: planned, numbered and counted by the core.

The delivery thread of a target that takes corrections (``correction_spec``) hands each
``correction`` event to its :class:`CorrectionChannel`, which

1. on first contact reads the printer's offset back where the target can (``read_offset``):
   a new ledger takes it as its base, an existing one is checked against it and the printer
   wins a disagreement (said in a ``plugin_fault``); a target that cannot read starts from its
   configured base, and from the ledger's totals after a restart, so nothing jumps;
2. clamps the step to the target's limits around the confirmed total, numbers it, waits out the
   target's ``min_interval_s`` (never drops it), and writes it to the ledger as in doubt;
3. calls ``apply_correction``: applied (confirmed, row removed, one transaction), refused
   (:class:`TargetRefused`: parked, not counted), or a link error (an ``OSError``: the worker
   retries; the command stays in doubt);
4. resolves a command in doubt (a retry, or one a crash left) before anything else: an
   absolute command, or one the printer deduplicates by ``seq``, is sent again unchanged; a
   relative one is read back (applied: confirmed without sending; not applied: sent again),
   and without a readback (or for a drive-only step, which the offset cannot show) it is
   parked, never sent twice.

Every outcome is a :class:`CorrectionResult` for the loop: the totals the printer now holds
because of dropwatch, which the process takes as the correction in effect.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Callable

from dropwatch.monitor import failpoints
from dropwatch.process.correction_limits import ZERO, clamp_step, correction_numbers
from dropwatch.storage.correction_ledger import CorrectionLedger, LedgerState
from dropwatch.types import (CorrectionCommand, CorrectionSpec, Event, OffsetReading,
                             TargetRefused)

log = logging.getLogger(__name__)

AGREE_UM = 0.05  # a readback within its resolution plus this agrees (float print/parse dust)


@dataclass(frozen=True)
class CorrectionResult:
    """What became of one correction: ``applied`` or not, and the totals (stage axes, µm, about
    the base; drive change, V) the printer holds because of dropwatch afterwards. ``fault``: a
    message for a ``plugin_fault`` (refused, parked in doubt, printer disagreed), or ''."""

    target: str
    nozzle: str
    event_id: str | None
    applied: bool
    total_um: tuple[float, float, float]
    drive_V: float
    message: str
    fault: str = ""


class Pending(Exception):
    """Not now: the correction waits (rate limit) and the worker comes back to it."""


def _near(a, b, tolerance_um: float) -> bool:
    return all(abs(x - y) <= tolerance_um for x, y in zip(a, b))


class CorrectionChannel:
    def __init__(self, name: str, target: Any, spec: CorrectionSpec, ledger: CorrectionLedger,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.name, self.target, self.spec, self.ledger = name, target, spec, ledger
        self._clock = clock
        self.state: LedgerState | None = ledger.load(name)
        self._contacted = False
        self._last_sent_s: float | None = None
        self._read = getattr(target, "read_offset", None)
        self._sent: set[int] = set()  # the commands this run has sent (tried to)
        self._warned: set[str] = set()  # the parts of corrections this target never sends

    # -- what the loop asks at start ------------------------------------------------------------

    def totals(self) -> tuple[tuple[float, float, float], float]:
        """The confirmed totals (µm, V) as the ledger holds them now."""
        if self.state is None:
            return (0.0, 0.0, 0.0), 0.0
        return self.state.total_um, self.state.drive_V

    # -- one correction -------------------------------------------------------------------------

    def handle(self, row: int | None, event: Event) -> CorrectionResult:
        """Deliver correction ``event`` (outbox row ``row``). Raises OSError on a link error
        (retry), :class:`Pending` while the rate limit holds it, any other exception for a bug
        in the target (the worker retries, then :meth:`abandon`)."""
        event_id = event.details.get("event_id")
        doubt = self.state.doubt if self.state is not None else None
        if doubt is not None and (self.state.doubt_row == row or doubt.event_id == event_id):
            return self._resolve(row, doubt, self._contact())
        try:  # before any contact: a correction that cannot be sent costs the printer nothing
            numbers = correction_numbers(event.details)
        except ValueError as exc:
            return self._settle(row, event, f"refused: {exc}", "")
        news = self._contact()
        state = self.state
        self._warn_left_out(event.cycle, numbers)
        nozzle = str(event.details.get("nozzle", state.nozzle))
        plan = clamp_step(self.spec, state.total_um, state.drive_V,
                          (numbers["dx_um"], numbers["dy_um"], numbers["dz_um"]),
                          numbers["d_drive_V"])
        if plan.nothing:
            why = plan.why or "nothing to send for the parts this target takes"
            self.ledger.settle(self.name, state, None, why)
            if row is not None:
                self.ledger.outbox.remove(row)
            return self._result(event_id, False, f"not sent: {why}", news)
        self._hold_for_interval()
        command = CorrectionCommand(
            seq=state.last_seq + 1, nozzle=nozzle, cycle=event.cycle, event_id=event_id,
            step_um=plan.step_um,
            offset_um=tuple(o + d for o, d in zip(state.offset_um, plan.step_um)),
            d_drive_V=plan.d_drive_V, drive_offset_V=state.drive_V + plan.d_drive_V,
            clamped=plan.clamped)
        if plan.clamped:
            log.warning("%s: correction of cycle %d %s", self.name, event.cycle, plan.why)
        self.state = self.ledger.begin(self.name, state, command, row)
        return self._send(row, command, news)

    def abandon(self, row: int | None, event: Event, reason: str) -> CorrectionResult:
        """The worker gives up on this correction (the target kept failing): parked, and not
        counted (a relative step that may have applied is said to be in doubt)."""
        return self._settle(row, event, reason, "")

    # -- the steps ------------------------------------------------------------------------------

    def _contact(self) -> str:
        """First contact: the base, or the ledger checked against the printer. Returns news for
        a plugin_fault (the printer disagreed), or ''."""
        if self._contacted:
            return ""
        reading: OffsetReading | None = self._read() if self._read is not None else None
        if reading is None:
            self._read = None  # this printer cannot report its offset: never asked again
        news = ""
        if self.state is None:
            base = reading.offset_um if reading is not None else self.spec.base_offset_um
            self.state = LedgerState(base_um=tuple(map(float, base)))
            self.ledger.save(self.name, self.state)
        elif reading is not None and self.state.doubt is None:
            expected = self.state.offset_um
            if not _near(reading.offset_um, expected, reading.resolution_um + AGREE_UM):
                total = tuple(r - b for r, b in zip(reading.offset_um, self.state.base_um))
                news = (f"{self.name}: the printer's offset {_fmt(reading.offset_um)} µm is not "
                        f"the {_fmt(expected)} µm dropwatch left; taking the printer's "
                        f"(correction in effect now {_fmt(total)} µm)")
                log.warning(news)
                self.state = self.ledger.settle(self.name, self.state, None, news, total)
        self._contacted = True
        return news

    def _resolve(self, row: int | None, command: CorrectionCommand, news: str):
        spec = self.spec
        if spec.mode == "absolute" or spec.dedupes_seq or (
                spec.dedupes_in_run and command.seq in self._sent):
            return self._send(row, command, news)  # harmless to send again
        if self._read is None:
            return self._settle(row, None, "in doubt: it was sent but not confirmed, and this "
                                "target cannot read the offset back nor skip a repeat; not "
                                "sent again (check the printer's offset)", news, command)
        if command.changes_drive and not (command.moves_head and spec.atomic):
            # the offset read back cannot tell whether a drive step applied
            reading = self._read()  # ...but it tells where the head is: the printer's wins
            total = None if reading is None else tuple(
                r - b for r, b in zip(reading.offset_um, self.state.base_um))
            return self._settle(row, None, "in doubt: a drive-voltage step was sent but not "
                                "confirmed, and the offset read back cannot tell whether it "
                                "applied; not sent again (check the drive voltage)", news,
                                command, total)
        reading = self._read()
        if reading is None:
            raise ConnectionError(f"{self.name}: cannot read the offset back to resolve "
                                  f"correction {command.seq}")
        tolerance = reading.resolution_um + AGREE_UM
        before = self.state.offset_um
        if _near(reading.offset_um, command.offset_um, tolerance) and not _near(
                reading.offset_um, before, tolerance):
            return self._confirm(row, command, news, "applied (read back)")
        if _near(reading.offset_um, before, tolerance):
            return self._send(row, command, news)
        total = tuple(r - b for r, b in zip(reading.offset_um, self.state.base_um))
        return self._settle(row, None, f"in doubt, and the printer's offset "
                            f"{_fmt(reading.offset_um)} µm is neither before nor after it; "
                            f"taking the printer's", news, command, total)

    def _send(self, row: int | None, command: CorrectionCommand, news: str):
        failpoints.reach("correction.before_send")
        self._sent.add(command.seq)
        try:
            self.target.apply_correction(command)
        except TargetRefused as exc:
            return self._settle(row, None, f"refused: {exc}", news, command)
        self._last_sent_s = self._clock()
        failpoints.reach("correction.after_apply")
        return self._confirm(row, command, news, "applied")

    def _confirm(self, row, command: CorrectionCommand, news: str, how: str):
        self.state = self.ledger.confirm(
            self.name, self.state, command, row,
            before_commit=lambda: failpoints.reach("correction.before_remove"))
        return self._result(command.event_id, True, f"correction {command.seq} {how}: step "
                            f"{_fmt(command.step_um)} µm, {command.d_drive_V:+.3f} V", news)

    def _settle(self, row, event: Event | None, reason: str, news: str,
                command: CorrectionCommand | None = None, total_um=None):
        self._contact_if_needed()
        self.state = self.ledger.settle(self.name, self.state, row, reason, total_um)
        event_id = command.event_id if command is not None else (
            event.details.get("event_id") if event is not None else None)
        what = f"correction {command.seq}" if command is not None else "correction"
        fault = f"{self.name}: {what} not applied: {reason}"
        log.error(fault)
        result = self._result(event_id, False, fault, news)
        return CorrectionResult(**{**result.__dict__, "fault": "; ".join(
            filter(None, [news, fault]))})

    def _contact_if_needed(self) -> None:
        if self.state is None:  # abandoned before any contact: a ledger from the setting
            self.state = LedgerState(base_um=tuple(map(float, self.spec.base_offset_um)))

    def _warn_left_out(self, cycle: int, numbers) -> None:
        """Say once per run that a part of the corrections is never sent (the target cannot)."""
        for part, takes, wanted in (
                ("head", self.spec.head, any(numbers[k] for k in ("dx_um", "dy_um", "dz_um"))),
                ("drive-voltage", self.spec.drive, numbers["d_drive_V"])):
            if wanted and not takes and part not in self._warned:
                self._warned.add(part)
                log.warning("%s: the %s part of cycle %d's correction is not sent: this target "
                            "has no command for it (see its settings); logged once", self.name,
                            part, cycle)

    def _hold_for_interval(self) -> None:
        if self._last_sent_s is None or self.spec.min_interval_s <= 0:
            return
        left = self._last_sent_s + self.spec.min_interval_s - self._clock()
        if left > ZERO:
            raise Pending(left)

    def _result(self, event_id, applied: bool, message: str, news: str) -> CorrectionResult:
        s = self.state
        return CorrectionResult(self.name, s.nozzle, event_id, applied, s.total_um, s.drive_V,
                                message, news)


def _fmt(values) -> str:
    return "(" + ", ".join(f"{v:+.3f}" for v in values) + ")"

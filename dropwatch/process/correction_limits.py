"""Clamping and rate limiting of corrections: pure, on an injectable clock, shared by every
correction target (G-code, Moonraker) so each obeys the same limits. Head steps and offsets are
in the target's axes, micrometres; the drive-voltage step and its running change are volts.

A correction that arrives less than ``min_interval_s`` after the previous one was sent is
dropped, not merged: a correction is a proposal from the latest measurement, and the next one
will be measured after the printer has applied this one, so adding two up would correct twice.
One correction's head and drive parts are one send for the rate limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

AXES = ("X", "Y", "Z")
CORRECTION_NUMBERS = ("dx_um", "dy_um", "dz_um", "d_drive_V")  # a correction event's steps
ZERO = 1e-9  # a step smaller than this (µm or V) is no step: float dust from the clamps


@dataclass(frozen=True)
class Step:
    d_um: dict[str, float]  # this correction, clamped
    offset_um: dict[str, float]  # the running offset once it is applied
    clamped: bool  # the step was cut by a step or offset limit (head or drive)
    d_drive_V: float = 0.0  # this correction's drive-voltage step, clamped
    drive_offset_V: float = 0.0  # the running drive-voltage change once it is applied

    @property
    def moves_head(self) -> bool:
        return any(abs(d) > ZERO for d in self.d_um.values())

    @property
    def changes_drive(self) -> bool:
        return abs(self.d_drive_V) > ZERO


def _clamp(value: float, low: float, high: float) -> float:
    return max(low, min(high, value))


class Governor:
    """``max_drive_step_V`` and ``max_drive_offset_V`` bound the drive part like ``max_step_um``
    and ``max_offset_um`` bound the head's, around a running change that starts at 0 V; their
    defaults (no bound) leave a target that sends no drive part as it was."""

    def __init__(self, *, max_step_um: float, max_offset_um: float, min_interval_s: float,
                 base_offset_um: Sequence[float], clock: Callable[[], float],
                 max_drive_step_V: float = math.inf,
                 max_drive_offset_V: float = math.inf) -> None:
        self.max_step_um, self.max_offset_um = max_step_um, max_offset_um
        self.max_drive_step_V, self.max_drive_offset_V = max_drive_step_V, max_drive_offset_V
        self.min_interval_s, self._clock = min_interval_s, clock
        self._base = dict(zip(AXES, map(float, base_offset_um)))
        self.offset_um = dict(self._base)
        self.drive_offset_V = 0.0
        self.last_sent_s: float | None = None

    def admit(self, d_um: Mapping[str, float],
              d_drive_V: float = 0.0) -> tuple[Step | None, str]:
        """The step to send for a proposed correction and the offsets it leads to, or None and
        why not. An admitted step counts as sent now."""
        now = self._clock()
        if self.last_sent_s is not None and now - self.last_sent_s < self.min_interval_s:
            return None, (f"{now - self.last_sent_s:.1f} s after the previous one "
                          f"(min_interval_s {self.min_interval_s:g})")
        step, head_cut = {}, False
        for axis in AXES:
            want = float(d_um.get(axis, 0.0))
            d = _clamp(want, -self.max_step_um, self.max_step_um)
            d = _clamp(self.offset_um[axis] + d, self._base[axis] - self.max_offset_um,
                       self._base[axis] + self.max_offset_um) - self.offset_um[axis]
            head_cut |= abs(d - want) > ZERO
            step[axis] = d
        want = float(d_drive_V)
        drive = _clamp(want, -self.max_drive_step_V, self.max_drive_step_V)
        drive = _clamp(self.drive_offset_V + drive, -self.max_drive_offset_V,
                       self.max_drive_offset_V) - self.drive_offset_V
        drive_cut = abs(drive - want) > ZERO
        if all(abs(d) <= ZERO for d in step.values()) and abs(drive) <= ZERO:
            limits = [f"max_offset_um {self.max_offset_um:g}"] * head_cut + \
                [f"max_drive_offset_V {self.max_drive_offset_V:g}"] * drive_cut
            return None, (f"nothing left to send after clamping ({', '.join(limits)} reached)"
                          if limits else "a zero step")
        self.offset_um = {axis: self.offset_um[axis] + step[axis] for axis in AXES}
        self.drive_offset_V += drive
        self.last_sent_s = now
        return Step(step, dict(self.offset_um), head_cut or drive_cut, drive,
                    self.drive_offset_V), ""

    def touch(self) -> None:
        """A retry of the correction in flight is being sent: it counts for the rate limit."""
        self.last_sent_s = self._clock()


def correction_numbers(details: Mapping[str, Any]) -> dict[str, float]:
    """A ``correction`` event's steps (:data:`CORRECTION_NUMBERS`, a missing one 0) as floats;
    ValueError naming the first that is not a finite number, for the target to refuse it."""
    numbers = {}
    for key in CORRECTION_NUMBERS:
        raw = details.get(key, 0.0)
        if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
            raise ValueError(f"{key} is {raw!r}, not finite")
        numbers[key] = float(raw)
    return numbers


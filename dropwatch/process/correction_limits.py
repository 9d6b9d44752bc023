"""Clamping of corrections: pure, shared by every correction target through the core, so each
obeys the same limits. Head steps and totals are stage axes, micrometres; the drive-voltage step
and its running change are volts.

A step is cut to ``max_step_um`` per axis and so that the running total stays within
``max_offset_um`` of the base; the drive part likewise. Rate limiting is not done here: the
delivery thread makes a correction wait for ``min_interval_s`` (it is never dropped, since the
process has proposed it and waits for its outcome).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from dropwatch.types import CorrectionSpec

CORRECTION_NUMBERS = ("dx_um", "dy_um", "dz_um", "d_drive_V")  # a correction event's steps
ZERO = 1e-9  # a step smaller than this (µm or V) is no step: float dust from the clamps


@dataclass(frozen=True)
class Clamped:
    """A proposed correction after the target's limits: the step to send and whether a limit
    cut it (``why`` says which)."""

    step_um: tuple[float, float, float]
    d_drive_V: float
    clamped: bool
    why: str = ""

    @property
    def nothing(self) -> bool:
        return all(abs(d) <= ZERO for d in self.step_um) and abs(self.d_drive_V) <= ZERO


def _clamp(value: float, low: float, high: float) -> float:
    return max(low, min(high, value))


def _limited(want: float, total: float, max_step: float, max_total: float) -> float:
    """``want`` cut to ±``max_step`` and so that ``total`` stays within ±``max_total``. A total
    already beyond the bound (the printer's own, read back) may come back by steps but not go
    further: never a step larger than the step limit, nor one not asked for."""
    d = _clamp(want, -max_step, max_step)
    return _clamp(total + d, min(-max_total, total), max(max_total, total)) - total


def clamp_step(spec: CorrectionSpec, total_um: Sequence[float], drive_total_V: float,
               want_um: Sequence[float], want_drive_V: float) -> Clamped:
    """The step ``spec`` lets through for the wanted one, given the running totals (stage axes,
    about the base). A part the target cannot send (``spec.head``/``spec.drive``) is zero."""
    step, cuts = [], []
    for axis, total, want in zip("xyz", total_um, want_um):
        want = float(want) if spec.head else 0.0
        d = _limited(want, total, spec.max_step_um, spec.max_offset_um)
        if abs(d - want) > ZERO:
            cuts.append(f"{axis} to {d:+.3f} µm")
        step.append(d)
    want = float(want_drive_V) if spec.drive else 0.0
    drive = _limited(want, drive_total_V, spec.max_drive_step_V, spec.max_drive_offset_V)
    if abs(drive - want) > ZERO:
        cuts.append(f"drive to {drive:+.3f} V")
    why = ""
    if cuts:
        why = (f"cut ({', '.join(cuts)}) by max_step_um {spec.max_step_um:g}, max_offset_um "
               f"{spec.max_offset_um:g}, max_drive_step_V {spec.max_drive_step_V:g}, "
               f"max_drive_offset_V {spec.max_drive_offset_V:g}")
    return Clamped((step[0], step[1], step[2]), drive, bool(cuts), why)


def correction_numbers(details: Mapping[str, Any]) -> dict[str, float]:
    """A ``correction`` event's steps (:data:`CORRECTION_NUMBERS`, a missing one 0) as floats;
    ValueError naming the first that is not a finite number."""
    numbers = {}
    for key in CORRECTION_NUMBERS:
        raw = details.get(key, 0.0)
        if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
            raise ValueError(f"{key} is {raw!r}, not finite")
        numbers[key] = float(raw)
    return numbers

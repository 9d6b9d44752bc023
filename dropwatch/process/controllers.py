"""The default correction policy: a conservative integral controller per axis, with deadband,
hysteresis, rate limit and clamp. Pure: the controller's state is its running offset.

Each update takes the measured mean error (landing error in µm, or velocity error; measured
after the previous correction took effect) and proposes a step −gain·error. A gain in (0, 1]
removes that fraction of a constant error per update: the error decays geometrically and never
changes sign, so a step in the process is followed without overshoot or oscillation. The
deadband leaves errors within ±``deadband`` alone; the hysteresis keeps correcting until the
error is ``hysteresis`` inside the deadband, so noise at the band's edge does not switch the
controller on and off. Each step is at most ``max_step`` (the rate limit) and the running offset
stays within ±``max_offset`` (the clamp): a correction that would need more is not sent in full,
and the proposal says it is ``beyond`` its limits, for the operator to be alarmed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Proposal:
    """One update's outcome, per axis: the step to send, the offset once it is applied, whether
    the rate limit or the clamp cut the step, and whether the clamp stopped a needed one."""

    step: np.ndarray
    offset: np.ndarray
    limited: np.ndarray
    beyond: np.ndarray

    @property
    def any_step(self) -> bool:
        return bool(np.any(self.step != 0.0))


class IntegralController:
    def __init__(self, axes: int, *, gain: float = 0.5, deadband: float = 1.0,
                 hysteresis: float = 0.5, max_step: float = 5.0, max_offset: float = 50.0):
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"gain must be in (0, 1] (above 1 overshoots), got {gain}")
        if not 0.0 <= hysteresis <= deadband:
            raise ValueError(f"hysteresis must be in [0, deadband {deadband:g}], got "
                             f"{hysteresis}")
        if not (max_step > 0.0 and max_offset > 0.0):
            raise ValueError(f"max_step and max_offset must be positive, got {max_step}, "
                             f"{max_offset}")
        self.gain, self.deadband, self.hysteresis = gain, deadband, hysteresis
        self.max_step, self.max_offset = max_step, max_offset
        self.offset = np.zeros(axes)
        self.active = np.zeros(axes, dtype=bool)

    def update(self, error) -> Proposal:
        """The step for the measured mean ``error`` per axis (NaN: no measurement, no step)."""
        e = np.asarray(error, dtype=float).reshape(self.offset.shape)
        seen = np.isfinite(e)
        size = np.where(seen, np.abs(e), 0.0)
        # on outside the deadband; off once well inside it (hysteresis)
        self.active = (size > self.deadband) | (self.active & (size > self.deadband
                                                               - self.hysteresis))
        want = np.where(self.active & seen, -self.gain * np.where(seen, e, 0.0), 0.0)
        step = np.clip(want, -self.max_step, self.max_step)
        target = self.offset + step
        clamped = np.clip(target, -self.max_offset, self.max_offset)
        beyond = clamped != target  # the clamp stopped a step the error asks for
        limited = (np.abs(want) > self.max_step) | beyond
        step = np.where(clamped != target, clamped - self.offset, step)
        self.offset = clamped
        return Proposal(step, self.offset.copy(), limited, beyond)

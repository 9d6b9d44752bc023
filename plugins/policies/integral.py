"""The ``integral`` correction policy: the default, conservative closed loop.

Two integral controllers (:class:`dropwatch.api.IntegralController`): one moves the print
head's XY offset against the subgroup's mean landing error, one changes the drive voltage
against the mean speed error through the printhead's sensitivity (m/s per V). Each has its
deadband, hysteresis, step limit (per subgroup) and clamp. While the speed is being corrected the
offset is held (``hold_offset_while_speed_corrects``): a speed error moves the landing point of a
scanning head too, and the offset would otherwise chase what the voltage is about to remove.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field, ValidationInfo, field_validator

from dropwatch.api import (CorrectionProposal, IntegralController, ProcessState, Registration,
                           RigContext, Settings, hookimpl)


class IntegralSettings(Settings):
    """Gains, deadbands and limits of the default policy."""

    gain: float = Field(0.5, gt=0, le=1, description="Fraction of the mean landing error removed "
                        "per subgroup (≤ 1: never overshoots).")
    deadband_um: float = Field(1.0, ge=0, description="Landing errors within ± this are left "
                               "alone, µm per axis.")
    hysteresis_um: float = Field(0.5, ge=0, validate_default=True, description="Once correcting, go on until the error "
                                 "is this far inside the deadband, µm.")
    max_step_um: float = Field(5.0, gt=0, description="Largest offset step per subgroup, µm "
                               "per axis (the rate limit).")
    max_offset_um: float = Field(50.0, gt=0, description="Largest total offset, µm per axis "
                                 "(the clamp); a correction needing more alarms instead.")
    correct_speed: bool = Field(True, description="Correct the drive voltage for the speed "
                                "error (false: speed is watched, never corrected).")
    speed_gain: float = Field(0.5, gt=0, le=1, description="Fraction of the mean speed error "
                              "removed per subgroup.")
    speed_deadband_m_s: float = Field(0.002, ge=0, description="Speed errors within ± this are "
                                      "left alone, m/s.")
    speed_hysteresis_m_s: float = Field(0.001, ge=0, validate_default=True, description="Hysteresis of the speed "
                                        "deadband, m/s.")
    speed_per_volt_m_s: float = Field(0.05, gt=0, description="The printhead's sensitivity: "
                                      "speed gained per volt of drive, m/s per V.")
    max_step_V: float = Field(0.5, gt=0, description="Largest drive-voltage step per subgroup, "
                              "V.")
    max_offset_V: float = Field(3.0, gt=0, description="Largest total drive-voltage change, V.")
    hold_offset_while_speed_corrects: bool = Field(
        True, description="Hold the offset while the speed controller is acting.")


    @field_validator("hysteresis_um", "speed_hysteresis_m_s")
    @classmethod
    def _inside_the_deadband(cls, value: float, info: ValidationInfo) -> float:
        # a hysteresis wider than its deadband would keep correcting noise forever
        band = "deadband_um" if info.field_name == "hysteresis_um" else "speed_deadband_m_s"
        if band in info.data and value > info.data[band]:
            raise ValueError(f"must not exceed {band} ({info.data[band]:g})")
        return value


class IntegralPolicy:
    def __init__(self, settings: IntegralSettings, context: RigContext | None = None) -> None:
        s = self.settings = settings
        self.offset = IntegralController(2, gain=s.gain, deadband=s.deadband_um,
                                         hysteresis=s.hysteresis_um, max_step=s.max_step_um,
                                         max_offset=s.max_offset_um)
        # in volts: the speed error divided by the sensitivity is the voltage error
        self._offset_beyond = (False, False)
        k = s.speed_per_volt_m_s
        self.drive = IntegralController(1, gain=s.speed_gain, deadband=s.speed_deadband_m_s / k,
                                        hysteresis=s.speed_hysteresis_m_s / k,
                                        max_step=s.max_step_V, max_offset=s.max_offset_V)

    def propose(self, state: ProcessState) -> CorrectionProposal:
        s = self.settings
        # The core owns the correction in effect (confirmed by the printer, restored after a
        # restart): the integrators start from it, never from their own count of proposals.
        self.offset.offset = np.array(state.offset_um, dtype=float)
        self.drive.offset = np.array([state.drive_offset_V], dtype=float)
        beyond, why = [], []
        d_drive = 0.0
        if s.correct_speed and math.isfinite(state.speed_error_m_s):
            p = self.drive.update([state.speed_error_m_s / s.speed_per_volt_m_s])
            d_drive = float(p.step[0])
            if p.beyond[0]:
                beyond.append("speed")
                why.append(f"the drive is at its ±{s.max_offset_V:g} V limit with the speed "
                           f"{state.speed_error_m_s:+.4f} m/s off")
        step = np.zeros(2)
        if not (s.hold_offset_while_speed_corrects and d_drive != 0.0):
            p = self.offset.update(state.error_um)
            step = p.step
            self._offset_beyond = tuple(bool(b) for b in p.beyond)
        # while held, the clamp that stopped the offset last time still stops it
        for axis, out in zip("xy", self._offset_beyond):
            if out:
                beyond.append(f"landing {axis}")
                why.append(f"the {axis} offset is at its ±{s.max_offset_um:g} µm limit")
        return CorrectionProposal(dx_um=float(step[0]), dy_um=float(step[1]), d_drive_V=d_drive,
                                  beyond=tuple(beyond), message="; ".join(why))


@hookimpl
def dropwatch_policies():
    yield Registration("integral", IntegralPolicy, IntegralSettings,
                       "Integral control of the head offset and drive voltage, with deadband, "
                       "hysteresis, rate limit and clamp.")

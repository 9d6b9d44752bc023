"""The ``gcode`` stage and alarm target: a Marlin, RepRapFirmware or Klipper printer over a
serial port (pyserial), with line numbers, checksums and resends."""

from __future__ import annotations

from dropwatch.api import Registration, hookimpl

from .alarm import GcodeAlarm
from .settings import GcodeAlarmSettings, GcodeStageSettings
from .stage import GcodeStage


@hookimpl
def dropwatch_stages():
    yield Registration("gcode", GcodeStage, GcodeStageSettings,
                       "The printer's axes over G-code on a serial port (G1, M400, M114).")


@hookimpl
def dropwatch_alarms():
    yield Registration("gcode", GcodeAlarm, GcodeAlarmSettings,
                       "G-code per event (pause) and clamped, rate-limited offsets for "
                       "corrections, over a serial port.")

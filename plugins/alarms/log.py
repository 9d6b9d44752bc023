"""The ``log`` alarm: every event as one line on the Python logger (and so on the console)."""

from __future__ import annotations

import logging
from typing import Literal

from pydantic import Field

from dropwatch.api import Event, EventKind, Registration, RigContext, Settings, hookimpl

LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
          "error": logging.ERROR}


class LogAlarmSettings(Settings):
    logger: str = Field("dropwatch.alarm", description="Logger name the events go to.")
    level: Literal["debug", "info", "warning", "error"] = Field(
        "warning", description="Level for alarm events (faults of the rig are logged as error, "
                               "corrections, which are news and not alarms, as info).")


class LogAlarm:
    def __init__(self, settings: LogAlarmSettings, context: RigContext) -> None:
        self._log = logging.getLogger(settings.logger)
        self._level = LEVELS[settings.level]

    def deliver(self, event: Event) -> None:
        faults = {EventKind.CAMERA_FAULT, EventKind.LINK_LOST, EventKind.PLUGIN_FAULT,
                  EventKind.TRIGGER_MISMATCH, EventKind.STORAGE_FAULT}
        if event.kind in faults:
            level = logging.ERROR
        elif event.kind is EventKind.CORRECTION:  # the loop at work, many an hour
            level = min(logging.INFO, self._level)
        else:
            level = self._level
        self._log.log(level, "cycle %d %s: %s", event.cycle, event.kind.value, event.message)

    def close(self) -> None:
        pass


@hookimpl
def dropwatch_alarms():
    yield Registration("log", LogAlarm, LogAlarmSettings, "Log every event as one line.",
                       process_safe=True)

"""The ``log`` alarm: one line per event, at a level that says what it is."""

import logging

from dropwatch_plugins.alarms.log import LogAlarm, LogAlarmSettings

from dropwatch.types import Event, EventKind


def test_alarms_warn_faults_are_errors_and_corrections_are_news(caplog):
    alarm = LogAlarm(LogAlarmSettings(), None)
    with caplog.at_level(logging.DEBUG, logger="dropwatch.alarm"):
        for kind in (EventKind.OUT_OF_TOLERANCE, EventKind.NOZZLE_FAULT, EventKind.CAMERA_FAULT,
                     EventKind.CORRECTION):
            alarm.deliver(Event(kind, 7, 0.0, f"about {kind.value}"))
    levels = {r.message: r.levelno for r in caplog.records}
    assert levels == {"cycle 7 out_of_tolerance: about out_of_tolerance": logging.WARNING,
                      "cycle 7 nozzle_fault: about nozzle_fault": logging.WARNING,
                      "cycle 7 camera_fault: about camera_fault": logging.ERROR,
                      "cycle 7 correction: about correction": logging.INFO}


def test_a_quieter_level_also_quiets_corrections(caplog):
    alarm = LogAlarm(LogAlarmSettings(level="debug"), None)
    with caplog.at_level(logging.DEBUG, logger="dropwatch.alarm"):
        alarm.deliver(Event(EventKind.CORRECTION, 1, 0.0, "step"))
    assert [r.levelno for r in caplog.records] == [logging.DEBUG]

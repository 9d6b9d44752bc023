"""Corrections and events delivered to a target the way a run delivers them: through the core's
dispatcher, its outbox, its correction ledger and the target's own delivery thread."""

from __future__ import annotations

from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from dropwatch.types import Event, EventKind

FAST = DeliveryPolicy(backoff_initial_s=0.005, backoff_max_s=0.05, drain_timeout_s=5,
                      max_refusals=2)


def correction(cycle=1, dx_um=0.0, dy_um=0.0, dz_um=0.0, d_drive_V=0.0, **extra) -> Event:
    return Event(EventKind.CORRECTION, cycle, float(cycle), f"correction {cycle}",
                 {"nozzle": "0", "dx_um": dx_um, "dy_um": dy_um, "dz_um": dz_um,
                  "d_drive_V": d_drive_V, **extra})


def through_core(outbox_path, target, events, name="printer", policy=FAST):
    """Deliver ``events`` to ``target`` and stop: (dispatcher, correction results, notices)."""
    d = Dispatcher([(name, target)], outbox_path, policy)
    d.submit(list(events))
    d.close()
    return d, d.correction_results(), d.notices()

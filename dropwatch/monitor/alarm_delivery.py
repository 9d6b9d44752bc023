"""Alarm delivery that never blocks the loop, never dies, and never loses an event silently.

Every event is appended to a persistent outbox (SQLite) for each target as the loop raises it,
in one transaction, and handed to that target's delivery thread (:mod:`.target_worker`), which
delivers the target's events in order and deletes each only once the target has accepted it,
retrying with exponential backoff while the link is down. Pending events survive a restart of
dropwatch: the next run delivers them first. Each target's queue is bounded; what does not fit
is counted and reported as a ``queue_overflow`` event, never dropped silently.

When the outbox cannot be written (its disk full, its database locked by another program), the
loop's append fails fast and the event is queued in memory only (``max_memory`` events a
target; they are delivered, but lost if dropwatch dies before), and one ``storage_fault`` says
so, again when the outbox works.
"""

from __future__ import annotations

import logging
import uuid
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from queue import SimpleQueue
from typing import Any

from dropwatch.monitor.correction_delivery import CorrectionChannel, CorrectionResult
from dropwatch.monitor.target_worker import (LOOP_BUSY_TIMEOUT_S, SELF_NEWS, STORAGE_ERRORS,
                                             DeliveryPolicy, TargetWorker)
from dropwatch.storage.correction_ledger import CorrectionLedger
from dropwatch.storage.outbox import Outbox
from dropwatch.types import CycleRecord, Event, EventKind

log = logging.getLogger(__name__)

__all__ = ["DeliveryPolicy", "Dispatcher", "TargetWorker"]


@dataclass
class Dispatcher:
    """Fans each event out to every target's worker, and measurements to observers."""

    targets: list[tuple[str, Any]]
    outbox_path: str | Path
    policy: DeliveryPolicy = field(default_factory=DeliveryPolicy)

    def __post_init__(self) -> None:
        self.outbox = Outbox(self.outbox_path)
        # the loop's thread: fail fast, and leave the log's checkpoints to the delivery threads
        self.outbox.set_thread_timeout(LOOP_BUSY_TIMEOUT_S, checkpoints=False)
        specs = {name: getattr(alarm, "correction_spec", None) for name, alarm in self.targets}
        # the ledger's table only where corrections go: an alarm-only outbox stays as small
        self.ledger = CorrectionLedger(self.outbox) if any(specs.values()) else None
        self._notices: SimpleQueue = SimpleQueue()
        self._results: SimpleQueue = SimpleQueue()
        for name, _ in self.targets:
            n = self.outbox.pending(name)
            if n:
                log.warning("%s: %d events left from an earlier run are delivered first", name, n)
        self.workers = []
        for name, alarm in self.targets:
            spec = specs[name]
            channel = CorrectionChannel(name, alarm, spec, self.ledger) if spec else None
            self.workers.append(TargetWorker(name, alarm, self.outbox, self.policy,
                                             self._notices, channel, self._results))
        self.observe_failures: Counter = Counter()
        self._storage_error: str | None = None  # the outbox failure last said
        self._outbox_error: str | None = None  # the outbox's state at the last append

    def submit(self, events: list[Event]) -> list[Event]:
        """Queue events for every target: written to the outbox in one transaction (on the
        loop's thread: a commit to a normal disk takes tens of µs; a locked or full outbox
        fails within LOOP_BUSY_TIMEOUT_S and the events are queued in memory only), then handed
        to each target's thread. Returns the events to record (and submit with the next batch)
        that delivery itself raised: overflow, and a storage_fault when the outbox starts or
        stops failing. A target is not sent the news of its own lost link."""
        extra = []
        woken: set[TargetWorker] = set()
        for event in events:
            tagged = Event(event.kind, event.cycle, event.t_s, event.message,
                           {**event.details, "event_id": uuid.uuid4().hex[:16]})
            about = event.details.get("target") if event.kind in SELF_NEWS else None
            takers = [w for w in self.workers if w.name != about]
            full = [w for w in takers if not w.has_room(persisted=True)]
            takers = [w for w in takers if w not in full]
            rows: list[int | None] = [None] * len(takers)
            if takers:
                try:
                    rows = self.outbox.append_many([w.name for w in takers], tagged)
                    self._outbox_error = None
                except STORAGE_ERRORS as exc:
                    self._outbox_error = f"{type(exc).__name__}: {exc}"
            for worker, row in zip(takers, rows):
                if row is None and not worker.has_room(persisted=False):
                    full.append(worker)
                    continue
                # woken once all have it: a thread woken now would take the interpreter
                # from the loop before the other targets have their copy
                worker.enqueue(row, tagged, wake=False)
                woken.add(worker)
            for worker in full:
                worker.stats.overflow += 1
                extra.append(Event(EventKind.QUEUE_OVERFLOW, event.cycle, event.t_s,
                                   f"{worker.name}: queue full ({self.policy.max_pending} "
                                   f"in all, {self.policy.max_memory} in memory); "
                                   f"{event.kind.value} not queued",
                                   {"target": worker.name, "dropped": event.kind.value}))
        for worker in woken:
            worker.wake()
        if events:
            extra += self._storage_news(events[-1])
        return extra

    def _storage_news(self, last: Event) -> list[Event]:
        error = self._outbox_error
        if error == self._storage_error or (error and self._storage_error):
            return []
        self._storage_error = error
        held = sum(w.memory_held for w in self.workers)
        if error:
            message = (f"outbox {self.outbox_path} cannot be written ({error}): events are "
                       f"delivered from memory (up to {self.policy.max_memory} per target, lost "
                       f"if dropwatch stops before the outbox works again)")
        else:
            message = f"outbox {self.outbox_path} writable again ({held} events in memory)"
        log.error(message)
        return [Event(EventKind.STORAGE_FAULT, last.cycle, last.t_s, message,
                      {"store": "outbox", "path": str(self.outbox_path), "error": error or "",
                       "in_memory": held})]

    def corrections_in_flight(self) -> int:
        """Corrections some correction target has not taken (applied or refused) yet: the
        closed loop proposes no new one while any is left."""
        return sum(w.corrections_in_flight for w in self.workers)

    @property
    def primary(self) -> str | None:
        """The correction target whose confirmations the process counts: the first listed
        (several are for a plant and a printer side by side, as the simulated tests run)."""
        return next((w.name for w in self.workers if w.channel is not None), None)

    def correction_totals(self) -> tuple[tuple[float, float, float], float] | None:
        """The primary correction target's confirmed totals (µm, V), None without one."""
        for w in self.workers:
            if w.channel is not None:
                return w.channel.totals()
        return None

    def correction_results(self) -> list[CorrectionResult]:
        """The corrections the targets took since the last call, in order."""
        out = []
        while not self._results.empty():
            out.append(self._results.get())
        return out

    def notices(self) -> list[Event]:
        """Events the delivery threads raised since the last call (link lost, parked)."""
        out = []
        while not self._notices.empty():
            out.append(self._notices.get())
        return out

    def observe(self, record: CycleRecord) -> None:
        """Hand a cycle's measurements to targets that watch them (``observe``, optional)."""
        for name, alarm in self.targets:
            observe = getattr(alarm, "observe", None)
            if observe is None:
                continue
            try:
                observe(record)
            except Exception:  # an observer's fault costs its view of one cycle, nothing more
                self.observe_failures[name] += 1
                log.exception("%s: observe failed", name)

    def close(self) -> None:
        for worker in self.workers:
            worker.stop(self.policy.drain_timeout_s)
        self.outbox.close()

"""Alarm delivery that never blocks the loop and never loses an event.

Every event is appended to a persistent outbox (SQLite) for each target as the loop raises it;
one thread per target delivers that target's events in order and deletes each only once the
target has accepted it, retrying with exponential backoff while the link is down. Pending events
survive a restart of dropwatch: the next run delivers them first. Each target's outbox is bounded;
what does not fit is counted and reported as a ``queue_overflow`` event, never dropped silently.

A link error (``OSError``: refused, reset, timed out) is retried until the link is back. Any other
exception means the target refuses that event (a printer rejecting a script): after
``max_refusals`` tries the event is parked, so it cannot hold back the ones behind it. An event
older than ``max_age_s`` (if set) is parked rather than acted on late. Parked events stay in the
outbox file's ``parked`` table and each is reported as a ``plugin_fault`` event.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from queue import SimpleQueue
from typing import Any

from dropwatch.storage.outbox import Outbox
from dropwatch.types import CycleRecord, Event, EventKind

log = logging.getLogger(__name__)

SELF_NEWS = (EventKind.LINK_LOST, EventKind.QUEUE_OVERFLOW, EventKind.PLUGIN_FAULT)


class RecentEvents:
    """The ids of the events a target acted on lately. Delivery is at least once, so a target
    that must not act twice (offset twice, pause twice) skips an event whose id it holds; the
    oldest are forgotten past ``size`` (a redelivery comes soon after the first try)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._ids: OrderedDict[str, None] = OrderedDict()

    def __contains__(self, event_id) -> bool:
        return event_id is not None and event_id in self._ids

    def add(self, event_id) -> None:
        if event_id is None:
            return
        self._ids[event_id] = None
        while len(self._ids) > self.size:
            self._ids.popitem(last=False)


@dataclass
class TargetStats:
    delivered: int = 0
    failures: int = 0  # failed delivery attempts (each retried)
    overflow: int = 0  # events that did not fit in the outbox
    parked: int = 0  # events the target refused, or that expired
    link_up: bool = True


@dataclass(frozen=True)
class DeliveryPolicy:
    max_pending: int = 10_000
    max_refusals: int = 3
    max_age_s: float | None = None
    backoff_initial_s: float = 0.2
    backoff_max_s: float = 30.0
    drain_timeout_s: float = 5.0


class TargetWorker:
    """Delivers one target's events from the outbox, in order, on a thread of its own."""

    def __init__(self, name: str, alarm: Any, outbox: Outbox, policy: DeliveryPolicy,
                 notices: SimpleQueue) -> None:
        self.name, self.alarm, self.outbox, self.policy = name, alarm, outbox, policy
        self.stats = TargetStats()
        # Corrections queued and corrections done with (delivered or parked), each counted by one
        # thread only (the loop, this worker), so their difference needs no lock.
        self.corrections_queued = 0
        self.corrections_done = 0
        self._notices = notices  # events this worker raises itself (link lost, back)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"deliver-{name}", daemon=True)
        self._thread.start()

    def submit(self, event: Event) -> bool:
        """Called by the loop: persist and wake the thread; False if the outbox is full."""
        if self.outbox.pending(self.name) >= self.policy.max_pending:
            self.stats.overflow += 1
            return False
        self.outbox.append(self.name, event)
        if event.kind is EventKind.CORRECTION:
            self.corrections_queued += 1
        self._wake.set()
        return True

    @property
    def corrections_in_flight(self) -> int:
        """Corrections this run queued for the target and the target has not taken yet."""
        return self.corrections_queued - self.corrections_done

    def _run(self) -> None:
        backoff = self.policy.backoff_initial_s
        refusals = 0
        while not self._stop.is_set():
            item = self.outbox.oldest(self.name)
            if item is None:
                self._wake.wait(0.5)
                self._wake.clear()
                continue
            seq, event, queued_s = item
            age_s = time.time() - queued_s
            if self.policy.max_age_s is not None and age_s > self.policy.max_age_s:
                self._park(seq, event, f"expired: queued {age_s:.0f} s ago (max_age_s "
                                       f"{self.policy.max_age_s:g})")
                continue
            try:
                self.alarm.deliver(event)
            except OSError as exc:  # the link is down: keep the event, retry until it is back
                self.stats.failures += 1
                if self.stats.link_up:
                    self.stats.link_up = False
                    self._notice(EventKind.LINK_LOST, f"{self.name}: cannot deliver "
                                 f"{event.kind.value}: {type(exc).__name__}: {exc}; retrying", event)
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.policy.backoff_max_s)
                continue
            except Exception as exc:  # the target refuses this event: a few tries, then park it
                self.stats.failures += 1
                refusals += 1
                if refusals >= self.policy.max_refusals:
                    refusals = 0
                    self._park(seq, event, f"refused {self.policy.max_refusals} times: "
                                           f"{type(exc).__name__}: {exc}")
                else:
                    self._stop.wait(backoff)
                continue
            self.outbox.remove(seq)
            self.stats.delivered += 1
            self._done_with(event)
            backoff = self.policy.backoff_initial_s
            refusals = 0
            if not self.stats.link_up:
                self.stats.link_up = True
                log.warning("%s: link back; delivering %d pending events", self.name,
                            self.outbox.pending(self.name))
        self.outbox.close()

    def _park(self, seq: int, event: Event, reason: str) -> None:
        self.outbox.park(seq, reason)
        self.stats.parked += 1
        self._done_with(event)
        self._notice(EventKind.PLUGIN_FAULT, f"{self.name}: {event.kind.value} of cycle "
                     f"{event.cycle} parked, not delivered: {reason}", event)

    def _done_with(self, event: Event) -> None:
        # an event left from an earlier run was not counted as queued by this one
        if event.kind is EventKind.CORRECTION and self.corrections_in_flight > 0:
            self.corrections_done += 1

    def _notice(self, kind: EventKind, message: str, about: Event) -> None:
        log.error(message)
        self._notices.put(Event(kind, about.cycle, time.monotonic(), message,
                                {"target": self.name}))

    def drained(self) -> bool:
        return self.outbox.pending(self.name) == 0

    def stop(self, timeout_s: float) -> None:
        """Give the queue ``timeout_s`` to drain (a clean stop; a link that is down gets that long
        to come back), then stop; what is left stays in the outbox for the next run."""
        deadline = time.monotonic() + timeout_s
        while not self.drained() and time.monotonic() < deadline:
            time.sleep(0.01)
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=max(1.0, timeout_s))


@dataclass
class Dispatcher:
    """Fans each event out to every target's worker, and measurements to observers."""

    targets: list[tuple[str, Any]]
    outbox_path: str | Path
    policy: DeliveryPolicy = field(default_factory=DeliveryPolicy)

    def __post_init__(self) -> None:
        self.outbox = Outbox(self.outbox_path)
        self._notices: SimpleQueue = SimpleQueue()
        left = {name: self.outbox.pending(name) for name, _ in self.targets}
        for name, n in left.items():
            if n:
                log.warning("%s: %d events left from an earlier run are delivered first", name, n)
        self.workers = [TargetWorker(name, alarm, self.outbox, self.policy, self._notices)
                        for name, alarm in self.targets]
        self.observe_failures: Counter = Counter()

    def submit(self, events: list[Event]) -> list[Event]:
        """Queue events for every target; returns the overflow events to record (and to submit
        with the next batch). A target is not sent the news of its own lost link or overflow."""
        overflow = []
        for event in events:
            tagged = Event(event.kind, event.cycle, event.t_s, event.message,
                           {**event.details, "event_id": uuid.uuid4().hex[:16]})
            about = event.details.get("target") if event.kind in SELF_NEWS else None
            for worker in self.workers:
                if worker.name == about:
                    continue
                if not worker.submit(tagged):
                    overflow.append(Event(EventKind.QUEUE_OVERFLOW, event.cycle, event.t_s,
                                          f"{worker.name}: outbox full ({self.policy.max_pending}"
                                          f" pending); {event.kind.value} not queued",
                                          {"target": worker.name, "dropped": event.kind.value}))
        return overflow

    def corrections_in_flight(self) -> int:
        """Corrections queued by this run that some target has not taken (delivered or parked)
        yet: the closed loop waits for none to be left before it proposes the next one."""
        return sum(w.corrections_in_flight for w in self.workers)

    def notices(self) -> list[Event]:
        """Events the delivery threads raised since the last call (link lost)."""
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

"""Alarm delivery that never blocks the loop, never dies, and never loses an event silently.

Every event is appended to a persistent outbox (SQLite) for each target as the loop raises it;
one thread per target delivers that target's events in order and deletes each only once the
target has accepted it, retrying with exponential backoff while the link is down. Pending events
survive a restart of dropwatch: the next run delivers them first. Each target's outbox is bounded;
what does not fit is counted and reported as a ``queue_overflow`` event, never dropped silently.

When the outbox cannot be written (its disk full, its database locked by another program), the
loop's append fails fast and the event goes to a bounded in-memory queue of the target instead
(``max_memory`` events; they are delivered, but lost if dropwatch dies before), and one
``storage_fault`` says so, again when the outbox works.

What a target says: accepted (``deliver`` returns), refused (:class:`TargetRefused`: parked at
once), a link error (``OSError``: refused, reset, timed out: retried until the link is back), or
a bug (any other exception: ``max_refusals`` tries, then parked). A row the thread cannot read is
parked. Parked events stay in the outbox file's ``parked`` table, each reported as a
``plugin_fault``. An event older than ``max_age_s`` (if set) is parked rather than acted on late.
Corrections to a target that takes them go through its :class:`CorrectionChannel`; only those
targets count corrections in flight.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
import uuid
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field
from pathlib import Path
from queue import SimpleQueue
from typing import Any

from dropwatch.monitor.correction_delivery import CorrectionChannel, CorrectionResult, Pending
from dropwatch.storage.correction_ledger import CorrectionLedger
from dropwatch.storage.outbox import Outbox, Row
from dropwatch.types import CycleRecord, Event, EventKind, TargetRefused

log = logging.getLogger(__name__)

SELF_NEWS = (EventKind.LINK_LOST, EventKind.QUEUE_OVERFLOW, EventKind.PLUGIN_FAULT)
LOOP_BUSY_TIMEOUT_S = 0.02  # the loop's wait for a locked outbox before it uses memory
WORKER_BUSY_TIMEOUT_S = 0.05  # a delivery thread's wait for it before it defers a write
CHECKPOINT_EVERY_S = 2.0  # an idle delivery thread folds the outbox's log back this often
STORAGE_ERRORS = (sqlite3.Error, OSError)


class RecentEvents:
    """The ids of the events a target acted on lately. Delivery is at least once, so a target
    that must not act twice (pause twice) skips an event whose id it holds; the oldest are
    forgotten past ``size`` (a redelivery comes soon after the first try)."""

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
    parked: int = 0  # events the target refused, or that expired, or could not be read
    in_memory: int = 0  # events queued in memory because the outbox could not take them
    link_up: bool = True


@dataclass(frozen=True)
class DeliveryPolicy:
    max_pending: int = 10_000
    max_refusals: int = 3
    max_age_s: float | None = None
    backoff_initial_s: float = 0.2
    backoff_max_s: float = 30.0
    drain_timeout_s: float = 5.0
    max_memory: int = 1000


class TargetWorker:
    """Delivers one target's events from the outbox (and memory), in order, on its own thread."""

    def __init__(self, name: str, alarm: Any, outbox: Outbox, policy: DeliveryPolicy,
                 notices: SimpleQueue, channel: CorrectionChannel | None = None,
                 results: SimpleQueue | None = None) -> None:
        self.name, self.alarm, self.outbox, self.policy = name, alarm, outbox, policy
        self.channel = channel
        self.stats = TargetStats()
        # This run's events, in order, handed over by the loop: (outbox row or None, event,
        # queued at). The row is the durable copy; None: the outbox could not take it, the
        # event lives here only. The thread delivers from here, without reading the file back.
        self._queue: deque[tuple[int | None, Event, float]] = deque()
        self.in_memory_only = 0  # queued events with no outbox row (the loop counts them)
        self.memory_only_done = 0  # ... and those this thread is done with
        # Rows left by an earlier run are delivered first, read from the file.
        self._backlog_until = outbox.last_seq(name)
        self.backlog_rows = outbox.pending(name)  # those rows, counted down as they are done
        # Rows delivered whose removal the outbox refused (locked, full): removed later, and
        # never delivered again meanwhile.
        self._unremoved: list[int] = []
        self._retry_removal_s = 0.0
        # Corrections queued and done with, each counted by one thread only (the loop, this
        # worker), so their difference needs no lock. Those an earlier run left count too.
        self.corrections_queued = outbox.pending(name, EventKind.CORRECTION) if channel else 0
        self.corrections_done = 0
        self._notices = notices
        self._results = results
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"deliver-{name}", daemon=True)
        self._thread.start()

    # -- the loop's side ------------------------------------------------------------------------

    def has_room(self, persisted: bool) -> bool:
        """Whether one more event fits: ``max_pending`` in all, ``max_memory`` without a row."""
        if len(self._queue) + self.backlog_rows >= self.policy.max_pending:
            return False
        return persisted or self.memory_held < self.policy.max_memory

    @property
    def memory_held(self) -> int:
        return self.in_memory_only - self.memory_only_done

    def enqueue(self, row: int | None, event: Event, wake: bool = True) -> None:
        """Called by the loop once the event has its outbox row (or, None, has none)."""
        if row is None:
            self.in_memory_only += 1
            self.stats.in_memory += 1
        if event.kind is EventKind.CORRECTION and self.channel is not None:
            self.corrections_queued += 1
        self._queue.append((row, event, time.time()))
        if wake:
            self._wake.set()

    def wake(self) -> None:
        self._wake.set()

    @property
    def corrections_in_flight(self) -> int:
        """Corrections queued for this target that it has not taken (or refused) yet."""
        return self.corrections_queued - self.corrections_done

    # -- the thread -----------------------------------------------------------------------------

    def _run(self) -> None:
        # This thread's writes (removing, parking) wait briefly for a lock: an outbox locked by
        # another program must not hold the alarms queued in memory behind them.
        # It checkpoints the write-ahead log only while idle: a checkpoint syncs the file, and
        # an alarm must not wait for that.
        self.outbox.set_thread_timeout(WORKER_BUSY_TIMEOUT_S, checkpoints=False)
        backoff = self.policy.backoff_initial_s
        refusals = 0
        checkpoint_due_s = time.monotonic() + CHECKPOINT_EVERY_S
        while not self._stop.is_set():
            try:
                row, from_queue = self._next()
                if row is None:
                    if time.monotonic() >= checkpoint_due_s:
                        checkpoint_due_s = time.monotonic() + CHECKPOINT_EVERY_S
                        self.outbox.checkpoint()
                    self._wake.wait(0.5)
                    self._wake.clear()
                    continue
                outcome = self._one(row, refusals)
            except Exception as exc:  # the outbox itself failed: never the end of delivery
                log.error("%s: outbox: %s: %s; retrying", self.name, type(exc).__name__, exc)
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.policy.backoff_max_s)
                continue
            if outcome == "done":
                if not from_queue:
                    self.backlog_rows -= 1
                elif self._queue.popleft()[0] is None:
                    self.memory_only_done += 1
                backoff, refusals = self.policy.backoff_initial_s, 0
            elif outcome == "link":
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.policy.backoff_max_s)
            elif outcome == "refused":
                refusals += 1
                self._stop.wait(backoff)
            elif isinstance(outcome, float):  # pending: the rate limit holds a correction
                self._stop.wait(outcome)
        self.outbox.close()

    def _next(self) -> tuple[Row | None, bool]:
        """The oldest event: an earlier run's row from the file first, then this run's queue."""
        if self._unremoved and time.monotonic() >= self._retry_removal_s:
            self._retry_removal_s = time.monotonic() + 0.5
            try:
                for seq in list(self._unremoved):
                    self.outbox.remove(seq)
                    self._unremoved.remove(seq)
            except STORAGE_ERRORS:
                pass  # still failing: skipped below
        if self._backlog_until:
            try:
                row = self.outbox.oldest(self.name, max(self._unremoved, default=0))
            except STORAGE_ERRORS:
                if not self._queue:
                    raise
                row = False  # unreadable now: this run's alarms go first, the rows wait
            if row and row.seq <= self._backlog_until:
                return row, False
            if row is not False:
                self._backlog_until = 0  # the earlier runs' rows are all done
        if self._queue:
            seq, event, queued_s = self._queue[0]
            return Row(-1 if seq is None else seq, event, queued_s), True
        return None, False

    def _one(self, row: Row, refusals: int):
        """Deliver one row: 'done', 'link', 'refused' (try again) or seconds to wait."""
        seq = row.seq if row.seq >= 0 else None
        event = row.event
        if event is None:
            self._park(seq, None, f"outbox row {row.seq} of {self.name}: {row.error}")
            return "done"
        age_s = time.time() - row.queued_s
        if self.policy.max_age_s is not None and age_s > self.policy.max_age_s:
            self._give_up(seq, event, f"expired: queued {age_s:.0f} s ago (max_age_s "
                                      f"{self.policy.max_age_s:g})")
            return "done"
        try:
            if event.kind is EventKind.CORRECTION and self.channel is not None:
                self._took(self.channel.handle(seq, event))
            else:
                self.alarm.deliver(event)
                self.stats.delivered += 1
                if seq is not None:
                    self._remove(seq)
        except Pending as wait:
            return float(wait.args[0])
        except TargetRefused as exc:
            self.stats.failures += 1
            self._park(seq, event, f"refused: {exc}")
            return "done"
        except OSError as exc:  # the link is down: keep the event, retry until it is back
            self.stats.failures += 1
            if self.stats.link_up:
                self.stats.link_up = False
                self._notice(EventKind.LINK_LOST, f"{self.name}: cannot deliver "
                             f"{event.kind.value}: {type(exc).__name__}: {exc}; retrying", event)
            return "link"
        except Exception as exc:  # a bug of the target: a few tries, then park it
            self.stats.failures += 1
            log.exception("%s: %s of cycle %d failed", self.name, event.kind.value, event.cycle)
            if refusals + 1 >= self.policy.max_refusals:
                self._give_up(seq, event, f"failed {self.policy.max_refusals} times: "
                                          f"{type(exc).__name__}: {exc}")
                return "done"
            return "refused"
        if not self.stats.link_up:
            self.stats.link_up = True
            log.warning("%s: link back; delivering %d pending events", self.name,
                        len(self._queue) + self.backlog_rows)
        return "done"

    def _remove(self, seq: int) -> None:
        """Remove a delivered row; if the outbox refuses, later (it is not delivered again)."""
        try:
            self.outbox.remove(seq)
        except STORAGE_ERRORS as exc:
            if not self._unremoved:
                log.error("%s: outbox: cannot remove delivered events (%s: %s); they are "
                          "skipped until it can", self.name, type(exc).__name__, exc)
            self._unremoved.append(seq)

    def _took(self, result: CorrectionResult) -> None:
        """A correction's outcome: counted, told to the loop, a fault reported."""
        self.corrections_done += 1
        if result.applied:
            self.stats.delivered += 1
        elif result.fault:  # refused, or parked in doubt: a failed attempt, and parked
            self.stats.failures += 1
            self.stats.parked += 1
        if self._results is not None:
            self._results.put(result)
        if result.fault:
            self._notices.put(Event(EventKind.PLUGIN_FAULT, -1, time.monotonic(), result.fault,
                                    {"target": self.name, "event_id": result.event_id}))

    def _give_up(self, seq: int | None, event: Event, reason: str) -> None:
        if event.kind is EventKind.CORRECTION and self.channel is not None:
            self._took(self.channel.abandon(seq, event, reason))
        else:
            self._park(seq, event, reason)

    def _park(self, seq: int | None, event: Event | None, reason: str) -> None:
        if seq is not None:
            self.outbox.park(seq, reason)
        self.stats.parked += 1
        if event is not None and event.kind is EventKind.CORRECTION and self.channel:
            self.corrections_done += 1
        what = (f"{event.kind.value} of cycle {event.cycle}" if event is not None
                else "an unreadable event")
        self._notices.put(Event(EventKind.PLUGIN_FAULT, event.cycle if event else -1,
                                time.monotonic(), f"{self.name}: {what} parked, not delivered: "
                                f"{reason}", {"target": self.name}))
        log.error("%s: %s parked: %s", self.name, what, reason)

    def _notice(self, kind: EventKind, message: str, about: Event) -> None:
        log.error(message)
        self._notices.put(Event(kind, about.cycle, time.monotonic(), message,
                                {"target": self.name}))

    def drained(self) -> bool:
        return not self._queue and not self._backlog_until

    def stop(self, timeout_s: float) -> None:
        """Give the queue ``timeout_s`` to drain (a clean stop; a link that is down gets that long
        to come back), then stop; what is left stays in the outbox for the next run (what is
        in memory only is lost, and said)."""
        deadline = time.monotonic() + timeout_s
        while not self.drained() and time.monotonic() < deadline:
            time.sleep(0.01)
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=max(1.0, timeout_s))
        if self.memory_held:
            log.error("%s: %d events held in memory (the outbox could not take them) were not "
                      "delivered and are lost", self.name, self.memory_held)


def correction_targets(targets: list[tuple[str, Any]]) -> list[str]:
    """The names of the targets that take corrections."""
    return [name for name, alarm in targets if getattr(alarm, "correction_spec", None)]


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

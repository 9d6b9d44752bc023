"""One alarm target's delivery thread: its events in order, from this run's queue (the outbox
row is the durable copy) or, first, from the rows an earlier run left in the outbox file.

What a target says: accepted (``deliver`` returns), refused (:class:`TargetRefused`: parked at
once), a link error (``OSError``: refused, reset, timed out: retried with backoff until the
link is back), or a bug (any other exception: ``max_refusals`` tries, then parked). A row the
thread cannot read is parked. Parked events stay in the outbox file's ``parked`` table, each
reported as a ``plugin_fault``. An event older than ``max_age_s`` (if set) is parked rather than
acted on late. Corrections to a target that takes them go through its
:class:`CorrectionChannel`; only those targets count corrections in flight. The fan-out to every
target, and the outbox writes on the loop's thread, are :mod:`.alarm_delivery`.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass
from queue import SimpleQueue
from typing import Any

from dropwatch.monitor.correction_delivery import CorrectionChannel, CorrectionResult, Pending
from dropwatch.storage.outbox import Outbox, Row
from dropwatch.types import Event, EventKind, TargetRefused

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

"""Alarm delivery: in order, at least once, persistent across restarts, bounded, non-blocking."""

import threading
import time

import pytest

from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from dropwatch.types import Event, EventKind

FAST = DeliveryPolicy(backoff_initial_s=0.005, backoff_max_s=0.02, drain_timeout_s=5)
# For targets that stay down: a clean stop waits this long for them, then keeps their events.
SHORT_DRAIN = DeliveryPolicy(backoff_initial_s=0.005, backoff_max_s=0.02, drain_timeout_s=0.2)


def events(n, start=0):
    return [Event(EventKind.OUT_OF_TOLERANCE, cycle=i, t_s=float(i), message=f"e{i}",
                  details={"x_um": float(i)}) for i in range(start, start + n)]


class Target:
    """A target whose link can be cut: deliver raises while ``down``."""

    def __init__(self, down=False, fail_first=0):
        self.down, self.fail_first, self.got, self.attempts = down, fail_first, [], 0
        self.lock = threading.Lock()

    def deliver(self, event):
        with self.lock:
            self.attempts += 1
            if self.down or self.attempts <= self.fail_first:
                raise ConnectionError("link down")
            self.got.append(event)

    def close(self): ...


def wait_until(predicate, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


def test_flaky_target_gets_every_event_once_in_order(tmp_path):
    target = Target(fail_first=3)
    d = Dispatcher([("plc", target)], tmp_path / "o.sqlite", FAST)
    assert d.submit(events(20)) == []
    d.close()
    assert [e.message for e in target.got] == [f"e{i}" for i in range(20)]
    assert [e.details["x_um"] for e in target.got] == [float(i) for i in range(20)]
    assert len({e.details["event_id"] for e in target.got}) == 20
    assert d.workers[0].stats.failures == 3
    lost = d.notices()
    assert [e.kind for e in lost] == [EventKind.LINK_LOST] and "plc" in lost[0].message


def test_pending_events_survive_a_restart_and_come_first(tmp_path):
    outbox = tmp_path / "o.sqlite"
    down = Target(down=True)
    d = Dispatcher([("plc", down)], outbox, SHORT_DRAIN)
    d.submit(events(5))
    wait_until(lambda: down.attempts >= 2)
    d.close()  # the link never came back: the five stay in the outbox
    assert down.got == []
    up = Target()
    d2 = Dispatcher([("plc", up)], outbox, FAST)  # dropwatch restarted, PLC reachable again
    d2.submit(events(3, start=5))
    d2.close()
    assert [e.message for e in up.got] == [f"e{i}" for i in range(8)]


def test_targets_are_independent_and_hear_of_each_others_lost_links(tmp_path):
    good, bad = Target(), Target(down=True)
    d = Dispatcher([("good", good), ("bad", bad)], tmp_path / "o.sqlite", SHORT_DRAIN)
    d.submit(events(4))
    wait_until(lambda: len(good.got) == 4)
    notices = []
    wait_until(lambda: notices.extend(d.notices()) or notices)  # the bad link's news
    d.submit(notices)
    d.close()
    kinds = [e.kind for e in good.got]
    assert kinds == [EventKind.OUT_OF_TOLERANCE] * 4 + [EventKind.LINK_LOST]
    assert d.outbox.pending("bad") == 4  # the lost link's own news is not queued for it


def test_full_outbox_overflows_counted_and_reported(tmp_path):
    policy = DeliveryPolicy(max_pending=3, backoff_initial_s=0.005, drain_timeout_s=0)
    d = Dispatcher([("plc", Target(down=True))], tmp_path / "o.sqlite", policy)
    overflow = d.submit(events(5))
    d.close()
    assert [e.kind for e in overflow] == [EventKind.QUEUE_OVERFLOW] * 2
    assert overflow[0].details == {"target": "plc", "dropped": "out_of_tolerance"}
    assert d.workers[0].stats.overflow == 2 and d.outbox.pending("plc") == 3


def test_a_hanging_target_does_not_block_submit(tmp_path):
    release = threading.Event()

    class Hanging(Target):
        def deliver(self, event):
            release.wait(10)
            super().deliver(event)

    target = Hanging()
    d = Dispatcher([("slow", target)], tmp_path / "o.sqlite", FAST)
    d.submit(events(50))  # returns although the target has not accepted anything
    assert target.got == []
    release.set()
    d.close()
    assert len(target.got) == 50


def test_observers_see_each_cycle_and_their_faults_are_counted(tmp_path):
    class Observer(Target):
        def __init__(self):
            super().__init__()
            self.seen = []

        def observe(self, record):
            if record == "bad":
                raise ValueError("cannot decode")
            self.seen.append(record)

    obs = Observer()
    d = Dispatcher([("panel", obs), ("plain", Target())], tmp_path / "o.sqlite", FAST)
    d.observe("r1")
    d.observe("bad")
    d.observe("r2")
    d.close()
    assert obs.seen == ["r1", "r2"] and d.observe_failures["panel"] == 1


@pytest.mark.parametrize("n", [1, 3])
def test_event_dict_round_trip(n):
    for e in events(n):
        assert Event.from_dict(e.to_dict()) == e


def test_an_event_the_target_keeps_failing_on_is_parked_and_does_not_block_the_rest(tmp_path):
    class Picky(Target):
        def deliver(self, event):
            if event.message == "e1":
                raise ValueError("Unknown command: PAUS")
            super().deliver(event)

    target = Picky()
    policy = DeliveryPolicy(max_refusals=2, backoff_initial_s=0.005, drain_timeout_s=5)
    d = Dispatcher([("printer", target)], tmp_path / "o.sqlite", policy)
    d.submit(events(4))
    d.close()
    assert [e.message for e in target.got] == ["e0", "e2", "e3"]
    parked = d.outbox.parked("printer")
    assert [(e.message, r) for e, r in parked] == [
        ("e1", "failed 2 times: ValueError: Unknown command: PAUS")]
    notices = d.notices()
    assert [n.kind for n in notices] == [EventKind.PLUGIN_FAULT] and "parked" in notices[0].message


def test_events_older_than_max_age_are_parked_not_acted_on(tmp_path):
    outbox = tmp_path / "o.sqlite"
    d = Dispatcher([("printer", Target(down=True))], outbox, SHORT_DRAIN)
    d.submit(events(2))
    d.close()
    time.sleep(0.3)
    late = Target()
    policy = DeliveryPolicy(max_age_s=0.2, backoff_initial_s=0.005, drain_timeout_s=5)
    d2 = Dispatcher([("printer", late)], outbox, policy)
    d2.submit(events(1, start=2))
    d2.close()
    assert [e.message for e in late.got] == ["e2"]
    assert [r.split(":")[0] for _, r in d2.outbox.parked("printer")] == ["expired", "expired"]

"""The in-process hand-over of the composed graph (pure parts: no DDS) and the hot publisher's
"send only when someone listens"."""
from __future__ import annotations

import time

import pytest

from pneumatic_control.nodes.intra import HotPublisher, LocalBus


class Group:
    """A callback group with ``on_drained`` (as the controller's HotGroup)."""

    def __init__(self, log: list) -> None:
        self.log = log

    def on_drained(self) -> None:
        self.log.append("drained")


class FakeNode:
    def count_publishers(self, name: str) -> int:
        return 2


class FakePublisher:
    def __init__(self, subscribers: int = 0, name: str = "/measurement") -> None:
        self.topic_name = name
        self.subscribers = subscribers
        self.sent: list = []

    def get_subscription_count(self) -> int:
        return self.subscribers

    def publish(self, data) -> None:
        self.sent.append(data)

    def assert_liveliness(self) -> str:
        return "delegated"


def never() -> int:
    return time.monotonic_ns() + 10**12


def test_a_message_goes_to_every_local_subscription_in_order_with_its_source_where_asked():
    bus, log = LocalBus(), []
    bus.subscribe(FakeNode(), "/measurement", lambda m: log.append(("eso", m)), None)
    bus.subscribe(FakeNode(), "/measurement", lambda m: log.append(("plant", m)), None, with_source=True)
    bus.subscribe(FakeNode(), "/estimate", lambda m: log.append(("ctl", m)), None)
    bus.deliver("/measurement", b"a", b"gid")
    bus.deliver("/other", b"nobody", None)  # no local subscription: nothing queued
    assert bus.pending == 2 and bus.local_count("/measurement") == 2 and bus.local_count("/x") == 0
    bus.drain(until_ns=never())
    assert log == [("eso", b"a"), ("plant", (b"a", b"gid"))]
    assert bus.pending == 0 and bus.delivered == 2


def test_what_a_callback_publishes_is_delivered_after_it_returns_not_inside_it():
    bus, log = LocalBus(), []
    depth = {"now": 0}

    def eso(m):
        depth["now"] += 1
        log.append(("eso", m, depth["now"]))
        bus.deliver("/estimate", m + b"-est", None)
        depth["now"] -= 1

    def ctl(m):
        log.append(("ctl", m, depth["now"]))

    bus.subscribe(FakeNode(), "/measurement", eso, None)
    bus.subscribe(FakeNode(), "/measurement", ctl, None)
    bus.subscribe(FakeNode(), "/estimate", ctl, None)
    bus.deliver("/measurement", b"m", None)
    bus.drain(until_ns=never())
    # publication order: the measurement to both, then the estimate; never nested in eso's call
    assert log == [("eso", b"m", 1), ("ctl", b"m", 0), ("ctl", b"m-est", 0)]


def test_on_drained_runs_once_each_time_the_queue_runs_empty_and_may_publish_more():
    bus, log = LocalBus(), []
    group = Group(log)
    answers = []

    def on_drained():
        log.append("drained")
        if len(answers) < 3:  # a controller that answers each sample: the answer goes to the plant
            answers.append(1)
            bus.deliver("/valve_command", b"cmd", None)

    group.on_drained = on_drained
    bus.subscribe(FakeNode(), "/measurement", lambda m: log.append(m), group)
    bus.subscribe(FakeNode(), "/estimate", lambda m: log.append(m), group)
    bus.subscribe(FakeNode(), "/valve_command", lambda m: (log.append(m), bus.deliver("/measurement", b"next", None)), None)
    bus.deliver("/measurement", b"m0", None)
    bus.deliver("/estimate", b"e0", None)
    bus.drain(until_ns=never())
    assert log == [b"m0", b"e0", "drained", b"cmd", b"next", "drained", b"cmd", b"next", "drained",
                   b"cmd", b"next", "drained"]


def test_drain_gives_the_loop_its_turn_back_when_the_time_is_up():
    bus = LocalBus()
    group = Group([])
    group.on_drained = lambda: bus.deliver("/measurement", b"again", None)  # forever (lockstep)
    bus.subscribe(FakeNode(), "/measurement", lambda m: None, group)
    bus.deliver("/measurement", b"m", None)
    bus.drain(until_ns=time.monotonic_ns() + 2_000_000)  # returns although more keeps coming
    assert bus.pending == 1 and bus.delivered > 1


def test_a_full_queue_drops_the_oldest_and_counts_it():
    bus, got = LocalBus(depth=3), []
    bus.subscribe(FakeNode(), "/measurement", got.append, None)
    for i in range(5):
        bus.deliver("/measurement", bytes([i]), None)
    assert bus.overflowed == 2 and bus.pending == 3
    bus.drain(until_ns=never())
    assert got == [b"\x02", b"\x03", b"\x04"]


@pytest.mark.parametrize("depth", [0, -1])
def test_bus_depth_must_be_positive(depth):
    with pytest.raises(ValueError, match="depth must be >= 1"):
        LocalBus(depth=depth)


def test_local_subscription_counts_the_graphs_publishers():
    sub = LocalBus().subscribe(FakeNode(), "/measurement", lambda m: None, None)
    assert sub.get_publisher_count() == 2 and sub.topic_name == "/measurement"


@pytest.mark.parametrize("dds, local, sent, wanted", [
    (0, 0, 0, False),   # nobody listens: nothing is sent (and the node need not build it)
    (1, 0, 1, True),    # an outside subscriber
    (0, 2, 0, True),    # local ones only: nothing crosses DDS
    (2, 1, 1, True),
])
def test_hot_publisher_sends_to_dds_only_while_a_reader_is_matched(dds, local, sent, wanted):
    bus, got = LocalBus(), []
    for _ in range(local):
        bus.subscribe(FakeNode(), "/measurement", got.append, None)
    pub = HotPublisher(FakePublisher(dds), bus)
    assert pub.wanted() is wanted and pub.get_subscription_count() == dds + local
    pub.publish(b"x")
    bus.drain(until_ns=never())
    assert len(pub.pub.sent) == sent and got == [b"x"] * local
    assert bus.publishers["/measurement"] == [pub]


def test_hot_publisher_without_a_bus_and_message_objects():
    pub = HotPublisher(FakePublisher(0), None)
    pub.publish(b"x")  # (a separate node: always, for readers its writer has not matched yet)
    assert pub.pub.sent == [b"x"] and not pub.wanted() and pub.gid is None
    msg = object()  # a message object (/clock): DDS only, never the bus
    pub.publish(msg)
    assert pub.pub.sent == [b"x", msg]
    assert pub.assert_liveliness() == "delegated"  # the rest of the publisher's API


def test_drain_returns_when_the_time_is_up_even_without_a_drained_group():
    bus = LocalBus()
    bus.subscribe(FakeNode(), "/measurement", lambda m: bus.deliver("/measurement", m, None), None)  # a cycle
    bus.deliver("/measurement", b"m", None)
    bus.drain(until_ns=time.monotonic_ns() + 2_000_000)
    assert bus.pending == 1 and bus.delivered > 1


class JoiningPublisher(FakePublisher):
    """Its subscription count rises to ``final`` after ``after`` queries (DDS matching meanwhile)."""

    def __init__(self, final: int, after: int) -> None:
        super().__init__(0)
        self.final, self.after, self.queries = final, after, 0

    def get_subscription_count(self) -> int:
        self.queries += 1
        return self.final if self.queries > self.after else 0


def test_the_first_sample_waits_for_its_readers_and_only_the_first():
    pub = JoiningPublisher(final=2, after=5)
    hot, warnings = HotPublisher(pub, None), []
    hot.hold_first(2, timeout_s=10.0, warn=warnings.append)
    hot.publish(b"sample 0")
    assert pub.sent == [b"sample 0"] and pub.queries > 5 and warnings == []
    queried = pub.queries
    hot.publish(b"sample 1")  # (no wait any more: one count query, the send's own)
    assert pub.sent == [b"sample 0", b"sample 1"] and pub.queries == queried


def test_readers_that_do_not_come_cost_the_timeout_once_and_a_line():
    pub, warnings = FakePublisher(1), []
    hot = HotPublisher(pub, None)
    hot.hold_first(3, timeout_s=0.05, warn=warnings.append)
    t0 = time.monotonic()
    hot.publish(b"sample 0")
    assert time.monotonic() - t0 >= 0.05 and pub.sent == [b"sample 0"]
    assert len(warnings) == 1 and "1 of 3 subscribers" in warnings[0] and "/measurement" in warnings[0]
    hot.publish(b"sample 1")
    assert len(warnings) == 1


def test_no_readers_asked_for_is_no_wait():
    pub = JoiningPublisher(final=1, after=1000)
    hot = HotPublisher(pub, None)
    hot.hold_first(0, timeout_s=10.0)
    hot.publish(b"x")
    assert pub.queries == 0 and pub.sent == [b"x"]  # (a separate node: DDS send without a count)


@pytest.mark.parametrize("readers, timeout_s", [(-1, 1.0), (1, -0.1), (1, float("inf")), (1, float("nan"))])
def test_a_bad_hold_is_refused(readers, timeout_s):
    with pytest.raises(ValueError, match="readers must be >= 0"):
        HotPublisher(FakePublisher(), None).hold_first(readers, timeout_s=timeout_s)

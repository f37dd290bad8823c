"""The one subscriber list every publisher in the station uses."""

from __future__ import annotations

import threading

import pytest

from gcs.telemetry.subscribers import Subscribers


def test_every_subscriber_gets_every_item_and_unsubscribing_is_idempotent():
    subs: Subscribers[int] = Subscribers()
    a, b = [], []
    stop_a = subs.subscribe(a.append)
    subs.subscribe(b.append)
    subs.notify(1)
    stop_a()
    stop_a()
    subs.notify(2)
    assert (a, b, len(subs)) == ([1], [1, 2], 1)


def test_the_same_callback_twice_is_two_subscriptions():
    subs: Subscribers[int] = Subscribers()
    got = []
    first = subs.subscribe(got.append)
    subs.subscribe(got.append)
    subs.notify(7)
    first()
    subs.notify(8)
    assert got == [7, 7, 8]


def test_a_raising_subscriber_is_counted_and_the_rest_still_run():
    subs: Subscribers[str] = Subscribers()
    got = []

    def broken(item):
        raise RuntimeError(item)

    subs.subscribe(broken)
    subs.subscribe(got.append)
    for item in "abc":
        subs.notify(item)
    assert got == ["a", "b", "c"] and subs.errors == 3


def test_a_subscriber_may_unsubscribe_itself_while_being_notified():
    subs: Subscribers[int] = Subscribers()
    got = []

    def once(item):
        got.append(item)
        stop()

    stop = subs.subscribe(once)
    subs.notify(1)
    subs.notify(2)
    assert got == [1]


def test_concurrent_subscribe_and_notify():
    subs: Subscribers[int] = Subscribers()
    counts = []

    def churn():
        for _ in range(200):
            subs.subscribe(lambda _: None)()

    threads = [threading.Thread(target=churn) for _ in range(4)]
    for t in threads:
        t.start()
    subs.subscribe(counts.append)
    for i in range(500):
        subs.notify(i)
    for t in threads:
        t.join(timeout=5)
    assert counts == list(range(500)) and subs.errors == 0


def test_a_non_callable_is_refused():
    with pytest.raises(ValueError, match="callable"):
        Subscribers().subscribe(42)

"""Change events with a life (gcs.server.events): revisions recorded, a recovery clears
the loss of the same motor from the same source, acknowledgement."""

import pytest

from gcs.server.events import EventLog


@pytest.fixture
def log():
    recorded = []
    events = EventLog(recorded.append, clock=lambda: 100.0)
    return events, recorded


def test_every_revision_is_recorded_and_unchanged_reports_are_not(log):
    events, recorded = log
    first = events.report("station", 0, "roll", 12.3, None, None)
    assert first.kind == "change" and first.revision == 0 and first.id == 1
    assert first.text == "roll: model changed at t = 12.3 s, no single motor"
    assert events.report("station", 0, "roll", 12.3, None, None) is None
    named = events.report("station", 0, "roll", 12.3, 2, -0.16)
    sharper = events.report("station", 0, "roll", 12.3, 2, -0.29)
    assert (named.revision, sharper.revision) == (1, 2) and sharper.id == 1
    assert sharper.text == "roll: motor 2 effectiveness -29 %" and sharper.kind == "loss"
    assert [r.revision for r in recorded] == [0, 1, 2]
    assert [r.text for r in recorded][-1] == sharper.text
    assert events.events() == (sharper,)


def test_a_recovery_clears_that_motors_loss_only_from_its_source(log):
    events, _ = log
    station_loss = events.report("station", 0, "pitch", 10.0, 1, -0.3)
    onboard_loss = events.report("onboard", ("pitch", 10.0), "pitch", 10.0, 1, -0.3)
    other = events.report("station", 1, "roll", 11.0, 2, -0.3)
    recovery = events.report("station", 2, "pitch", 20.0, 1, 0.41)
    assert recovery.kind == "recovery" and recovery.text == "pitch: motor 1 recovered (+41 %)"
    by_id = {e.id: e for e in events.events()}
    assert by_id[station_loss.id].state == "cleared"
    assert by_id[station_loss.id].cleared_by == recovery.id
    assert by_id[onboard_loss.id].state == "active"  # the vehicle has not said so yet
    assert by_id[other.id].state == "active"  # another motor
    assert recovery.state == "active"


def test_a_recovery_stays_a_recovery_as_it_is_refined(log):
    events, recorded = log
    loss = events.report("onboard", ("roll", 10.0), "roll", 10.0, 2, -0.29)
    first = events.report("onboard", ("roll", 20.0), "roll", 20.0, 2, 0.26)
    refined = events.report("onboard", ("roll", 20.0), "roll", 20.0, 2, 0.38)
    assert first.kind == refined.kind == "recovery" and refined.revision == 1
    assert refined.text == "roll: motor 2 recovered (+38 %)"
    assert {e.id: e for e in events.events()}[loss.id].cleared_by == first.id
    # a later change of the same motor with no loss left to come back from is a gain
    assert events.report("onboard", ("roll", 30.0), "roll", 30.0, 2, 0.2).kind == "gain"
    assert [r.kind for r in recorded if r.id == first.id] == ["recovery", "recovery"]


def test_a_gain_without_a_loss_is_a_gain_not_a_recovery(log):
    events, _ = log
    assert events.report("station", 0, "roll", 5.0, 4, 0.2).kind == "gain"


def test_acknowledge_marks_seen_and_unknown_ids_fail(log):
    events, recorded = log
    loss = events.report("station", 0, "roll", 5.0, 2, -0.3)
    seen = events.acknowledge(loss.id, "rest:127.0.0.1")
    assert seen.state == "acknowledged" and seen.acknowledged_by == "rest:127.0.0.1"
    assert seen.active and recorded[-1] == seen
    assert events.acknowledge(loss.id, "someone else").acknowledged_by == "rest:127.0.0.1"
    with pytest.raises(KeyError):
        events.acknowledge(99, "x")

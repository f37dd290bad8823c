"""The dashboard's panels without a browser: their pure pieces (formatting, the link
rule, the strip, alarms, plot data, the token gate, hold-to-confirm) and the
per-client controls against a real viser server on 127.0.0.1 (clients on raw
websockets). The browser runs are in test_dashboard_browser.py.
"""

from __future__ import annotations

import math
import threading
import time
import urllib.request
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from dashboard_fakes import (
    MODEL,
    FakeSession,
    estimates,
    flown_params,
    link,
    make_history,
    make_snapshot,
)

from gcs.estimator.verdict import axis_verdict
from gcs.server.http_guard import GuardLimits
from gcs.server.state import ChangeReport, VehicleStatus
from gcs.ui import format as fmt
from gcs.ui.alarms import alarm_row, alarm_rows, alarms_html, unacknowledged
from gcs.ui.controls import HoldToConfirm, TokenGate, plan_table, readback_table, token_matches
from gcs.ui.dashboard import Dashboard, choose_layout, due_tabs, operator_first
from gcs.ui.plots import (
    SERIES_PER_TERM,
    FlownModel,
    hold,
    plot_axes,
    plot_data,
    plot_range,
    plot_series,
    readout_html,
)
from gcs.ui.scene import attitude_wxyz, failed_motors, motor_color
from gcs.ui.status import LinkAssessor, not_live, status_view, stopped_html

TOKEN = "correct horse battery"


# -- the 3D view's rotation ---------------------------------------------------------------
def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _matrix(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


H = math.sqrt(0.5)


@pytest.mark.parametrize(("attitude", "expected"), [
    ((0.0, 0.0, 0.0), (1, 0, 0, 0)),
    ((math.pi / 2, 0.0, 0.0), (H, H, 0, 0)),  # roll right: about north, same sense
    ((0.0, math.pi / 2, 0.0), (H, 0, -H, 0)),  # nose up: about east = -y(west)
    ((0.0, 0.0, math.pi / 2), (H, 0, 0, -H)),  # heading east: about down = -z(up)
    ((0.0, 0.0, math.pi), (0, 0, 0, -1)),  # heading south (q and -q: the same turn)
    (None, (1, 0, 0, 0)),
])
def test_attitude_quaternion_analytic_cases(attitude, expected):
    q = attitude_wxyz(attitude)
    assert np.allclose(q, expected, atol=1e-12) or np.allclose(-q, expected, atol=1e-12)
    assert math.isclose(np.linalg.norm(q), 1.0, rel_tol=1e-12)


def test_attitude_quaternion_matches_the_rotation_matrices_and_the_physics():
    d = np.diag([1.0, -1.0, -1.0])  # NED -> (north, west, up), and FRD -> FLU
    rng = np.random.default_rng(3)
    for roll, pitch, yaw in rng.uniform([-3, -1.5, -3.1], [3, 1.5, 3.1], size=(50, 3)):
        expected = d @ _rz(yaw) @ _ry(pitch) @ _rx(roll) @ d
        assert np.allclose(_matrix(attitude_wxyz((roll, pitch, yaw))), expected, atol=1e-12)
    forward, left = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    assert _matrix(attitude_wxyz((0, 0.5, 0))) @ forward @ [0, 0, 1] > 0.4  # nose up
    assert np.allclose(_matrix(attitude_wxyz((0, 0, math.pi / 2))) @ forward, [0, -1, 0])  # east
    assert (_matrix(attitude_wxyz((0.5, 0, 0))) @ left)[2] > 0.4  # roll right: left side up


def test_failed_motors_follow_the_events_in_force():
    cut = ChangeReport("onboard", "roll", 25.0, 2, -0.29, "", id=1, kind="loss")
    vague = ChangeReport("station", "yaw", 26.0, None, None, "", id=2)
    assert failed_motors([cut, vague]) == {2}
    recovered = ChangeReport("onboard", "roll", 40.0, 2, +0.41, "", id=3, kind="recovery")
    assert failed_motors([replace(cut, active=False, cleared_by=3), recovered]) == set()
    assert motor_color(1500.0, failed=True) == (230, 30, 30)
    assert motor_color(1000.0) != motor_color(2000.0)


# -- formatting ---------------------------------------------------------------------------
def test_numbers_keep_their_sign_and_say_unknown():
    assert fmt.value(-0.0012) == "-0.0012" and fmt.value(None) == "—"
    assert fmt.pm(-0.095, 0.0019) == "-0.095 ± 0.0038"
    assert fmt.pm(1.0, math.inf) == "1 ± ∞"
    assert fmt.percent(-0.294) == "-29 %" and fmt.percent(0.0, 1) == "+0.0 %"
    assert fmt.duration(4.23) == "4.2 s" and fmt.duration(185) == "3 min 05 s"
    assert fmt.attitude((0.1, -0.05, math.pi)) == "roll +5.7° pitch -2.9° yaw +180.0°"


# -- the link rule and the strip ---------------------------------------------------------
def test_link_word_is_the_links_own_rule():
    """One rule on every surface: degraded exactly when the link names a problem
    (``LinkHealth.problems``, as REST /api/health says), whatever the figures."""
    a = LinkAssessor()
    assert a.assess(link(), 0.0).word == "up"
    assert a.assess(link(imu_hz=85.0, received=5100), 1.0).word == "up"  # above the floor
    problem = "IMU at 72 Hz (nominal 100)"
    state = a.assess(link(imu_hz=72.0, received=5200, problems=(problem,)), 2.0)
    assert state.word == "degraded" and state.level == "warn" and state.reasons == (problem,)
    lost = a.assess(link(connected=False, heartbeat_age_s=4.2, message_age_s=4.2), 20.0)
    assert lost.word == "lost" and lost.age_s == pytest.approx(4.2)
    assert a.assess(link(heartbeat_age_s=None), 21.0).word == "waiting"


def test_the_strip_shows_the_loss_of_the_last_five_seconds():
    """A burst's loss shows while it lasts, then the figure goes back to 0."""
    a = LinkAssessor()
    a.assess(link(lost=0, received=1000), 0.0)
    burst = a.assess(link(lost=40, received=1460), 4.0)
    assert burst.recent_loss_percent == pytest.approx(8.0)
    for k in range(1, 12):
        later = a.assess(link(lost=40, received=1460 + 100 * k), 4.0 + k)
    assert later.recent_loss_percent == pytest.approx(0.0)


def _strip(snap, now=None, **link_state):
    state = LinkAssessor().assess(snap.link, snap.wall_time_s)
    return status_view(snap, state, snap.wall_time_s if now is None else now)


def test_status_strip_says_every_state():
    faulted = VehicleStatus(armed=True, mode="STABILIZE", excitation=True, adaptive=True,
                            failure_injection=True, injected_faults=(2,))
    view = _strip(make_snapshot(vehicle=faulted))
    for words in ("UP 100 Hz", "ARMED · STABILIZE", "EXCITATION", "ADAPTIVE",
                  "MOTOR 2 CUT", "SIGNING", "OFF", "20261214-101500", "roll +5.7°"):
        assert words in view.html, words
    assert view.banner is None and not view.frozen
    assert 'data-t="30.000"' in view.html and "gcs-watchdog" in view.html
    idle = _strip(make_snapshot(vehicle=VehicleStatus(armed=False, excitation=False),
                                recording=None))
    assert "DISARMED" in idle.html and "NOT RECORDED" in idle.html
    degraded = _strip(make_snapshot(link_health=link(
        imu_hz=64.0, problems=("IMU at 64 Hz (nominal 100)",))))
    assert "DEGRADED 64 Hz" in degraded.html and degraded.banner.level == "warn"
    assert not degraded.frozen
    # The link's own problems count, and are not said twice.
    stated = _strip(make_snapshot(link_health=link(
        imu_hz=70.0, problems=("IMU at 70 Hz (nominal 100)", "signing: wrong key"))))
    assert stated.banner.text == ("LINK DEGRADED: IMU at 70 Hz (nominal 100); "
                                  "signing: wrong key")


def test_link_lost_and_stale_banners_grey_the_estimates():
    lost = make_snapshot(link_health=link(connected=False, heartbeat_age_s=4.2,
                                          message_age_s=4.2), stale=True, sample_age_s=4.2)
    view = _strip(lost)
    assert view.banner.text.startswith("LINK LOST 4.2 s") and view.frozen
    assert ".uplot-container{opacity" in view.html and "link up" not in view.html.lower()
    assert not_live(lost, view.link, lost.wall_time_s) == "LINK LOST 4.2 s"
    stale = make_snapshot(stale=True, sample_age_s=0.8)
    view = _strip(stale)
    assert view.banner.text.startswith("NO TELEMETRY 0.8 s") and view.frozen
    assert not_live(stale, view.link, stale.wall_time_s) == "NO TELEMETRY 0.8 s"
    old = make_snapshot()
    view = _strip(old, now=old.wall_time_s + 5.0)
    assert view.banner.text.startswith("STATION NOT UPDATING")
    assert "STATION STOPPED" in stopped_html() and "link up" not in stopped_html().lower()
    live = make_snapshot()
    assert not_live(live, _strip(live).link, live.wall_time_s) is None


def test_signing_words_from_the_link_when_it_has_them():
    from types import SimpleNamespace

    from gcs.ui.status import signing_chip

    assert signing_chip(link(signing="on"))[:2] == ("ON", "ok")
    assert signing_chip(link(signing="off"))[:2] == ("OFF", "off")
    assert signing_chip(link(signing="wrong key"))[:2] == ("WRONG KEY", "alarm")
    assert signing_chip(link(signing="vehicle unsigned"))[:2] == ("VEHICLE UNSIGNED", "alarm")
    older = SimpleNamespace(**{k: v for k, v in vars(link()).items() if k != "signing"})
    assert signing_chip(older)[:2] == ("n/a", "off")  # a link that does not say
    older.signature_rejected = 3
    assert signing_chip(older)[:2] == ("REJECTING (3)", "warn")
    view = _strip(make_snapshot(link_health=link(signing="on")))
    assert "gcs-chip gcs-ok" in view.html and ">ON<" in view.html


# -- alarms ------------------------------------------------------------------------------
def test_alarm_rows_carry_the_life_of_each_event():
    now = time.time()
    cut = ChangeReport("station", "roll", 21.03, 2, -0.29, "roll: motor 2 effectiveness -29 %",
                       id=1, kind="loss", detected_wall_s=now - 10)
    seen = ChangeReport("onboard", "roll", 21.1, 2, -0.28, "roll: motor 2 ...", id=2,
                        kind="loss", detected_wall_s=now - 9, acknowledged_by="dashboard:3")
    gone = ChangeReport("station", "pitch", 5.0, 1, -0.1, "pitch ...", id=3, kind="loss",
                        detected_wall_s=now - 60, active=False, cleared_by=4)
    rows, more = alarm_rows([gone, seen, cut])
    assert [r.id for r in rows] == [3, 2, 1] and more == 0  # newest first, whatever the state
    first = rows[2]
    assert (first.state, first.state_text, first.motor, first.change, first.kind) == (
        "active", "ACTIVE", "2", "-29 %", "loss")
    assert first.vehicle_t == "21.03 s" and first.wall == fmt.wall_clock(now - 10)
    assert rows[1].state_text == "acknowledged by dashboard:3"
    assert rows[0].state_text == "cleared by #4"
    html = alarms_html(rows)
    assert 'gcs-alarm-active" data-id="1"' in html and "cleared by #4" in html
    assert [e.id for e in unacknowledged([gone, seen, cut])] == [1]
    # An acknowledge changes a row's state, not its place.
    acked = replace(cut, acknowledged_by="dashboard:3")
    assert [r.id for r in alarm_rows([gone, seen, acked])[0]] == [3, 2, 1]
    many = [replace(gone, id=10 + k) for k in range(20)]
    rows, more = alarm_rows([cut, *many])  # the unacknowledged alarm is always listed
    assert len(rows) == 13 and more == 8 and rows[-1].id == 1


def test_a_recovery_is_information_and_acknowledged_alarms_are_not_new():
    """Issue 20, finding 3: after a motor's recovery the strip read "2 ACTIVE · 2 NEW"
    (the recoveries counted as alarms) and, after both were acknowledged, "2 ACTIVE"
    for the rest of the session."""
    from gcs.ui.alarms import alarm_counts, event_level

    loss = ChangeReport("station", "roll", 21.0, 2, -0.29, "roll: motor 2 -29 %", id=1,
                        kind="loss", active=False, cleared_by=2)
    back = ChangeReport("station", "roll", 40.0, 2, 0.41, "roll: motor 2 recovered", id=2,
                        kind="recovery")
    assert alarm_counts([loss, back]) == (0, 0, 1)
    assert event_level(back) == "info" and event_level(loss) == "off"
    assert unacknowledged([loss, back]) == []  # nothing to acknowledge
    row = alarm_row(back)
    assert row.state == "recovered" and "information" in row.state_text
    strip = status_view(make_snapshot(events=(loss, back)), LinkAssessor().assess(
        link(), time.time()), time.time()).html
    assert "none · 1 RECOVERED" in strip and "ACTIVE" not in strip
    seen = replace(loss, active=True, cleared_by=None, acknowledged_by="dashboard:1")
    assert alarm_counts([seen]) == (1, 0, 0)
    strip = status_view(make_snapshot(events=(seen,)), LinkAssessor().assess(
        link(), time.time()), time.time()).html
    assert "1 ACKNOWLEDGED" in strip and "NEW" not in strip


# -- plots -------------------------------------------------------------------------------
def test_plot_data_spans_the_window_from_the_start_and_is_bounded():
    params = ("Br", "Cr")
    series, bands = plot_series(params)
    empty = plot_data({}, params, 0.0, 60.0, 120)  # before any telemetry
    assert len(empty) == len(series) == 1 + SERIES_PER_TERM * len(params)
    assert list(empty[0]) == [-60.0, 0.0] and all(len(a) == 2 for a in empty)
    history = make_history(5000, t0=100.0)  # far more than a window
    t_end = history["t"][-1] + 0.3
    data = plot_data(history, params, t_end, 60.0, 120, params=flown_params())
    x = data[0]
    assert x[0] == -60.0 and x[-1] == 0.0 and len(x) <= 120 and np.all(np.diff(x) > 0)
    assert all(len(a) == len(x) and a.dtype == np.float64 for a in data)
    # The same rows are picked at the next update (buckets on vehicle time).
    later = plot_data(history, params, t_end + 0.1, 60.0, 120)
    assert np.intersect1d(x[1:-1] + t_end, later[0][1:-1] + t_end + 0.1).size > 100
    for band in bands:
        hi, lo = band["series"]
        value = data[hi - 2]
        ok = np.isfinite(data[hi])
        assert ok.all() and np.all(data[hi][ok] > value[ok]) and np.all(data[lo] < value)
    # The flown model is the vehicle's NDI_* value, as a line.
    assert np.all(data[7] == -0.095)  # the first term's seventh series
    lo, hi = plot_range(data)
    assert lo < -0.1 and hi > 0.09


def test_a_missing_value_holds_the_last_one_and_nothing_before_the_first():
    assert np.array_equal(hold(np.array([np.nan, 1.0, np.nan, 3.0, np.nan])),
                          [np.nan, 1.0, 1.0, 3.0, 3.0], equal_nan=True)
    history = make_history(600, t0=0.0)  # onboard only from its second half
    data = plot_data(history, ("Br",), 60.0, 60.0, 120)
    onboard = data[4]
    assert np.isnan(onboard[:10]).all() and np.isfinite(onboard[-50:]).all()
    assert np.isfinite(data[1][1:]).all()  # station: every sd gap held


def test_flown_model_steps_where_a_push_landed():
    flown = FlownModel()
    flown.note(10.0, flown_params(), ("Br",))
    flown.note(20.0, flown_params(NDI_BR=-0.067), ("Br",))
    flown.note(21.0, flown_params(NDI_BR=-0.067), ("Br",))  # unchanged: not a new row
    x = np.array([0.0, 15.0, 19.9, 20.0, 30.0])
    assert list(flown.at("Br", x)) == [-0.095, -0.095, -0.095, -0.067, -0.067]


def test_axes_are_titled_and_wide_enough_for_negative_ticks():
    x_axis, y_axis = plot_axes("yaw")
    assert "vehicle time" in x_axis["label"] and "rad/s²/µs" in y_axis["label"]
    assert y_axis["size"] >= 60
    assert "label" not in plot_axes("roll", time_title=False)[0]
    assert plot_range((np.zeros(2), np.array([-0.0012, 0.0011])))[0] < -0.0012


def test_readout_gives_value_two_sigma_and_verdict_in_words():
    station = estimates()["roll"]
    onboard = estimates(0.7, "warming_up")["roll"]
    verdicts = (axis_verdict(station, MODEL), axis_verdict(onboard, MODEL))
    html = readout_html(MODEL.axis("roll"), station, onboard, verdicts, flown_params(), 30.0)
    assert "-0.095 ± 0.0038" in html and "station <b" in html
    assert "gcs-verdict-usable" in html and "warming up ✗" in html
    assert "onboard warming up: too little data" in html and "30.0 s" in html
    assert ">-0.095</td>" in html  # the flown value


def test_one_word_one_colour_and_poorly_determined_said_in_the_readout():
    """Issue 20, finding 2: the station's "ok" was amber (poorly determined, said only
    on hover) beside the onboard's green "ok"."""
    from gcs.estimator.verdict import WORDS
    from gcs.ui.verdicts import POORLY_DETERMINED, STYLES, style_of

    assert set(WORDS.values()) | {"stale"} <= set(STYLES)  # every word has one style
    station = estimates()["yaw"]
    wide = replace(station, sigmas=tuple(
        abs(v) * (0.58 if p == "By3" else 0.02) for p, v in zip(station.parameters,
                                                             station.values, strict=True)))
    poor, fine = axis_verdict(wide, MODEL), axis_verdict(station, MODEL)
    assert poor.usable and fine.usable and poor.word == fine.word == "ok"
    assert style_of(poor).word == POORLY_DETERMINED and style_of(fine).word == "ok"
    html = readout_html(MODEL.axis("yaw"), wide, station, (poor, fine), flown_params(), 30.0)
    ok_color, poor_color = STYLES["ok"].color, STYLES[POORLY_DETERMINED].color
    assert f'style="color:{ok_color}">ok</b>' in html  # the onboard: green ok
    assert f'style="color:{poor_color}">poorly determined</b>' in html
    assert f'style="color:{poor_color}">ok</b>' not in html  # never an amber "ok"
    assert "(±116 % poor)" in html  # in the row of the term itself, not only on hover
    assert "station poorly determined: By3 ±116 %" in html


def test_layout_for_a_laptop_and_a_tablet():
    laptop, tablet = choose_layout(1280, 720), choose_layout(820, 1180)
    assert laptop.name == "wide" and laptop.plots_width_px >= 400
    assert 3 * laptop.plot_height_px < 720 - 300  # three plots and their readouts fit
    assert tablet.name == "stacked" and tablet.plots_width_px is None
    assert 820 - tablet.control_width_px >= 360  # room for the 3D view


def test_the_operators_tabs_are_drawn_before_the_observers():
    """Each push goes to the tabs with the operator token entered first, the others in
    the order they connected: twenty observers' tabs queue behind the operator's."""
    from types import SimpleNamespace

    tabs = [SimpleNamespace(name=n, controls=SimpleNamespace(unlocked=u))
            for n, u in (("o1", False), ("op", True), ("o2", False), ("op2", True))]
    assert [t.name for t in operator_first(tabs)] == ["op", "op2", "o1", "o2"]
    assert [t.name for t in operator_first(tabs[::2])] == ["o1", "o2"]


# -- the token gate and hold-to-confirm ----------------------------------------------------
def test_token_gate_counts_wrong_tries_and_locks_out():
    assert token_matches(TOKEN, TOKEN) and not token_matches(TOKEN[:-1], TOKEN)
    assert not token_matches("", "")
    with pytest.raises(ValueError, match="non-empty operator token"):
        TokenGate("")
    gate = TokenGate(TOKEN, limits=GuardLimits(failures=3, window_s=60.0, lock_s=30.0))
    assert "enter the operator token" in gate.check("", 0.0).message
    assert gate.check("nope", 1.0).message.startswith("wrong token (1 of 3 tries")
    assert gate.check("nope", 2.0).message.startswith("wrong token (2 of 3 tries")
    third = gate.check("nope", 3.0)
    assert "locked out for 30 s" in third.message and third.locked_out_s == 30.0
    refused = gate.check(TOKEN, 10.0)  # even the right token, during the lockout
    assert not refused.ok and "try again in 23 s" in refused.message
    assert gate.locked_out(32.9) is not None and gate.locked_out(33.1) is None
    assert gate.check(TOKEN, 33.1).ok
    # Old wrong tries fall out of the window.
    gate.check("nope", 100.0)
    gate.check("nope", 101.0)
    assert gate.check("nope", 200.0).message.startswith("wrong token (1 of 3")
    # The REST API's policy, by default: 5 tries, then 30 s, doubled the next time.
    assert TokenGate(TOKEN).limits == GuardLimits() and GuardLimits().failures == 5
    gate.check("nope", 201.0)
    assert gate.check("nope", 202.0).locked_out_s == 30.0  # (the right token reset its count)
    gate.check("nope", 240.0)
    gate.check("nope", 241.0)
    assert gate.check("nope", 242.0).locked_out_s == 60.0  # doubled: no right token between


def test_hold_to_confirm_arms_counts_down_and_lapses():
    c = HoldToConfirm(arm_s=3.0, window_s=10.0)
    assert c.view(0.0).state == "idle"
    assert c.confirm(0.0).payload is None
    c.request("fault 2", 0.0)
    v = c.view(1.0)
    assert v.state == "arming" and v.seconds_left == pytest.approx(2.0)
    early = c.confirm(1.0)  # a double-click never confirms
    assert early.payload is None and "not yet" in early.message
    assert c.view(3.5).state == "ready" and c.view(3.5).seconds_left == pytest.approx(9.5)
    assert c.confirm(3.5).payload == "fault 2"
    assert c.confirm(3.6).payload is None  # once only
    c.request("push p1", 20.0)
    assert c.view(33.1).state == "idle" and c.take_lapsed() == "push p1"
    assert c.take_lapsed() is None
    c.request("adaptive", 40.0)
    assert c.cancel() == "adaptive" and c.view(44.0).state == "idle"


def test_plan_and_readback_tables():
    session = FakeSession()
    plan = session.plan_push("station")
    table = plan_table(plan.rows)
    assert "| NDI_BR | -0.095 | -0.067 ± 0.002 | -29.5 % | yes |" in table
    assert "| NDI_CR | 0.087 | 0.087 ± 0.06 | +0.0 % | no: poorly determined |" in table
    rb = readback_table([{"name": "NDI_BR", "expected": -0.067, "read": -0.0669,
                          "match": False}])
    assert "| NDI_BR | -0.067 | -0.0669 | **NO** |" in rb


# -- a real viser server, clients on raw websockets -------------------------------------------
class _Client:
    """A minimal viser websocket client: connects, reports a camera as the browser does
    (viser counts a client as connected from its first camera message, and only then
    builds its per-client GUI), and drains what the server sends."""

    def __init__(self, url: str, width: int = 1280, height: int = 720) -> None:
        import msgspec
        import viser
        from websockets.sync.client import connect

        self.ws = connect(url.replace("http", "ws", 1),
                          subprotocols=[f"viser-v{viser.__version__}"], open_timeout=5)
        self.ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0),
            "position": (0.0, 0.0, 1.0), "fov": 1.0, "near": 0.01, "far": 100.0,
            "image_height": height, "image_width": width, "look_at": (0.0, 0.0, 0.0),
            "up_direction": (0.0, 0.0, 1.0)}))
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        try:
            while True:
                self.ws.recv()
        except Exception:
            return

    def close(self) -> None:
        self.ws.close()


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def served(tmp_path):
    from dashboard_fakes import write_session_folder

    session = FakeSession(write_session_folder(tmp_path / "session"))
    now = [0.0]
    dashboard = Dashboard(session, TOKEN, port=0, clock=lambda: now[0]).start()
    clients: list[_Client] = []

    def connect(width: int = 1280, height: int = 720):
        before = {v.client_id for v in dashboard.views()}
        clients.append(_Client(dashboard.url, width, height))
        wait_for(lambda: {v.client_id for v in dashboard.views()} - before, 5.0,
                 "the server to build a new client's panels")
        new = ({v.client_id for v in dashboard.views()} - before).pop()
        return dashboard.view(new)

    yield session, dashboard, connect, now
    for c in clients:
        c.close()
    dashboard.stop()


def test_server_binds_loopback_serves_the_page_and_lays_out_per_window(served):
    session, dashboard, connect, _now = served
    assert dashboard.server.get_host() == "127.0.0.1"
    with urllib.request.urlopen(dashboard.url, timeout=5) as response:
        assert response.status == 200 and b"<html" in response.read().lower()
    assert session.subscribers
    laptop, tablet = connect(1280, 720), connect(820, 1180)
    assert laptop.layout.name == "wide" and tablet.layout.name == "stacked"
    session.publish()
    wait_for(lambda: dashboard.updates > 0 and dashboard.plot_updates > 0, 5.0, "an update")
    assert dashboard.update_errors == 0
    assert "ALARMS" in laptop.status.content and "1 ACTIVE" in laptop.status.content
    assert laptop.scene.rotor_rgb[1] == (230, 30, 30)  # motor 2 red
    x = laptop.plots.handles["yaw"].data[0]
    assert x[0] == -60.0 and x[-1] == 0.0 and len(x) <= dashboard.max_plot_points


def test_token_unlocks_only_that_client_and_wrong_tokens_say_so(served):
    session, _dashboard, connect, _now = served
    a, b = connect().controls, connect().controls
    assert a.who != b.who and a.who.startswith("dashboard:")
    assert all(h.disabled for h in a.controls + b.controls)
    assert not a.enter_token("wrong")
    assert "wrong token (1 of 5" in a.gate_text.content and a.token.value == ""
    a.set_excitation(True)  # a click on a locked control (viser does not refuse it)
    assert session.of("set_excitation") == []
    assert a.enter_token(TOKEN) and a.unlocked and a.token.value == ""
    assert not any(h.disabled for h in a.controls)
    assert all(h.disabled for h in b.controls) and not b.unlocked
    b.set_excitation(True)
    b.request_fault(1)
    b.confirm_pending()
    # nothing reached the vehicle; the wrong token is on the operator log
    assert [c[:3] for c in session.calls] == [("note_operator", a.who, "operator token")]
    a.set_excitation(True)
    assert session.of("set_excitation") == [("set_excitation", True, a.who)]
    assert "EXC_ENABLE = 1" in a.result.content and "EXC_ENABLE" not in b.result.content
    a.lock()
    assert all(h.disabled for h in a.controls)


def test_observers_get_the_plots_and_strip_at_their_own_pace():
    """The operator's tab (token entered) gets every plot pass and strip; an observer's
    gets them at the observers' rates (1 and 4 a second by default: the station serves
    twenty observers at about half the cost). A tab that unlocks is served in full from
    the next pass; one just connected is drawn at once whatever its role."""
    from types import SimpleNamespace

    def tab(unlocked: bool) -> SimpleNamespace:
        return SimpleNamespace(controls=SimpleNamespace(unlocked=unlocked), plots_at=-1e9)

    op, watcher = tab(True), tab(False)
    # plot passes every 0.5 s; the observer's gap 0.75 s (0.75 of its 1 s period)
    passes = [due_tabs([op, watcher], "plots_at", 0.75, now) for now in (0.0, 0.5, 1.0, 1.5)]
    assert passes == [[op, watcher], [op], [op, watcher], [op]]
    assert op.plots_at == 1.5 and watcher.plots_at == 1.0
    watcher.controls.unlocked = True  # the observer enters the token
    assert due_tabs([op, watcher], "plots_at", 0.75, 1.6) == [op, watcher]

    with pytest.raises(ValueError, match="observers' rates"):
        Dashboard(FakeSession(), TOKEN, observer_plot_rate_hz=3.0)  # above the operator's 2


def test_an_observers_tab_is_served_at_its_rate_on_the_real_server(served):
    session, dashboard, connect, _now = served
    operator, observer = connect(), connect()
    assert operator.controls.enter_token(TOKEN)
    def counting(panel, tally: dict, name: str) -> None:
        show = panel.show

        def counted(*args, **kwargs):
            tally[name] += 1
            return show(*args, **kwargs)

        panel.show = counted

    mine, theirs = {"plots": 0, "strip": 0}, {"plots": 0, "strip": 0}
    for view, tally in ((operator, mine), (observer, theirs)):
        counting(view.plots, tally, "plots")
        counting(view.status, tally, "strip")
    deadline = time.monotonic() + 4.0
    while time.monotonic() < deadline:  # snapshots at 25 a second, as the session's
        session.publish()
        time.sleep(0.04)
    counts = {"operator": mine, "observer": theirs}
    assert dashboard.update_errors == 0
    assert 6 <= mine["plots"] <= 10 and 2 <= theirs["plots"] <= 5, counts  # 2/s, 1/s
    assert mine["strip"] >= 24 and theirs["strip"] <= 18, counts  # 8/s, 4/s at most
    assert theirs["strip"] >= 10 and theirs["plots"] >= 2  # served, not starved


def test_the_strip_says_which_autopilot_and_frame():
    snap = make_snapshot()
    assert "AUTOPILOT" not in _strip(snap).html  # the contract's vehicle: nothing to say
    ardupilot = replace(snap.vehicle, autopilot="ardupilot", autopilot_name="ArduPilot",
                        frame="x", frame_source="frame x from parameter FRAME = 1",
                        version={"flight_sw": "3.3.0"})
    html = _strip(replace(snap, vehicle=ardupilot)).html
    assert "ARDUPILOT 3.3.0 · X" in html and "FRAME = 1" in html
    hexa = replace(ardupilot, frame=None, frame_source="FRAME_CLASS = 2 (hexa)")
    assert "FRAME UNKNOWN" in _strip(replace(snap, vehicle=hexa)).html


def test_actions_the_vehicle_lacks_stay_disabled_with_the_reason(served):
    session, _dashboard, connect, _now = served
    view = connect()
    controls = view.controls
    assert controls.enter_token(TOKEN) and not any(h.disabled for h in controls.controls)
    why = "no NDI to push into: ArduPilot flies its own controller (no NDI_* parameters)"
    offered = {"excitation": {"available": False, "reason": "ArduPilot flies no multisine"},
               "adaptive": {"available": False, "reason": "ArduPilot has no FTR_ADAPT"},
               "fault": {"available": False, "reason": "ArduPilot: no INJECT_FAILURE"},
               "push": {"available": False, "reason": why}}
    session.publish(vehicle=replace(session.snap.vehicle, autopilot="ardupilot",
                                    actions=offered))
    lacking = (controls.excitation, controls.adaptive, controls.fault_motor, controls.fault,
               controls.clear, controls.push_source, controls.review_push)
    # the update sets the controls one by one: wait for them all, not the first
    wait_for(lambda: all(h.disabled for h in lacking) and controls.not_offered.visible,
             5.0, "every action off for ArduPilot, and why")
    assert not controls.cancel.disabled
    assert fmt.esc(why) in controls.not_offered.content
    # PX4 with SYS_FAILURE_EN = 1: its own fault injection comes back, ours stay off
    offered = {**offered, "fault": {"available": True, "reason": ""}}
    session.publish(vehicle=replace(session.snap.vehicle, autopilot="px4", actions=offered,
                                    fault_note="PX4's own failure injection"))
    wait_for(lambda: not controls.fault.disabled and controls.review_push.disabled
             and controls.excitation.disabled, 5.0, "only the fault enabled for PX4")
    controls.request_fault(2)
    assert "PX4's own failure injection" in controls.prompt.content
    controls.cancel_pending()
    controls.lock()
    assert all(h.disabled for h in controls.controls)


def test_toggles_follow_the_vehicle(served):
    session, dashboard, connect, _now = served
    view = connect()
    on = replace(session.snap.vehicle, excitation=True, adaptive=True, injected_faults=(3,))
    session.publish(vehicle=on)
    wait_for(lambda: view.controls.excitation.value and view.controls.adaptive.value, 5.0,
             "the toggles to show the vehicle's state")
    assert view.controls.clear.label == "Clear fault (motor 3)"
    session.publish(vehicle=replace(on, excitation=False, adaptive=None, injected_faults=()))
    # the update sets the controls one by one: wait for both, not the first
    wait_for(lambda: not view.controls.excitation.value
             and view.controls.adaptive.label == "Adaptive NDI ?", 5.0,
             "excitation off, adaptive unknown")
    assert not view.controls.adaptive.value
    assert session.calls == []  # showing the vehicle's state asks it nothing


def test_fault_needs_the_countdown_then_a_second_press(served):
    session, _dashboard, connect, now = served
    panel = connect().controls
    panel.enter_token(TOKEN)
    panel.request_fault(2)
    panel.tick()
    assert panel.prompt.visible and "Cut motor 2 to 70 %" in panel.prompt.content
    assert panel.confirm_button.disabled and "wait 3" in panel.confirm_button.label
    panel.confirm_pending()  # the double-click
    assert session.of("inject_fault") == [] and "not yet" in panel.result.content
    now[0] += 3.2
    panel.tick()
    assert not panel.confirm_button.disabled
    assert panel.confirm_button.label == "CONFIRM CUT MOTOR 2 (10 s)"
    panel.confirm_pending()
    assert session.of("inject_fault") == [("inject_fault", 2, panel.who, True)]
    assert not panel.prompt.visible
    panel.confirm_pending()  # a second press confirms nothing more
    panel.request_fault(3)
    panel.cancel_pending()
    assert "cut motor 3: cancelled" in panel.result.content
    panel.request_fault(4)
    now[0] += 13.5  # no confirmation within the window
    panel.tick()
    assert not panel.prompt.visible and "TIMED OUT" in panel.result.content
    assert "not confirmed within" in panel.result.content
    assert "nothing was sent" in panel.result.content
    panel.confirm_pending()
    assert session.of("inject_fault") == [("inject_fault", 2, panel.who, True)]


def test_push_shows_the_plan_then_the_read_back(served):
    session, _dashboard, connect, now = served
    panel = connect().controls
    panel.enter_token(TOKEN)
    panel.request_push("onboard")
    assert "no trusted onboard estimate" in panel.result.content and not panel.prompt.visible
    panel.request_push("station")
    assert "| NDI_BR | -0.095 | -0.067 ± 0.002 | -29.5 % | yes |" in panel.prompt.content
    now[0] += 3.5
    panel.confirm_pending()
    assert session.of("push_plan") == [("push_plan", "plan1", panel.who, True)]
    assert "| NDI_BR | -0.067 | -0.067 | yes |" in panel.result.content
    panel.set_adaptive_off()
    panel.request_adaptive()
    assert session.of("set_adaptive") == [("set_adaptive", False, panel.who, False)]
    now[0] += 3.5
    panel.confirm_pending()
    assert session.of("set_adaptive")[-1] == ("set_adaptive", True, panel.who, True)


def test_acknowledge_and_export_need_the_token(served, tmp_path):
    import io
    import zipfile

    session, dashboard, connect, _now = served
    view = connect()
    session.publish()
    wait_for(lambda: dashboard.plot_updates > 0 and view.alarms._choices, 5.0, "the alarms")
    view.alarms.acknowledge_selected()
    assert session.of("acknowledge_event") == [] and "locked" in view.controls.result.content
    sent = []
    view.export._send = lambda name, content: sent.append((name, content))
    assert not view.export.download() and not sent
    view.controls.enter_token(TOKEN)
    view.alarms.acknowledge_selected()
    assert session.of("acknowledge_event") == [("acknowledge_event", 1, view.controls.who)]
    assert session.events.events()[0].acknowledged_by == view.controls.who
    assert view.export.download()
    name, content = sent[0]
    # named after its session (issue 20: it was named by the time of the export)
    assert name == f"gcs-session-{Path(session.record_dir).name}.zip"
    with zipfile.ZipFile(io.BytesIO(content)) as archive:
        assert {"report.html", "report.md", "estimates.csv"} <= set(archive.namelist())


def test_a_page_served_elsewhere_cannot_open_the_dashboards_websocket(served):
    """Origin check (gcs.ui.origin) on viser's real server: a websocket from a page at
    another origin is refused with 403, from the dashboard's own page or from a script
    (no Origin) it opens; a rebound Host name is refused for the page too."""
    import urllib.error

    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    _session, dashboard, _connect, _now = served
    ws_url = dashboard.url.replace("http", "ws", 1)
    protocol = [f"viser-v{viser.__version__}"]
    port = dashboard.server.get_port()
    for evil in ("http://evil.example", f"http://evil.example:{port}", "null",
                 "file://", f"http://127.0.0.1.evil.example:{port}"):
        with pytest.raises(InvalidStatus) as refused:
            connect(ws_url, subprotocols=protocol, origin=evil, open_timeout=5)
        assert refused.value.response.status_code == 403, evil
    for good in (f"http://127.0.0.1:{port}", f"http://localhost:{port}", None):
        ws = connect(ws_url, subprotocols=protocol, origin=good, open_timeout=5)
        assert ws.subprotocol == protocol[0]
        ws.close()
    rebound = urllib.request.Request(dashboard.url, headers={"Host": f"evil.example:{port}"})
    with pytest.raises(urllib.error.HTTPError) as refused_page:
        urllib.request.urlopen(rebound, timeout=5)
    assert refused_page.value.code == 403
    with urllib.request.urlopen(dashboard.url, timeout=5) as page:
        assert page.status == 200


def test_a_connection_that_leaves_before_its_request_is_no_error(served, caplog):
    """A browser's spare connection (opened ahead, dropped unused) or a port check made
    websockets log "opening handshake failed" with its traceback on the station's
    console; it is one debug line now, and a request that is not HTTP stays an error."""
    import logging
    import socket

    _session, dashboard, _connect, _now = served
    port = dashboard.server.get_port()
    caplog.set_level(logging.DEBUG)
    with socket.create_connection(("127.0.0.1", port), timeout=5):
        pass  # connected, nothing sent, closed
    wait_for(lambda: any("closed before its request" in r.getMessage()
                         for r in caplog.records), 10.0, "the debug line")
    assert not any(r.getMessage() == "opening handshake failed" for r in caplog.records)
    # any other failed handshake (a request that is not HTTP) is still an error, in full
    from websockets.exceptions import InvalidMessage

    from gcs.ui.origin import _LeftBeforeItsRequest

    def record(cause: BaseException) -> logging.LogRecord:
        exc = InvalidMessage("did not receive a valid HTTP request")
        exc.__cause__ = cause
        return logging.LogRecord("websockets.server", logging.ERROR, __file__, 1,
                                 "opening handshake failed", (), (type(exc), exc, None))

    left = _LeftBeforeItsRequest()
    assert left.filter(record(ValueError("unsupported protocol")))
    assert not left.filter(record(EOFError("connection closed while reading")))
    assert not left.filter(record(ConnectionResetError()))


def test_the_actuator_chip_says_what_is_compensated_and_where_it_came_from():
    """Identified: the lag and delay with their 2σ, green; given: GIVEN, green; a
    default standing because nothing determined the vehicle's own: ASSUMED, blue, its
    tooltip giving how little the data hold."""
    from gcs.estimator.actuator import Actuator
    from gcs.server.state import IdentificationStatus
    from gcs.ui.status import actuator_chip

    identified = Actuator(0.0136, 0.0619, "identified", "identified", 0.0017, 0.0026)
    chip = actuator_chip(IdentificationStatus(compensated=identified.to_dict()))
    assert "62 ±5 · 14 ±3 ms" in chip and "gcs-ok" in chip
    given = Actuator(0.005, 0.03, "configured", "configured")
    assert "GIVEN 30 · 5 ms" in actuator_chip(IdentificationStatus(compensated=given.to_dict()))
    default = Actuator(0.005, 0.03)
    found = Actuator(0.01, 0.04, "identified", "identified", 0.02, 0.05)
    chip = actuator_chip(IdentificationStatus(
        latest={"actuator": found.to_dict(), "actuator_identified": False, "axes": {}},
        compensated=default.to_dict()))
    assert "ASSUMED 30 · 5 ms" in chip and "gcs-info" in chip and "±100 ms" in chip
    assert actuator_chip(IdentificationStatus()) is None
    # and the strip shows it
    snap = replace(make_snapshot(), identification=IdentificationStatus(
        compensated=identified.to_dict()))
    now = time.time()
    assert "ACTUATOR" in status_view(snap, LinkAssessor().assess(snap.link, now), now).html


def test_each_readout_says_what_the_identification_found_on_its_axis():
    from gcs.ui.plots import identified_text

    found = {"status": "ok", "stretches_s": [[6.01, 30.01]], "band_hz": [0.2, 19.95],
             "explained_held_out": 0.977}
    line = identified_text(found)
    assert line == ("identified from the data: excited 6-30 s · band 0.2-19.95 Hz · "
                    "98 % explained held out")
    html = readout_html(MODEL.axes[0], None, None, (None, None), {}, 30.0, found)
    assert "gcs-readout-identified" in html and "98 % explained held out" in html
    assert "no input from outside the loop" in identified_text({"stretches_s": []})
    assert identified_text(None) == ""

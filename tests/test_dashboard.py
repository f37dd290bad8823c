"""The viser dashboard: its pure pieces, its per-client token gate and confirmations
against a real viser server on 127.0.0.1, and one real headless-Chromium run.

The session is a fake (canned snapshots and results, calls recorded) that implements
the interface of ``gcs.server.session.StationSession`` the dashboard uses.
"""

from __future__ import annotations

import math
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from gcs.estimator.model import AxisEstimate, model_for
from gcs.server.actions import PlanRow, PushPlan
from gcs.server.state import ActionResult, ChangeReport, Snapshot
from gcs.telemetry.link import LinkHealth
from gcs.ui.dashboard import (
    Confirmation,
    Dashboard,
    active_events,
    attitude_wxyz,
    estimate_table,
    event_text,
    failed_motors,
    motor_color,
    plot_data,
    plot_range,
    plot_series,
    status_html,
    token_matches,
)

TOKEN = "correct horse battery"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
MODEL = model_for("plus")


# -- the fake session ---------------------------------------------------------------------
def _link(connected: bool = True) -> LinkHealth:
    return LinkHealth(connected=connected, vehicle=(1, 1), heartbeat_age_s=0.2,
                      message_age_s=0.01, messages_received=5000, other_messages=0,
                      bad_packets=0, bad_bytes=0, signature_rejected=0, lost_packets=0,
                      loss_percent=0.0, callback_errors=0, io_errors=0,
                      rates_hz={"HIGHRES_IMU": 100.0})


def _estimates(scale: float = 1.0, status: str = "ok") -> dict[str, AxisEstimate]:
    truth = {"Ar": -0.36, "Br": -0.095 * scale, "Cr": 0.087, "Ap": -0.36, "Bp": -0.075,
             "Cp": 0.079, "Ay": -0.1, "By1": 0.0012, "By2": -0.0011, "By3": 0.0013,
             "By4": -0.0010}
    out = {}
    for axis in MODEL.axes:
        values = [truth[p] for p in axis.parameters]
        out[axis.axis] = AxisEstimate(axis.axis, 30.0, axis.parameters, values,
                                      [abs(v) * 0.02 for v in values], status, 5.0, 0.1)
    return out


def make_snapshot(t: float = 30.0, events: tuple = ()) -> Snapshot:
    return Snapshot(wall_time_s=time.time(), vehicle_time_s=t, link=_link(),
                    attitude_rad=(0.1, -0.05, 1.2), rates_rad_s=(0.0, 0.0, 0.0),
                    motors_us=(1400.0, 1500.0, 1600.0, 1450.0), station=_estimates(),
                    onboard=_estimates(0.71, "warming_up"), events=events,
                    params={"FAIL_MOT_SCALE": 0.7, "EXC_ENABLE": 0.0}, samples=3000)


def make_history(n: int, t0: float = 0.0, rate_hz: float = 10.0) -> dict[str, list]:
    t = [t0 + i / rate_hz for i in range(n)]
    out: dict[str, list] = {"t": t}
    for src in ("station", "onboard"):
        for p in MODEL.parameter_names:
            out[f"{src}.{p}"] = [-0.095 + 1e-4 * i if src == "station" or i > n // 2 else None
                                 for i in range(n)]
            out[f"{src}.{p}.sd"] = [0.002 if i % 7 else None for i in range(n)]
    return out


class FakeSession:
    """The part of ``StationSession`` the dashboard uses: canned data, recorded calls."""

    model = MODEL

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.subscribers: list = []
        self.snap = make_snapshot(events=(ChangeReport("onboard", "roll", 25.0, 2, -0.29,
                                                       "CHANGE roll"),))
        self._lock = threading.Lock()

    def subscribe(self, callback):
        self.subscribers.append(callback)
        return lambda: self.subscribers.remove(callback)

    def publish(self, snap: Snapshot) -> None:
        self.snap = snap
        for cb in list(self.subscribers):
            cb(snap)

    def snapshot(self) -> Snapshot:
        return self.snap

    def history(self, seconds: float = 60.0) -> dict[str, list]:
        return make_history(int(seconds * 10), t0=max(0.0, 30.0 - seconds))

    def operator_log(self) -> list:
        return []

    def _record(self, *call) -> None:
        with self._lock:
            self.calls.append(call)

    def set_excitation(self, on, who):
        self._record("set_excitation", on, who)
        return ActionResult(True, "excitation", f"EXC_ENABLE = {int(on)} (confirmed)")

    def inject_fault(self, motor, who, confirm=False):
        self._record("inject_fault", motor, who, confirm)
        return ActionResult(confirm, "fault", "accepted" if confirm else "confirmation required")

    def clear_fault(self, who):
        self._record("clear_fault", who)
        return ActionResult(True, "clear fault", "accepted")

    def plan_push(self, source="station"):
        self._record("plan_push", source)
        if source == "onboard":
            raise ValueError("no trusted onboard estimate to push yet")
        return PushPlan("plan1", source, 0.0, (
            PlanRow("NDI_BR", "Br", "roll", -0.095, -0.067, 0.001, -0.2947, (), True),
            PlanRow("NDI_CR", "Cr", "roll", 0.087, 0.087, 0.03, 0.0, ("poorly determined",),
                    False)))

    def push_plan(self, plan_id, who, confirm=False, include=()):
        self._record("push_plan", plan_id, who, confirm)
        return ActionResult(True, "push", "2 parameters pushed and read back",
                            {"after": {"NDI_BR": -0.067, "NDI_CR": 0.087}, "before": {}})

    def set_adaptive(self, on, who, confirm=False):
        self._record("set_adaptive", on, who, confirm)
        return ActionResult(True, "adaptive", f"FTR_ADAPT = {int(on)} (confirmed)")

    def of(self, name: str) -> list[tuple]:
        with self._lock:
            return [c for c in self.calls if c[0] == name]


# -- pure pieces ----------------------------------------------------------------------------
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


def test_token_check():
    assert token_matches(TOKEN, TOKEN)
    assert not token_matches(TOKEN[:-1], TOKEN)
    assert not token_matches("", TOKEN)
    assert not token_matches("", "")  # an empty token never unlocks
    with pytest.raises(ValueError, match="non-empty operator token"):
        Dashboard(FakeSession(), "")


def test_confirmation_is_one_shot_and_lapses():
    c = Confirmation(timeout_s=10.0)
    assert c.confirm(0.0) is None
    c.arm(("fault", 2), now=0.0)
    assert c.pending(9.9) == ("fault", 2)
    assert c.confirm(9.9) == ("fault", 2)
    assert c.confirm(9.9) is None  # once only
    c.arm(("fault", 3), now=20.0)
    assert c.confirm(30.1) is None  # lapsed
    c.arm(("fault", 4), now=40.0)
    c.cancel()
    assert c.confirm(40.1) is None


def test_event_words_and_failed_motors():
    cut = ChangeReport("onboard", "roll", 25.0, 2, -0.29, "CHANGE ...")
    vague = ChangeReport("station", "yaw", 26.0, None, None, "...")
    assert event_text(cut) == "roll: motor 2 effectiveness -29 % (onboard)"
    assert event_text(vague) == "yaw: model changed at t = 26.0 s, no single motor (station)"
    assert failed_motors([cut, vague]) == {2}
    recovered = ChangeReport("onboard", "roll", 40.0, 2, +0.41, "CHANGE ...")
    assert active_events([cut, recovered]) == [recovered]
    assert failed_motors([cut, recovered]) == set()
    assert motor_color(1500.0, failed=True) == (230, 30, 30)
    assert motor_color(1000.0) != motor_color(2000.0)
    text = status_html(make_snapshot(events=(cut,)))
    assert "link up, 100 Hz IMU" in text and "motor 2 effectiveness -29 %" in text
    assert "30.0 s" in text and "3000 samples" in text


def test_plot_data_is_bounded_and_carries_the_bands():
    params = ("Br", "Cr")
    history = make_history(5000)  # far more than a plot window
    data = plot_data(history, params, max_points=300)
    series, bands = plot_series(params)
    assert len(data) == len(series) == 1 + 2 * len(params) * 3
    assert all(len(a) == 300 and a.dtype == np.float64 for a in data)
    assert data[0][-1] == history["t"][-1]  # the newest sample is kept
    assert len(bands) == 2 * len(params)
    for band in bands:
        hi, lo = band["series"]
        value = data[hi - 2]
        both = np.isfinite(data[hi]) & np.isfinite(data[lo])
        assert both.any()
        assert np.all(data[hi][both] > value[both]) and np.all(data[lo][both] < value[both])
        assert np.allclose(data[hi][both] - data[lo][both], 4 * 0.002)
    # Missing values are gaps (NaN), never zeros.
    assert np.isnan(data[1 + 2 * 3][0])  # onboard Br before it was trusted
    lo, hi = plot_range(data)
    finite = np.concatenate(data[1:])
    finite = finite[np.isfinite(finite)]
    assert lo < finite.min() and finite.max() < hi and math.isfinite(lo + hi)
    assert plot_range(data, (lo - 0.01, hi + 0.01)) == (lo - 0.01, hi + 0.01)  # kept
    assert plot_range(data, (-10.0, 10.0)) == (lo, hi)  # too loose: tightened
    assert plot_range(tuple(np.full(3, np.nan) for _ in range(4))) == (-1.0, 1.0)
    table = estimate_table(MODEL.axis("roll"), _estimates()["roll"], None)
    assert "| Br | -0.095 ± 0.0038 | — |" in table and "| verdict | ok | — |" in table


# -- a real viser server, clients on raw websockets -------------------------------------------
class _Client:
    """A minimal viser websocket client: connects, reports a camera as the browser does
    (viser counts a client as connected from its first camera message, and only then
    builds its per-client GUI), and drains what the server sends."""

    def __init__(self, url: str) -> None:
        import msgspec
        import viser
        from websockets.sync.client import connect

        self.ws = connect(url.replace("http", "ws", 1),
                          subprotocols=[f"viser-v{viser.__version__}"], open_timeout=5)
        self.ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0),
            "position": (0.0, 0.0, 1.0), "fov": 1.0, "near": 0.01, "far": 100.0,
            "image_height": 480, "image_width": 640, "look_at": (0.0, 0.0, 0.0),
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


@pytest.fixture
def served():
    session = FakeSession()
    now = [0.0]
    dashboard = Dashboard(session, TOKEN, port=0, clock=lambda: now[0]).start()
    clients: list[_Client] = []

    def connect():
        before = set(dashboard._panels)
        client = _Client(dashboard.url)
        clients.append(client)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            new = set(dashboard._panels) - before
            if new:
                return dashboard.panel(new.pop())
            time.sleep(0.02)
        raise AssertionError("the server built no panel for a new client within 5 s")

    yield session, dashboard, connect, now
    for c in clients:
        c.close()
    dashboard.stop()


def test_server_binds_loopback_and_serves_the_page(served):
    session, dashboard, _connect, _now = served
    assert dashboard.server.get_host() == "127.0.0.1"
    assert dashboard.url.startswith("http://127.0.0.1:")
    with urllib.request.urlopen(dashboard.url, timeout=5) as response:
        assert response.status == 200 and b"<html" in response.read().lower()
    assert session.subscribers  # subscribed to the session
    deadline = time.monotonic() + 3.0
    while dashboard.updates == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert dashboard.updates > 0 and dashboard.update_errors == 0
    assert "motor 2 effectiveness -29 % (onboard)" in dashboard.status.content
    assert dashboard._rotor_rgb[1] == (230, 30, 30)  # motor 2 red
    assert all(len(a) <= dashboard.max_plot_points for a in dashboard.plots["yaw"].data)


def test_token_unlocks_only_that_client(served):
    session, _dashboard, connect, _now = served
    a, b = connect(), connect()
    assert a.who != b.who and a.who.startswith("dashboard:")
    assert all(h.disabled for h in a.controls + b.controls)
    assert not a.enter_token("wrong")
    assert all(h.disabled for h in a.controls) and not a.unlocked
    a.set_excitation(True)  # a click on a locked control (viser does not refuse it)
    assert session.of("set_excitation") == []
    assert a.enter_token(TOKEN) and a.unlocked
    assert not any(h.disabled for h in a.controls)
    assert all(h.disabled for h in b.controls) and not b.unlocked
    b.set_excitation(True)
    b.request_fault(1)
    b.confirm_pending()
    assert session.calls == []
    a.set_excitation(True)
    assert session.of("set_excitation") == [("set_excitation", True, a.who)]
    assert "EXC_ENABLE = 1" in a.result.content and "EXC_ENABLE" not in b.result.content
    a.lock()
    assert all(h.disabled for h in a.controls)


def test_fault_needs_the_confirm_step(served):
    session, _dashboard, connect, now = served
    panel = connect()
    panel.enter_token(TOKEN)
    panel.request_fault(2)
    assert session.of("inject_fault") == []
    assert panel.prompt.visible and "confirm: cut motor 2 to 70 %?" in panel.prompt.content
    panel.confirm_pending()
    assert session.of("inject_fault") == [("inject_fault", 2, panel.who, True)]
    assert not panel.prompt.visible
    panel.confirm_pending()  # a second click confirms nothing more
    panel.request_fault(3)
    panel.cancel_pending()
    panel.confirm_pending()
    panel.request_fault(4)
    now[0] += 10.5  # no confirmation within the timeout
    panel.tick()
    assert not panel.prompt.visible and "cancelled" in panel.result.content
    panel.confirm_pending()
    assert session.of("inject_fault") == [("inject_fault", 2, panel.who, True)]


def test_push_shows_the_diff_then_the_verified_result(served):
    session, _dashboard, connect, _now = served
    panel = connect()
    panel.enter_token(TOKEN)
    panel.request_push("onboard")
    assert "no trusted onboard estimate" in panel.result.content and not panel.prompt.visible
    panel.request_push("station")
    assert "| NDI_BR | -0.095 | -0.067 ± 0.002 | -29.5 % | yes |" in panel.prompt.content
    assert "| NDI_CR | 0.087 | 0.087 ± 0.06 | +0.0 % | no: poorly determined |" in (
        panel.prompt.content)
    assert session.of("push_plan") == []
    panel.confirm_pending()
    assert session.of("push_plan") == [("push_plan", "plan1", panel.who, True)]
    assert "read back" in panel.result.content and "| NDI_BR | -0.067 |" in panel.result.content
    panel.set_adaptive_off()
    panel.request_adaptive()
    assert session.of("set_adaptive") == [("set_adaptive", False, panel.who, False)]
    panel.confirm_pending()
    assert session.of("set_adaptive")[-1] == ("set_adaptive", True, panel.who, True)


# -- one real browser -----------------------------------------------------------------------
def token_field(page):
    # viser's label points at the element's uuid, not at the input's id: take the input
    # in the row of the label.
    return page.locator("xpath=//label[normalize-space()='Operator token']"
                        "/ancestor::div[.//input][1]//input")


def test_browser_page_status_and_token_gated_controls():
    """Two tabs load the page; one enters the token: only its controls unlock, and its
    click reaches the session. (The second tab closes once it has shown it stays
    locked: two tabs of software WebGL on a small CI machine are slow.)"""
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium "
                    "(apt-get install -y chromium; .ci/run does this on CI)")
    from playwright.sync_api import expect, sync_playwright

    session = FakeSession()
    dashboard = Dashboard(session, TOKEN, port=0).start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                        args=CHROMIUM_ARGS, timeout=20_000)
            try:
                expect.set_options(timeout=15_000)
                pages = []
                for _ in range(2):  # separate contexts: two operators' browsers
                    context = browser.new_context(viewport={"width": 1000, "height": 720})
                    context.set_default_timeout(15_000)
                    pages.append(context.new_page())
                mine, other = pages
                for page in pages:
                    page.goto(dashboard.url, timeout=15_000)
                for page in pages:
                    expect(page.get_by_text("link up, 100 Hz IMU").first).to_be_visible()
                    expect(page.get_by_text("motor 2 effectiveness -29 % (onboard)")
                           .first).to_be_visible()
                    expect(page.get_by_role("button", name="Excitation on")).to_be_disabled()
                token_field(mine).fill("not it")
                mine.wait_for_timeout(300)
                expect(mine.get_by_role("button", name="Excitation on")).to_be_disabled()
                token_field(mine).fill(TOKEN)
                expect(mine.get_by_role("button", name="Excitation on")).to_be_enabled()
                other.wait_for_timeout(300)
                expect(other.get_by_role("button", name="Excitation on")).to_be_disabled()
                assert sorted(p.unlocked for p in dashboard._panels.values()) == [False, True]
                other.context.close()
                mine.get_by_role("button", name="Excitation on").click()
                expect(mine.get_by_text("EXC_ENABLE = 1").first).to_be_visible()
            finally:
                browser.close()
    finally:
        dashboard.stop()
    calls = session.of("set_excitation")
    assert len(calls) == 1 and calls[0][1] is True and calls[0][2].startswith("dashboard:")

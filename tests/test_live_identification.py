"""A vehicle that is not ours, live: ``gcs sim`` flying a vehicle with 60 ms motors, a
12 ms delay and a 200 Hz loop, excited by a pilot's sweeps through its rate loop (no
multisine of ours), into ``gcs serve`` (real processes, loopback UDP, REST over HTTP).

What must show: the station identifies the actuator from the data (within 10 ms of the
truth, said to be identified, compensated by its estimator) and the roll and pitch
estimates become usable, within 30 s of each axis's sweep starting (the sweeps' start is
where the identification itself found the axis's first excited stretch, in vehicle
time), never before the actuator is known ("actuator unknown" until then: an assumed
one biases the fit beyond its bounds), the terms then within their 2σ of the vehicle's
truth; the identification's fit over the sweeps within a few per cent. Figures are
printed (``-s`` shows them).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request

import pytest
from flying import free_udp_port

pytestmark = pytest.mark.browser  # one worker drives Chromium (tests/conftest.py)

LAG_S, DELAY_S, RATE_HZ = 0.06, 0.012, 200.0
SPEED = 2.0
"""Simulated time flown per wall second: the test takes half as long; the 30 s are the
vehicle's."""
WITHIN_S = 30.0
WALL_LIMIT_S = 110.0


def _free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _state(rest: str) -> dict | None:
    try:
        with urllib.request.urlopen(rest + "/api/state", timeout=5) as answer:
            return json.loads(answer.read())
    except (OSError, ValueError):
        return None


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """Poll the station's REST state while the vehicle flies its sweeps; the states."""
    folder = tmp_path_factory.mktemp("live-unknown")
    port, rest_port, dashboard_port = free_udp_port(), _free_tcp_port(), _free_tcp_port()
    rest = f"http://127.0.0.1:{rest_port}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    serve = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "serve", "--dashboard-port", str(dashboard_port),
         "--rest-port", str(rest_port), "--connect", f"udpin:127.0.0.1:{port}", "--record-dir",
         str(folder / "sessions"), "--operator-token", "live-identification-token-01"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    sim = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "sim", "--connect", f"udpout:127.0.0.1:{port}",
         "--excitation", "sweep", "--sweep-axes", "roll,pitch", "--motor-lag-ms",
         str(1e3 * LAG_S), "--input-delay-ms", str(1e3 * DELAY_S), "--imu-rate-hz",
         str(RATE_HZ), "--once", "--speed", str(SPEED), "--duration", "100", "--truth-json",
         str(folder / "truth.json")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    states, shown = [], {}
    done = _Done()
    try:
        start = time.monotonic()
        while time.monotonic() - start < WALL_LIMIT_S:
            state = _state(rest)
            if state is not None and state.get("vehicle_time_s") is not None:
                states.append(state)
                if done(state):
                    break
            time.sleep(0.5)
        if done.usable:  # the vehicle hovers on: what the dashboard shows of it now
            shown = _dashboard_texts(f"http://127.0.0.1:{dashboard_port}")
    finally:
        for process in (sim, serve):
            process.send_signal(signal.SIGTERM)
        for process in (sim, serve):
            try:
                process.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
    truth = json.loads((folder / "truth.json").read_text())
    (session,) = (folder / "sessions").iterdir()
    return states, truth, shown, session


def _dashboard_texts(url: str) -> dict[str, str]:
    """The status strip's ACTUATOR chip and each axis readout's identification line, as
    headless Chromium shows them (the dashboard tests' launch)."""
    from playwright.sync_api import sync_playwright
    from test_dashboard_browser import CHROMIUM, CHROMIUM_ARGS

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=CHROMIUM_ARGS, timeout=30_000)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(url, timeout=30_000)
            page.wait_for_selector(".gcs-strip", timeout=30_000)
            page.wait_for_selector(".gcs-readout-identified", timeout=30_000)
            chip = page.locator(".gcs-chip", has_text="ACTUATOR").first.inner_text()
            lines = page.locator(".gcs-readout-identified").all_inner_texts()
            return {"actuator": chip, "identified": "\n".join(lines)}
        finally:
            browser.close()


def _first_stretch(state: dict, axis: str) -> float | None:
    latest = (state.get("identification") or {}).get("latest") or {}
    stretches = ((latest.get("axes") or {}).get(axis) or {}).get("stretches_s") or []
    return stretches[0][0] if stretches else None


def _station(state: dict, axis: str) -> dict | None:
    return ((state.get("estimates") or {}).get("station") or {}).get(axis)


def _usable(state: dict, axis: str) -> bool:
    estimate = _station(state, axis)
    return bool(estimate and (estimate.get("verdict") or {}).get("usable"))


class _Done:
    """Both axes have been usable, and the identification saw the pitch sweep (the last)
    end: its fit then holds every sweep."""

    def __init__(self) -> None:
        self.usable: set[str] = set()

    def __call__(self, state: dict) -> bool:
        self.usable |= {a for a in ("roll", "pitch") if _usable(state, a)}
        latest = (state.get("identification") or {}).get("latest") or {}
        stretches = ((latest.get("axes") or {}).get("pitch") or {}).get("stretches_s") or []
        # ended 4 s before the samples the identification saw ended
        ended = bool(stretches) and stretches[-1][1] < latest["t"] - 4.0
        return self.usable == {"roll", "pitch"} and bool(latest.get("actuator_identified")) \
            and ended


def test_the_actuator_is_identified_and_roll_and_pitch_usable_within_30_s(flown):
    states, truth, _, _ = flown
    assert states, "no state from the station"
    sweep = {a: next((s for s in (_first_stretch(x, a) for x in states) if s is not None),
                     None) for a in ("roll", "pitch")}
    assert sweep["roll"] is not None and sweep["pitch"] is not None, "no sweep found"
    identified = next((x for x in states if ((x.get("identification") or {}).get(
        "latest") or {}).get("actuator_identified")), None)
    assert identified is not None, "the actuator was never identified"
    compensated = identified["identification"]["compensated"]
    actuator = identified["identification"]["latest"]["actuator"]
    lag_truth, delay_truth = truth["motor_lag_s"], truth["effective_delay_s"]
    took_actuator = identified["vehicle_time_s"] - sweep["roll"]
    print(f"\nactuator identified {took_actuator:.1f} s into the sweeps: lag "
          f"{1e3 * actuator['lag_s']:.1f} ±{2e3 * actuator['lag_sd_s']:.1f} ms (truth "
          f"{1e3 * lag_truth:.1f}), delay {1e3 * actuator['delay_s']:.1f} "
          f"±{2e3 * actuator['delay_sd_s']:.1f} ms (truth {1e3 * delay_truth:.1f})")
    # The first determination: each within 2σ of what the identification says of itself
    # and within 10 ms of the truth. (While a lag's standard error up to 8 ms counted as
    # determined, the first answer could come from too little of the sweep: one run read
    # 72.7 ±9.4 / 6.0 ±6.5 ms for 60 / 14.5, lag and delay traded along their ridge.)
    for name, truth_s in (("lag", lag_truth), ("delay", delay_truth)):
        error_s = abs(actuator[f"{name}_s"] - truth_s)
        assert error_s < 2 * actuator[f"{name}_sd_s"] and error_s < 0.010, (name, actuator)
    assert took_actuator <= WITHIN_S
    # the estimator compensates it once known
    later = [x for x in states if x["vehicle_time_s"] >= identified["vehicle_time_s"] + 1.0]
    assert any((x["identification"]["compensated"] or {}).get("lag_from") == "identified"
               for x in later[:40]), compensated
    parameters = truth["parameters"]
    # before the actuator was known, no axis was usable: it said so
    before = [x for x in states if x["vehicle_time_s"] < identified["vehicle_time_s"] - 1.0]
    assert not any(_usable(x, a) for x in before for a in ("roll", "pitch"))
    assert any((_station(x, "roll") or {}).get("verdict", {}).get("word") == "actuator unknown"
               for x in before)
    for axis in ("roll", "pitch"):
        first = next((x for x in states if _usable(x, axis)
                      and x["vehicle_time_s"] >= sweep[axis]), None)
        assert first is not None, f"{axis} never usable"
        took = first["vehicle_time_s"] - sweep[axis]
        estimate = _station(first, axis)
        terms = {name: p for name, p in estimate["parameters"].items()
                 if not name.startswith("A")}
        errors = {name: p["value"] / parameters[name] - 1 for name, p in terms.items()}
        bounds = {n: 2 * terms[n]["sigma"] / abs(parameters[n]) for n in terms}
        print(f"{axis} usable {took:.1f} s after its sweep started: "
              + ", ".join(f"{n} {100 * e:+.1f} % (2σ {100 * bounds[n]:.1f} %)"
                          for n, e in errors.items()))
        assert took <= WITHIN_S
        # usable means its bounds hold (bounds a few seconds into a sweep are wide, and
        # say so): every term within 3σ of the truth, so that one draw in twenty outside
        # its 2σ, as 2σ bounds allow, does not fail the test
        for name, p in terms.items():
            assert abs(p["value"] - parameters[name]) <= 3 * p["sigma"], (name, p)
        assert all(abs(e) < 0.15 for e in errors.values()), errors
    # the identification's own fit over the sweeps, at the end: within its bounds and
    # a few per cent (no heave was flown: the collective part is the symmetric frame's,
    # within 5 %, and the vehicle's asymmetry, 4 %, is in that)
    final = states[-1]["identification"]["latest"]["axes"]
    for axis in ("roll", "pitch"):
        fitted = {n: v for n, v in final[axis]["parameters"].items() if not n.startswith("A")}
        errors = {n: v / parameters[n] - 1 for n, (v, _) in fitted.items()}
        print(f"{axis} identified over its sweeps: " + ", ".join(
            f"{n} {100 * errors[n]:+.1f} % (2σ {200 * sd / abs(parameters[n]):.1f} %)"
            for n, (_, sd) in fitted.items()))
        for name, (value, sd) in fitted.items():
            assert abs(value - parameters[name]) <= 3 * sd, (name, value, sd)
        assert all(abs(e) < 0.08 for e in errors.values()), errors


def test_the_dashboard_and_the_report_show_the_identified_actuator(flown):
    """What the operator reads: the strip's ACTUATOR chip with the identified lag and
    delay (±2σ), each axis's identification line (stretches, band, share explained);
    and the session's report its identification section."""
    states, truth, shown, session = flown
    assert shown, "the dashboard was not read (the axes never became usable)"
    print(f"\ndashboard: {shown['actuator']!r}; {shown['identified']!r}")
    chip = shown["actuator"].replace("\n", " ")
    assert "ACTUATOR" in chip and "±" in chip and "ms" in chip, chip
    lag_shown = float(chip.split("ACTUATOR")[1].split("±")[0])
    assert abs(lag_shown - 1e3 * truth["motor_lag_s"]) < 10.0, chip
    assert "identified from the data: excited" in shown["identified"]
    assert "explained held out" in shown["identified"] and "band" in shown["identified"]
    from gcs.estimator.model import plus_model
    from gcs.server.report import read_session, report_html

    page = report_html(read_session(session), plus_model())
    assert "Vehicle identification" in page and "(identified)" in page

"""The dashboard as the operator sees it, in a real browser with software WebGL
(``make bench``; docs/architecture.md §7: telemetry to dashboard p95 under 100 ms on the
server; in the browser the goals are at least 5 updates a second and p95 at most
150 ms).

Prints figures, asserts nothing. The simulated vehicle flies in real time (excitation
on) behind its MAVLink endpoint on loopback UDP; the station (link, session, viser
dashboard) runs in this process; headless Chromium (Debian's, launched as
docs/testing.md says, WebGL on SwiftShader) shows the dashboard at 1280 x 720 for the
whole flight. In the page, a MutationObserver notes every change of the status
strip (its ``data-t`` is the vehicle time of the snapshot shown) and the next
animation frame's time, when the browser paints it. Measured:

- updates per second seen in the browser, overall and per 10 s of the flight (the
  slowest 10 s is what an operator would notice);
- vehicle tick to browser-visible update: from the vehicle handing the tick to its
  endpoint to the frame that shows that tick's snapshot (one wall clock: both ends
  run on this machine);
- the same on the server (to the dashboard's push), as before.

    python bench/dashboard.py [--minutes 5] [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time

import numpy as np
from stamped import StampedEndpoint, free_port

from gcs.server.session import StationSession
from gcs.sim.endpoint import run
from gcs.sim.vehicle import SimulatedVehicle
from gcs.telemetry.link import Link
from gcs.ui.dashboard import Dashboard

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
OBSERVER = """
(() => {
  const seen = [];
  let last = null;
  const note = () => {
    const el = document.querySelector('.gcs-strip');
    if (!el) return;
    const seq = el.getAttribute('data-seq'), t = el.getAttribute('data-t');
    if (seq === last) return;
    last = seq;
    requestAnimationFrame((ts) => seen.push([performance.timeOrigin + ts, t ? +t : null]));
  };
  new MutationObserver(note).observe(document, {subtree: true, childList: true,
                                                attributes: true, characterData: true});
  const long = [];
  try {
    new PerformanceObserver((list) => { for (const e of list.getEntries())
      long.push([performance.timeOrigin + e.startTime, e.duration]); })
      .observe({type: 'longtask', buffered: true});
  } catch (e) {}
  window.__gcsBench = {drain: () => seen.splice(0, seen.length),
                       long: () => long.splice(0, long.length)};
})();
"""


class _WallStampedEndpoint(StampedEndpoint):
    """Also the wall-clock time (``time.time()``) each tick was sent, by vehicle ms."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.sent_wall: dict[int, float] = {}

    def on_tick(self, record) -> None:
        self.sent_wall[round(record.imu.t_s * 1e3)] = time.time()
        super().on_tick(record)


class _TimedDashboard(Dashboard):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.shown: list[tuple[int, float]] = []

    def refresh(self, snap, scene: bool = True, **kwargs) -> None:
        super().refresh(snap, scene, **kwargs)
        if snap.vehicle_time_s is not None:
            self.shown.append((round(snap.vehicle_time_s * 1e3), time.time()))


def _percentiles(ms: np.ndarray) -> str:
    if ms.size == 0:
        return "no data"
    return (f"p50 {np.median(ms):.0f}  p95 {np.percentile(ms, 95):.0f}  max {ms.max():.0f} "
            f"({ms.size} updates)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=5.0, help="minutes to fly and watch")
    parser.add_argument("--quick", action="store_true",
                        help="3 s to settle, 5 s watched (the smoke test)")
    parser.add_argument("--plot-rate", type=float, default=None,
                        help="plots per second (default: the dashboard's)")
    parser.add_argument("--status-rate", type=float, default=None,
                        help="status strip updates per second at most (default: the dashboard's)")
    parser.add_argument("--scene-rate", type=float, default=None,
                        help="3D view updates per second at most (default: the dashboard's)")
    args = parser.parse_args(argv)
    seconds = 5.0 if args.quick else 60.0 * args.minutes
    settle_s = 3.0 if args.quick else 10.0
    if not os.path.exists(CHROMIUM):
        print(f"{CHROMIUM} is missing (apt-get install -y chromium; make test does it)")
        return 1
    from playwright.sync_api import sync_playwright

    load_before = os.getloadavg()[0]
    port = free_port()
    vehicle = SimulatedVehicle(seed=0, param_overrides={"EXC_ENABLE": 1})
    vehicle.firmware.start_estimation()
    endpoint = _WallStampedEndpoint(vehicle, f"udpout:127.0.0.1:{port}")
    link = Link(f"udpin:127.0.0.1:{port}").start()
    session = StationSession(link).start()
    rates = {k: v for k, v in (("plot_rate_hz", args.plot_rate),
                               ("status_rate_hz", args.status_rate),
                               ("scene_rate_hz", args.scene_rate)) if v is not None}
    dashboard = _TimedDashboard(session, "bench-operator-token-0123", port=0, **rates).start()
    done = threading.Event()
    flying = threading.Thread(target=run, args=(vehicle, endpoint, seconds + 60.0, done.is_set),
                              daemon=True)
    flying.start()
    seen: list[tuple[float, float | None]] = []
    long_tasks: list[tuple[float, float]] = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                        args=CHROMIUM_ARGS, timeout=60_000)
            page = browser.new_page(viewport={"width": 1280, "height": 720})
            page.add_init_script(OBSERVER)
            renderer = None
            page.goto(dashboard.url, timeout=60_000)
            page.wait_for_selector(".gcs-strip", timeout=60_000)
            page.wait_for_timeout(1e3 * settle_s)  # the page and the first plots settle
            page.evaluate("window.__gcsBench.drain()")
            page.evaluate("window.__gcsBench.long()")
            started = time.time()
            while time.time() - started < seconds:
                page.wait_for_timeout(min(10_000, max(100, 1e3 * (seconds - (time.time()
                                                                          - started)))))
                seen += page.evaluate("window.__gcsBench.drain()")
                long_tasks += page.evaluate("window.__gcsBench.long()")
            renderer = page.evaluate("""() => { const c = document.createElement('canvas')
                .getContext('webgl'); const i = c && c.getExtension('WEBGL_debug_renderer_info');
                return i ? c.getParameter(i.UNMASKED_RENDERER_WEBGL) : 'unknown'; }""")
            browser.close()
    finally:
        done.set()
        flying.join(timeout=10)
        dashboard.stop()
        session.stop()
        link.stop()
        endpoint.close()

    seen = [(w / 1e3, t) for w, t in seen if w / 1e3 >= started]  # ms -> s; what was
    # painted before the measurement began (the page loading) is left out
    walls = np.array([w for w, _ in seen])
    span = walls[-1] - walls[0] if walls.size > 1 else 0.0
    rate = (walls.size - 1) / span if span > 0 else 0.0
    buckets = np.floor((walls - walls[0]) / 10.0).astype(int) if walls.size else np.array([])
    per10 = np.bincount(buckets)[:-1] / 10.0 if walls.size else np.array([])
    latency = 1e3 * np.array([w - endpoint.sent_wall[round(t * 1e3)] for w, t in seen
                              if t is not None and round(t * 1e3) in endpoint.sent_wall])
    server = 1e3 * np.array([w - endpoint.sent_wall[ms] for ms, w in dashboard.shown
                             if ms in endpoint.sent_wall])
    print(f"== dashboard in the browser: {seconds / 60:.1f} min at 1280 x 720, WebGL "
          f"renderer {renderer!r}, {os.cpu_count()} cores, load average "
          f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after ==")
    print(f"  browser-visible updates: {rate:.1f}/s over {span:.0f} s; per 10 s: slowest "
          f"{per10.min() if per10.size else 0:.1f}/s, median "
          f"{np.median(per10) if per10.size else 0:.1f}/s (goal >= 5/s)")
    print(f"  vehicle tick -> browser-visible update, ms: {_percentiles(latency)} "
          "(goal p95 <= 150)")
    print(f"  vehicle tick -> dashboard push (server side), ms: {_percentiles(server)}")
    if os.environ.get("GCS_BENCH_DEBUG"):
        for w, t in seen:
            if t is not None and round(t * 1e3) in endpoint.sent_wall:
                lat = w - endpoint.sent_wall[round(t * 1e3)]
                if lat > 0.4:
                    print(f"    slow: at {w - started:.1f} s, t {t:.2f}, {1e3 * lat:.0f} ms")
    if long_tasks:
        durations = np.array([d for _, d in long_tasks])
        worst = max(long_tasks, key=lambda x: x[1])
        print(f"  browser main thread: {durations.size} long tasks (> 50 ms), "
              f"{durations.sum() / 1e3 / max(span, 1e-9):.0%} of the time; longest "
              f"{worst[1]:.0f} ms at {worst[0] / 1e3 - started:.0f} s")
    print(f"  session snapshots at {session.publish_rate_hz:g}/s; dashboard pushes "
          f"{dashboard.updates}, with plots {dashboard.plot_updates} (plots at "
          f"{dashboard.plot_rate_hz:g}/s, 3D view at most {dashboard.scene_rate_hz:g}/s); "
          f"dashboard errors {dashboard.update_errors}")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What serving the network costs: the TLS front against the loopback servers behind it.

Prints figures, asserts nothing. One station flies the simulated vehicle (1x real time,
on a thread of this process) and serves "the network" on 127.0.0.2 (``tls = always``:
TLS and a token on every request); the same REST API and dashboard also listen on
127.0.0.1 behind the fronts, so each figure compares the two paths to one server:

- REST, a new connection each time: (TLS handshake +) ``GET /api/state``, p50 / p95;
- REST, one keep-alive connection: ``GET /api/state`` p50 / p95;
- the dashboard in headless Chromium (software WebGL): from ``goto`` to a live status
  strip, https through the front (the token link, its cookie, the websocket through the
  front) against http to viser itself.

    python bench/tls.py [--requests 200] [--loads 2] [--no-browser]
"""

from __future__ import annotations

import argparse
import http.client
import os
import socket
import ssl
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

HOST = "127.0.0.2"
TOKEN = "bench-operator-token-0123456789"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]


def _port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _ms(values: list[float]) -> str:
    a = np.array(values) * 1e3
    return f"p50 {np.percentile(a, 50):6.1f} ms  p95 {np.percentile(a, 95):6.1f} ms"


def _get(conn: http.client.HTTPConnection, token: str | None) -> None:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    conn.request("GET", "/api/state", headers=headers)
    response = conn.getresponse()
    response.read()
    if response.status != 200:
        raise RuntimeError(f"GET /api/state: {response.status}")


def rest(station, requests: int, viewer: str) -> None:
    context = ssl.create_default_context(cafile=str(station.tls_identity.cert_path))
    inner = station._rest[0].servers[0].sockets[0].getsockname()[1]
    paths = {
        "https via the front": (lambda: http.client.HTTPSConnection(
            HOST, station.settings.rest_port, context=context, timeout=10), viewer),
        "http on loopback   ": (lambda: http.client.HTTPConnection(
            "127.0.0.1", inner, timeout=10), None),
    }
    print("== REST: a new connection per request (handshake + GET /api/state) ==")
    for name, (connect, token) in paths.items():
        times = []
        for _ in range(max(10, requests // 5)):
            start = time.perf_counter()
            conn = connect()
            _get(conn, token)
            times.append(time.perf_counter() - start)
            conn.close()
        print(f"  {name}  {_ms(times)}  ({len(times)} connections)")
    print("== REST: one keep-alive connection (GET /api/state) ==")
    for name, (connect, token) in paths.items():
        conn = connect()
        _get(conn, token)
        times = []
        for _ in range(requests):
            start = time.perf_counter()
            _get(conn, token)
            times.append(time.perf_counter() - start)
            time.sleep(0.01)
        conn.close()
        print(f"  {name}  {_ms(times)}  ({len(times)} requests)")


def browser(station, loads: int, viewer: str) -> None:
    from playwright.sync_api import sync_playwright

    pin = f"--ignore-certificate-errors-spki-list={station.tls_identity.spki_sha256}"
    urls = {"https via the front": f"{station.urls()['dashboard']}?token={viewer}",
            "http to viser      ": f"http://127.0.0.1:{station.dashboard.server.get_port()}/"}
    print("== dashboard: Chromium from goto to a live status strip ==")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                              args=[*CHROMIUM_ARGS, pin], timeout=30_000)
        try:
            for name, url in urls.items():
                times = []
                for _ in range(loads):
                    context = b.new_context(viewport={"width": 1280, "height": 720})
                    page = context.new_page()
                    start = time.perf_counter()
                    page.goto(url, timeout=60_000)
                    page.locator(".gcs-strip", has_text="UP").wait_for(timeout=60_000)
                    times.append(time.perf_counter() - start)
                    context.close()
                print(f"  {name}  " + ", ".join(f"{t:.1f} s" for t in times))
        finally:
            b.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=200)
    parser.add_argument("--loads", type=int, default=2)
    parser.add_argument("--no-browser", action="store_true")
    args = parser.parse_args()
    from flying import FlyingVehicle, wait_for

    from gcs.server.station import Station
    from gcs.server.users import add_user
    from gcs.settings import Settings

    print(f"== machine ==\n  {os.cpu_count()} cores, load average "
          + " ".join(f"{x:.1f}" for x in os.getloadavg()))
    with tempfile.TemporaryDirectory() as folder:
        state = Path(folder)
        viewer = add_user(state / "users.toml", "bench", "viewer")
        with FlyingVehicle(speed=1.0, max_wall_s=600.0) as flying:
            settings = Settings(connect=flying.station_connection, rest_host=HOST,
                                rest_port=_port(HOST), dashboard_host=HOST,
                                dashboard_port=_port(HOST), tls="always",
                                state_dir=str(state), record_dir=str(state / "record"),
                                operator_token=TOKEN)
            with Station(settings, dashboard=not args.no_browser) as station:
                wait_for(lambda: station.session.snapshot().samples > 100, 15.0, "samples")
                rest(station, args.requests, viewer)
                if not args.no_browser:
                    browser(station, args.loads, viewer)
    threading.Event().wait(0.1)


if __name__ == "__main__":
    main()

"""The station for a team: twenty viewers, the operator's browser and four vehicles, against
today's one vehicle and one browser (``make bench``).

Prints figures, asserts nothing. Each phase is real processes on loopback (plain http and
ws: the station binds 127.0.0.1, where it serves without TLS as it always has; with
``--tls`` as it serves the field network, ``tls = always``: https and wss through its TLS
front, its self-signed certificate trusted by every client, the viewer token for the
viewers and pollers, the operator's token once in the browser's link):

- ``gcs serve`` (dashboard and REST API) with the vehicles listed by system id;
- the vehicles at 100 Hz in real time, excitation on, onboard FTR on: alpha, the one the
  operator watches and acts on, is the simulated vehicle and endpoint ``gcs sim`` runs,
  in a process of this bench that also notes the wall time of each tick it sends (the
  browser latency needs it); every other vehicle is a ``gcs sim`` process;
- the REST pollers of ``bench/rest_load.py`` (``GET /api/state``, keep-alive, 20 Hz each);
- the viewers: websocket clients on the dashboard (viser's protocol), each reporting a
  camera as a browser does (so the dashboard builds it a tab: panels, plots, its own 3D
  view) and reading every message, in one process;
- the operator's headless Chromium on the dashboard (``bench/dashboard.py``'s page
  observer: the status strip's vehicle time, painted), and the operator switching alpha's
  excitation off and on again over REST half way through.

Four phases, against today's (A: one vehicle, one browser, no viewers): B adds the twenty
viewers (the goal: the operator's browser and the REST API within today's goals
while they watch), C the four vehicles instead (alpha and bravo on one UDP port,
charlie and delta on another, so both kinds of sharing are in it; the goal: no
sample lost), D both at once, the team. Figures, side by side: the browser's update rate
and its tick-to-paint latency, the REST latency, the operator's action, each vehicle's
samples taken by the station against the ticks it sent (lost: the ticks up to the last
sample taken, at vehicle time T, ``1 + 100 T`` at 100 Hz from 0, less those taken: a
vehicle that stops leaves its last few ticks in the station's reorder window,
``gcs.telemetry.samples``, never taken and not lost), the CPU of each part and the
machine's load.

The vehicles, the viewers and the pollers stand for other machines (the vehicles' own
computers, the observers' laptops, a script on the field network), so they run at a
lower priority (``--nice``, default 10) and the station has the first call on the two
cores, as on the field laptop; the browser is the operator's, on the station's laptop,
and runs at the system's priority (Chromium raises some of its threads to -8, which only
root can do: the bench sets them back to 0, as on the operator's laptop). Whether the
harness kept up is in the figures (alpha's ticks per second, the viewers' messages, the
requests answered); ``--nice 0`` runs everything alike.

    python bench/team.py [--seconds 60] [--viewers 20] [--vehicles 4] [--nice 10] [--tls]
                         [--scene-rate HZ]
                         [--quick]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import multiprocessing as mp
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path

import numpy as np
from dashboard import CHROMIUM, CHROMIUM_ARGS, OBSERVER
from rest_load import poll
from stamped import free_port

from gcs.settings import Settings

TOKEN = "bench-team-operator-token-0123456789"
NAMES = ("alpha", "bravo", "charlie", "delta", "echo", "foxtrot")
SEED = 0
TICK_HZ = 100  # the vehicles' rate: tick k at vehicle time k / TICK_HZ, from 0


# -- alpha: the watched vehicle, stamped (its own process) -----------------------------------
def fly_stamped(port: int, sysid: int, name: str, done, out, nice: int = 0) -> None:
    """The simulated vehicle as ``gcs sim --excite`` flies it, sending to ``port`` until
    ``done`` (at ``nice``); sends back the wall time (``time.time()``) of each tick by
    vehicle ms."""
    os.nice(nice)
    from gcs.sim.endpoint import VehicleEndpoint, run
    from gcs.sim.vehicle import SimulatedVehicle

    sent_wall: dict[int, float] = {}

    class Stamped(VehicleEndpoint):
        def on_tick(self, record) -> None:
            sent_wall[round(record.imu.t_s * 1e3)] = time.time()
            super().on_tick(record)

    vehicle = SimulatedVehicle(seed=SEED, param_overrides={"EXC_ENABLE": 1})
    vehicle.firmware.start_estimation()
    endpoint = Stamped(vehicle, f"udpout:127.0.0.1:{port}", system_id=sysid, name=name)
    try:
        run(vehicle, endpoint, 3600.0, done.is_set)
    finally:
        endpoint.close()
    out.send({"ticks": vehicle.ticks, "sent_wall": sent_wall})


def gcs_sim(port: int, sysid: int, name: str, nice: int = 0) -> subprocess.Popen:
    """``gcs sim`` as system ``sysid`` named ``name`` to ``port`` (at ``nice``), until
    SIGTERM."""
    return subprocess.Popen(
        ["nice", "-n", str(nice), sys.executable, "-m", "gcs.cli", "sim", "--sysid",
         str(sysid), "--name", name, "--seed", str(SEED), "--connect",
         f"udpout:127.0.0.1:{port}", "--excite", "--duration", "3600"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def sim_ticks(processes: dict[int, subprocess.Popen]) -> dict[int, int | None]:
    """Stop each ``gcs sim`` (SIGTERM, which it takes as Ctrl-C; all at once) and read
    the ticks each says it sent."""
    for process in processes.values():
        process.send_signal(signal.SIGTERM)
    out: dict[int, int | None] = {}
    for sysid, process in processes.items():
        try:
            _, err = process.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            _, err = process.communicate()
        said = [line for line in err.splitlines()
                if line.startswith("gcs sim:") and " ticks," in line]
        out[sysid] = int(said[-1].split()[2]) if said else None
    return out


# -- the viewers (their own process) ---------------------------------------------------------
def watch(url: str, viewers: int, done, out, nice: int = 0, cafile: str | None = None,
          token: str | None = None) -> None:
    """``viewers`` websocket clients on the dashboard at ``url`` (at ``nice``; over wss
    trusting ``cafile`` with ``token`` as the Bearer, as a script on the field network
    does), each reading every message until ``done``; sends "watching" once all are
    connected, then per client (messages, bytes, how it ended)."""
    os.nice(nice)
    import msgspec
    import viser
    from websockets.asyncio.client import connect

    protocol = f"viser-v{viser.__version__}"
    ws_url = url.replace("http://", "ws://", 1).replace("https://", "wss://", 1)
    secure: dict = {}
    if cafile is not None:
        import ssl

        secure = {"ssl": ssl.create_default_context(cafile=cafile),
                  "additional_headers": {"Authorization": f"Bearer {token}"}}

    async def one(counts: list) -> None:
        try:
            async with connect(ws_url, subprotocols=[protocol], max_size=None,
                               compression=None, open_timeout=30, **secure) as ws:
                # a camera, as a browser reports it first: viser counts a client as a
                # tab (and the dashboard builds its panels and 3D view) only from then
                await ws.send(msgspec.msgpack.encode({
                    "type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0),
                    "position": (0.0, 0.0, 1.0), "fov": 1.0, "near": 0.01, "far": 100.0,
                    "image_height": 720, "image_width": 1280, "look_at": (0.0, 0.0, 0.0),
                    "up_direction": (0.0, 0.0, 1.0)}))
                counts[2] = "open"
                while not done.is_set():
                    try:
                        message = await asyncio.wait_for(ws.recv(), 0.5)
                    except TimeoutError:
                        continue
                    counts[0] += 1
                    counts[1] += len(message)
                counts[2] = "stayed to the end"
        except Exception as exc:  # counted and told: the figures say how many dropped
            counts[2] = f"ended: {type(exc).__name__}: {exc}"

    async def main() -> list:
        counts = [[0, 0, "connecting"] for _ in range(viewers)]
        tasks = [asyncio.create_task(one(c)) for c in counts]
        while any(c[2] == "connecting" for c in counts):
            await asyncio.sleep(0.1)
        out.send("watching")
        await asyncio.gather(*tasks)
        return counts

    out.send(asyncio.run(main()))


def poll_at(nice: int, *args, **kwargs) -> None:
    """``bench/rest_load.py``'s pollers at ``nice``."""
    os.nice(nice)
    poll(*args, **kwargs)


# -- CPU, per part of the phase ---------------------------------------------------------------
def cpu_s(pid: int) -> float:
    """A process's CPU seconds so far (user + system; 0 once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def descendants(root: int) -> set[int]:
    """Every process under ``root`` (the browser's, started by Playwright's driver)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = set(), [root]
    while todo:
        for child in children.get(todo.pop(), ()):
            if child not in out:
                out.add(child)
                todo.append(child)
    return out


def level(pids: set[int]) -> int:
    """Bring every thread of ``pids`` with a negative nice back to 0, as a user's laptop
    runs them; returns how many were. Chromium raises some of its threads (the GPU
    process, the compositors, IO) to -8 when it can, which only root can: here the
    bench is root, on a field laptop the operator is not."""
    raised = 0
    for pid in pids:
        try:
            tasks = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
        except OSError:
            continue
        for tid in tasks:
            try:
                if os.getpriority(os.PRIO_PROCESS, tid) < 0:
                    os.setpriority(os.PRIO_PROCESS, tid, 0)
                    raised += 1
            except OSError:
                pass  # the thread ended
    return raised


class CpuMeter:
    """CPU seconds per part (station, vehicles, viewers, pollers, browser) between
    ``start`` and ``stop``, as a share of one core."""

    def __init__(self, parts: dict[str, Callable[[], set[int]]]) -> None:
        self.parts = parts
        self._pids: dict[str, set[int]] = {}
        self._before: dict[int, float] = {}

    def start(self) -> None:
        self._pids = {name: pids() for name, pids in self.parts.items()}
        self._before = {pid: cpu_s(pid) for pids in self._pids.values() for pid in pids}
        self._t0 = time.monotonic()

    def stop(self) -> dict[str, float]:
        span = time.monotonic() - self._t0
        return {name: sum(cpu_s(pid) - self._before[pid] for pid in pids) / span
                for name, pids in self._pids.items()}


# -- the station (its own process) -----------------------------------------------------------
class Serve:
    """``gcs serve`` with the dashboard, ``vehicles`` listed, on the UDP ``ports``; with
    ``tls``, as it serves the field network (``tls = always``: https and wss through its
    TLS front, a token on every request; its self-signed certificate made in ``root``)."""

    def __init__(self, root: Path, ports: list[int], vehicles: list[tuple[int, str]],
                 tls: bool = False) -> None:
        self.tls = tls
        self.cafile = str(root / "state" / "tls" / "station.crt") if tls else None
        env = {**os.environ, "GCS_OPERATOR_TOKEN": TOKEN}
        if tls:
            env.update(GCS_TLS="always", GCS_STATE_DIR=str(root / "state"))
        self.viewer_token: str | None = None  # the run's, printed at start
        self.spki: str | None = None  # the certificate's key pin, printed at start
        self.rest_port = free_port(socket.SOCK_STREAM)
        self.dashboard_port = free_port(socket.SOCK_STREAM)
        args = [a for p in ports for a in ("--connect", f"udpin:127.0.0.1:{p}")]
        args += [a for sysid, name in vehicles for a in ("--vehicle", f"{sysid}={name}")]
        self.process = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "serve", "--rest-port", str(self.rest_port),
             "--dashboard-port", str(self.dashboard_port), "--record-dir", str(root),
             "--duration", "3600", *args],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self.dashboard_url: str | None = None
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.append(line.rstrip("\n"))
            if line.strip().startswith("dashboard "):
                self.dashboard_url = line.split()[1]
            elif "viewer token (this run only):" in line:
                self.viewer_token = line.rsplit(":", 1)[1].strip()
            elif "--pinnedpubkey sha256//" in line:
                self.spki = line.split("sha256//", 1)[1].rstrip(")\n ")

    def wait_up(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError("gcs serve ended:\n" + "\n".join(self.lines))
            if self.dashboard_url is not None and (not self.tls or self.spki is not None):
                try:
                    self.get("/api/vehicles")
                    return
                except OSError:
                    pass
            time.sleep(0.2)
        raise RuntimeError("gcs serve did not come up:\n" + "\n".join(self.lines))

    def _open(self, request: urllib.request.Request, timeout_s: float):
        context = None
        if self.tls:
            import ssl

            context = ssl.create_default_context(cafile=self.cafile)
        return urllib.request.urlopen(request, timeout=timeout_s, context=context)

    @property
    def rest_url(self) -> str:
        return f"{'https' if self.tls else 'http'}://127.0.0.1:{self.rest_port}"

    def get(self, path: str) -> dict:
        """A view, as an observer reads it (the viewer token over TLS)."""
        headers = {"Authorization": f"Bearer {self.viewer_token}"} if self.tls else {}
        with self._open(urllib.request.Request(self.rest_url + path, headers=headers),
                        10) as reply:
            return json.load(reply)

    def post(self, path: str, body: dict) -> tuple[float, bool, str]:
        """(seconds taken, ok, message) of an operator action."""
        request = urllib.request.Request(
            self.rest_url + path, json.dumps(body).encode(),
            method="POST", headers={"Authorization": f"Bearer {TOKEN}",
                                    "X-Operator": "bench", "Content-Type": "application/json"})
        started = time.monotonic()
        try:
            with self._open(request, 30) as reply:
                doc = json.load(reply)
        except urllib.error.HTTPError as exc:
            doc = json.load(exc)
        return time.monotonic() - started, bool(doc.get("ok")), str(doc.get("message"))

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._reader.join(timeout=5.0)


def settled_counts(station: Serve, sysids: list[int], limit_s: float = 20.0) -> dict:
    """Per vehicle (samples taken, MAVLink packets missing by sequence, the vehicle time
    of the last sample taken), once the station's counts have not moved for 1.5 s (a
    busy station still has datagrams queued when the vehicles stop, and its snapshot can
    lag; at most ``limit_s``)."""
    deadline, last, still = time.monotonic() + limit_s, None, 0
    while True:
        counts = {}
        for sysid in sysids:
            state = station.get(f"/api/vehicles/{sysid}/state")
            counts[sysid] = (state["samples"], state["link"]["lost_packets"],
                             state["vehicle_time_s"])
        still = still + 1 if counts == last else 0
        if still >= 3 or time.monotonic() > deadline:
            return counts
        last = counts
        time.sleep(0.5)


def act(station: Serve, n_vehicles: int, out: dict) -> None:
    """The operator switches alpha's excitation off, then on again (its own thread, so
    the browser is measured meanwhile)."""
    prefix = "/api/vehicles/1" if n_vehicles > 1 else "/api"
    out["action"] = [station.post(f"{prefix}/excitation", {"on": on}) for on in (False, True)]


# -- one phase -------------------------------------------------------------------------------
def _trace(what: str) -> None:
    if os.environ.get("GCS_BENCH_DEBUG"):
        print(f"  [{time.strftime('%H:%M:%S')}] {what}", file=sys.stderr, flush=True)


def run_phase(n_vehicles: int, viewers: int, pollers: int, rate_hz: float, seconds: float,
              settle_s: float, nice: int, tls: bool = False, browser_on: bool = True) -> dict:
    """The station, its vehicles, pollers, viewers and the browser for ``seconds`` after
    ``settle_s`` of the page loading; every figure of the phase. The vehicles, viewers
    and pollers run at ``nice``; the station and the browser at the system's priority."""
    from playwright.sync_api import sync_playwright

    ctx = mp.get_context("spawn")
    ports = [free_port()] if n_vehicles <= 2 else [free_port(), free_port()]
    vehicles = [(k + 1, NAMES[k]) for k in range(n_vehicles)]
    port_of = {sysid: ports[min(k // 2, len(ports) - 1)]
               for k, (sysid, _) in enumerate(vehicles)}
    station = Serve(Path(tempfile.mkdtemp(prefix="gcs-bench-team-")), ports, vehicles, tls)
    done_flying, done_load = ctx.Event(), ctx.Event()
    alpha_rx, alpha_tx = ctx.Pipe(duplex=False)
    poll_rx, poll_tx = ctx.Pipe(duplex=False)
    watch_rx, watch_tx = ctx.Pipe(duplex=False)
    alpha = sims = poller = watcher = None
    out: dict = {"vehicles": vehicles, "ports": ports, "port_of": port_of,
                 "viewer_count": viewers}
    try:
        station.wait_up()
        _trace("station up")
        alpha = ctx.Process(target=fly_stamped, args=(port_of[1], 1, vehicles[0][1],
                                                      done_flying, alpha_tx, nice))
        alpha.start()
        sims = {sysid: gcs_sim(port_of[sysid], sysid, name, nice)
                for sysid, name in vehicles[1:]}
        secure = {"cafile": station.cafile, "token": station.viewer_token}
        poller = ctx.Process(target=poll_at, args=(nice, station.rest_port, pollers,
                                                   rate_hz, done_load, poll_tx),
                             kwargs=secure)
        poller.start()
        if viewers:
            watcher = ctx.Process(target=watch, args=(station.dashboard_url, viewers,
                                                      done_load, watch_tx, nice),
                                  kwargs=secure)
            watcher.start()
        others = {station.process.pid, alpha.pid, poller.pid,
                  *(p.pid for p in sims.values()), *([watcher.pid] if watcher else [])}
        def browser_pids() -> set[int]:
            return (descendants(os.getpid()) - others
                    - {d for pid in others for d in descendants(pid)})

        meter = CpuMeter({
            "station": lambda: {station.process.pid},
            "vehicles": lambda: {alpha.pid, *(p.pid for p in sims.values())}
            | {d for p in sims.values() for d in descendants(p.pid)},
            "viewers": lambda: {watcher.pid} if watcher is not None else set(),
            "pollers": lambda: {poller.pid},
            "browser": browser_pids})
        seen: list = []
        with contextlib.ExitStack() as stack:
            page = None
            out["browser_raised"] = 0
            if browser_on:
                p = stack.enter_context(sync_playwright())
                pin = ([f"--ignore-certificate-errors-spki-list={station.spki}"] if tls
                       else [])
                browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                            args=[*CHROMIUM_ARGS, *pin], timeout=60_000)
                stack.callback(browser.close)
                page = browser.new_page(viewport={"width": 1280, "height": 720})
                page.add_init_script(OBSERVER)
                # the operator's link: the token once, then the front's session cookie
                page.goto(station.dashboard_url + (f"?token={TOKEN}" if tls else ""),
                          timeout=60_000)
                page.wait_for_selector(".gcs-strip", timeout=60_000)
                # the operator unlocks the controls, as on the field laptop: the
                # dashboard serves the operator's tabs before the observers'
                page.locator("xpath=//label[normalize-space()='Operator token']"
                             "/ancestor::div[.//input][1]//input").fill(TOKEN)
                page.get_by_role("button", name="Unlock").click()
                page.get_by_text("UNLOCKED", exact=True).first.wait_for(timeout=30_000)
                out["browser_raised"] = level(browser_pids())
                _trace("page shown")

            def wait_s(seconds_: float) -> None:
                if page is not None:
                    page.wait_for_timeout(1e3 * seconds_)
                else:
                    time.sleep(seconds_)

            poll_rx.recv()  # every poller answered
            if watcher is not None:
                watch_rx.recv()  # every viewer connected
            wait_s(settle_s)  # the page and the first plots settle
            if page is not None:
                page.evaluate("window.__gcsBench.drain()")
            _trace("measuring")
            started, from_mono = time.time(), time.monotonic()
            meter.start()
            load_before = os.getloadavg()[0]
            operator = threading.Thread(target=act, args=(station, n_vehicles, out),
                                        daemon=True)
            while time.time() - started < seconds:
                wait_s(min(2.0, max(0.1, seconds - (time.time() - started))))
                if page is not None:
                    seen += page.evaluate("window.__gcsBench.drain()")
                    out["browser_raised"] += level(browser_pids())  # threads started since
                if operator.ident is None and time.time() - started >= seconds / 2:
                    operator.start()  # the operator acts on alpha, half way through
            out["cpu"] = meter.stop()
            out["span_s"] = time.time() - started
            operator.join(60.0)
            to_mono = time.monotonic()
            out["load"] = (load_before, os.getloadavg()[0])
        done_load.set()
        out["requests"] = np.array(poll_rx.recv())
        out["viewers"] = watch_rx.recv() if watcher is not None else []
        done_flying.set()
        flown = alpha_rx.recv()
        out["ticks"] = {1: flown["ticks"]}
        out["ticks"].update(sim_ticks(sims))
        sims = None
        _trace("counting samples")
        out["taken"] = settled_counts(station, [sysid for sysid, _ in vehicles])
    finally:
        done_load.set()
        done_flying.set()
        for process in (sims or {}).values():
            process.kill()
            process.wait()
        for process in (alpha, poller, watcher):
            if process is not None:
                process.join(10.0)
        station.stop()
        _trace("stopped")
    sent_wall = flown["sent_wall"]
    walls_sent = np.array(list(sent_wall.values()))
    out["alpha_hz"] = ((walls_sent.size - 1) / (walls_sent.max() - walls_sent.min())
                       if walls_sent.size > 1 else 0.0)
    seen = [(w / 1e3, t) for w, t in seen if w / 1e3 >= started]
    walls = np.array([w for w, _ in seen])
    span = walls[-1] - walls[0] if walls.size > 1 else 0.0
    out["rate"] = (walls.size - 1) / span if span > 0 else 0.0
    out["latency"] = 1e3 * np.array([w - sent_wall[round(t * 1e3)] for w, t in seen
                                     if t is not None and round(t * 1e3) in sent_wall])
    requests = out["requests"].reshape(-1, 3)  # (monotonic sent, latency s, status)
    measured = requests[(requests[:, 0] >= from_mono) & (requests[:, 0] <= to_mono)]
    out["rest"] = 1e3 * measured[measured[:, 2] == 200, 1]
    out["refused"] = int((measured[:, 2] != 200).sum())
    return out


# -- the figures -----------------------------------------------------------------------------
def _p(values: np.ndarray, q: float) -> str:
    return f"{np.percentile(values, q):.0f}" if values.size else "-"


def _p1(values: np.ndarray, q: float) -> str:
    return f"{np.percentile(values, q):.1f}" if values.size else "-"


def _row(label: str, *cells: str) -> str:
    return f"  {label:<40}" + "".join(f" {c:>23}" for c in cells)


def _lost(m: dict, sysid: int) -> int | None:
    """Ticks up to the last sample the station took that it did not take."""
    taken, _, last_t = m["taken"].get(sysid, (None, None, None))
    if taken is None or last_t is None:
        return None
    return 1 + round(TICK_HZ * last_t) - taken


def _samples(m: dict, sysid: int) -> str:
    ticks = m["ticks"].get(sysid)
    taken, missing, _ = m["taken"].get(sysid, (None, None, None))
    if ticks is None or taken is None:
        return "-"
    return f"{taken}/{ticks} ({_lost(m, sysid)} lost, {missing} seq)"


def _viewers(m: dict) -> str:
    if not m["viewers"]:
        return "-"
    stayed = sum(1 for c in m["viewers"] if c[2] == "stayed to the end")
    messages = np.array([c[0] for c in m["viewers"]])
    kb_s = np.array([c[1] for c in m["viewers"]]) / 1e3 / m["span_s"]
    return (f"{stayed}/{len(m['viewers'])}, {np.median(messages):.0f} msgs, "
            f"{np.median(kb_s):.0f} kB/s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="seconds measured per phase (default 60)")
    parser.add_argument("--viewers", type=int, default=20,
                        help="websocket viewers in phases B and D (default 20)")
    parser.add_argument("--vehicles", type=int, default=4, choices=range(1, len(NAMES) + 1),
                        metavar="N", help="vehicles in phases C and D (default 4)")
    parser.add_argument("--pollers", type=int, default=None,
                        help="REST clients (default 10; --quick: 2)")
    parser.add_argument("--rate", type=float, default=None,
                        help="requests per second per REST client (default 20; --quick: 10)")
    parser.add_argument("--nice", type=int, default=10, choices=range(20), metavar="N",
                        help="the vehicles', viewers' and pollers' nice (default 10: they "
                             "stand for other machines; 0: all share the cores alike)")
    parser.add_argument("--tls", action="store_true",
                        help="every phase over https/wss through the station's TLS front "
                             "(tls = always), as observers on the field network connect")
    parser.add_argument("--scene-rate", type=float, default=None, metavar="HZ",
                        help="the dashboard's 3D view updates per second at most (the "
                             "station's dashboard_scene_rate_hz; default its 4)")
    parser.add_argument("--no-browser", action="store_true",
                        help="no operator's browser (its software WebGL takes about a core "
                             "here): the station's own share of the machine")
    parser.add_argument("--phases", default="ABCD",
                        help="which phases to run, e.g. AC (default ABCD; --quick: AD)")
    parser.add_argument("--quick", action="store_true",
                        help="3 s per phase, phases A and D only, 2 vehicles, 3 viewers and "
                             "2 pollers at 10 Hz (the smoke test: every figure's code runs)")
    args = parser.parse_args(argv)
    if args.pollers is None:
        args.pollers = 2 if args.quick else 10
    if args.rate is None:
        args.rate = 10.0 if args.quick else 20.0
    if not os.path.exists(CHROMIUM):
        print(f"{CHROMIUM} is missing (apt-get install -y chromium; make test does it)")
        return 1
    if args.scene_rate is not None:  # gcs serve reads its settings from the environment too
        os.environ["GCS_DASHBOARD_SCENE_RATE_HZ"] = str(args.scene_rate)
    seconds = 3.0 if args.quick else args.seconds
    settle_s = 1.0 if args.quick else 10.0
    n_team = 2 if args.quick else args.vehicles
    viewers = 3 if args.quick else args.viewers
    shapes = {"A: today": (1, 0), "B: the observers": (1, viewers),
              "C: the vehicles": (n_team, 0), "D: the team": (n_team, viewers)}
    wanted = "AD" if args.quick else args.phases.upper()
    names = [name for name in shapes if name[0] in wanted]
    if not names:
        parser.error(f"--phases {args.phases!r} names none of A, B, C, D")

    wire = ("https/wss through the station's TLS front" if args.tls
            else "plain http/ws")
    print(f"== the team against today: {seconds:g} s measured per phase, {os.cpu_count()} "
          f"cores, {wire} on loopback; vehicles, viewers and pollers at nice "
          f"{args.nice}, the station and the browser at the system's; the 3D view at most "
          f"{os.environ.get('GCS_DASHBOARD_SCENE_RATE_HZ', Settings().dashboard_scene_rate_hz)}"
          " updates a second ==",
          flush=True)
    runs = {}
    for name in names:
        vehicles, watching = shapes[name]
        runs[name] = run_phase(vehicles, watching, args.pollers, args.rate, seconds,
                               settle_s, args.nice, args.tls, not args.no_browser)
    m = [runs[name] for name in names]

    def ports(r: dict) -> str:
        return " + ".join(str(sum(1 for s in r["port_of"].values() if s == port))
                          for port in r["ports"])

    print(_row("", *names))
    print(_row("vehicles at 100 Hz (per UDP port)",
               *(f"{len(r['vehicles'])} ({ports(r)})" for r in m)))
    print(_row("websocket viewers + browsers",
               *(f"{r['viewer_count']} + {0 if args.no_browser else 1}" for r in m)))
    print(_row("REST pollers", *(f"{args.pollers} x {args.rate:g} Hz" for _ in m)))
    print("browser (alpha's status strip, tick to paint, ms)")
    print(_row("updates per second (goal >= 5)",
               *(f"{r['rate']:.1f}" if r["latency"].size else "-" for r in m)))
    for q, goal in ((50, ""), (95, " (goal <= 150)")):
        print(_row(f"p{q}{goal}", *(_p(r["latency"], q) for r in m)))
    print(_row("max", *(_p(r["latency"], 100) for r in m)))
    print(_row("updates measured", *(str(r["latency"].size) for r in m)))
    print("REST GET /api/state (ms)")
    for q, goal in ((50, ""), (95, " (goal <= 50)")):
        print(_row(f"p{q}{goal}", *(_p1(r["rest"], q) for r in m)))
    print(_row("max", *(_p1(r["rest"], 100) for r in m)))
    print(_row("requests answered (not 200)",
               *(f"{r['rest'].size} ({r['refused']})" for r in m)))
    print("operator: alpha's excitation off, then on (s, ok)")
    for k, what in enumerate(("off", "on")):
        cells = []
        for r in m:
            f = r.get("action", [None, None])[k]
            cells.append(f"{f[0]:.2f} {'ok' if f[1] else 'refused: ' + f[2][:12]}"
                         if f else "-")
        print(_row(f"excitation {what}", *cells))
    print("samples taken by the station / ticks sent (lost; MAVLink packets missing by "
          "sequence, which counts a gap modulo 256: a long overflow undercounts)")
    for sysid, name in max(m, key=lambda r: len(r["vehicles"]))["vehicles"]:
        print(_row(f"{sysid} {name}", *(_samples(r, sysid) if sysid in r["ticks"] else ""
                                         for r in m)))
    print(_row("lost, every vehicle (goal 0)", *(
        str(sum(_lost(r, s) or 0 for s, _ in r["vehicles"])) for r in m)))
    print(_row("alpha's ticks per second (100: real time)",
               *(f"{r['alpha_hz']:.0f}" for r in m)))
    print("CPU, share of one core (2 cores: 200 %)")
    for part in ("station", "vehicles", "viewers", "pollers", "browser"):
        print(_row(part + (" (gcs serve)" if part == "station" else ""),
                   *(f"{100 * r['cpu'][part]:.0f} %" for r in m)))
    print(_row("browser threads raised, set back to 0", *(str(r["browser_raised"])
                                                          for r in m)))
    print(_row("load average before, after",
               *("{:.1f}, {:.1f}".format(*r["load"]) for r in m)))
    print(_row("viewers stayed, each: messages, kB/s", *(_viewers(r) for r in m)))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())

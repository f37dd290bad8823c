"""The REST API under load beside a 100 Hz vehicle (``make bench``).

Prints figures, asserts nothing. Three processes on loopback, as in the field: the
simulated vehicle flying in real time (100 Hz ticks, excitation and onboard FTR on)
behind its MAVLink endpoint; the station (link, session, uvicorn REST API; no
dashboard); and 10 pollers, each a keep-alive HTTP client asking ``GET /api/state`` 20
times a second. For each request: its latency (sent to last byte read). For the
station: the samples it took against the ticks the vehicle sent (the difference is
lost). Then the same with a vehicle whose ``EXC_PERIOD`` is 60 s: the station receives
the parameters and reconfigures its estimator to the multisine's 85 harmonics; it
builds the multisine itself (the reference its excitation check needs; phase
optimisation takes seconds) in a process of its own, so that neither the receive
thread, the publisher nor a request waits for it: the latency while the parameters
arrive, and how many multisines the station built.

    python bench/rest_load.py [--seconds 30] [--pollers 10] [--rate 20] [--quick]
"""

from __future__ import annotations

import argparse
import http.client
import multiprocessing as mp
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from stamped import StampedEndpoint, free_port

TOKEN = "bench-operator-token-0123456789"


# -- the vehicle (its own process) -----------------------------------------------------------
def fly(port: int, seconds: float, params: dict[str, float], go, out) -> None:
    """Design the multisine (the first tick), then at ``go`` fly ``seconds`` sending to
    ``port``; sends back the design time, when it started flying, and the ticks sent."""
    from gcs.sim.endpoint import run
    from gcs.sim.vehicle import SimulatedVehicle

    vehicle = SimulatedVehicle(seed=0, param_overrides={"EXC_ENABLE": 1, **params})
    vehicle.firmware.start_estimation()
    started = time.perf_counter()
    vehicle.step()  # the first tick designs the multisine (phase optimisation)
    out.send({"design_s": time.perf_counter() - started})
    go.wait()
    endpoint = StampedEndpoint(vehicle, f"udpout:127.0.0.1:{port}")
    flying_at = time.monotonic()
    try:
        run(vehicle, endpoint, seconds)
    finally:
        endpoint.close()
    out.send({"flying_at": flying_at, "ticks": len(endpoint.sent_at)})


# -- the pollers (their own process) ---------------------------------------------------------
def poll(port: int, pollers: int, rate_hz: float, done, out, cafile: str | None = None,
         token: str | None = None) -> None:
    """``pollers`` threads, each GET /api/state at ``rate_hz`` on one keep-alive
    connection until ``done`` (over https trusting ``cafile`` when given, with ``token``
    as the Bearer); sends "polling" once every thread has had an answer, then
    (monotonic time sent, latency s, status) per request."""
    results: list[list[tuple[float, float, int]]] = [[] for _ in range(pollers)]
    answered = threading.Barrier(pollers + 1)
    headers = {} if token is None else {"Authorization": f"Bearer {token}"}
    if cafile is None:
        def connect() -> http.client.HTTPConnection:
            return http.client.HTTPConnection("127.0.0.1", port, timeout=5.0)
    else:
        import ssl

        context = ssl.create_default_context(cafile=cafile)

        def connect() -> http.client.HTTPConnection:
            return http.client.HTTPSConnection("127.0.0.1", port, timeout=5.0,
                                               context=context)

    def one(mine: list[tuple[float, float, int]]) -> None:
        conn = connect()
        due = time.monotonic()
        while not done.is_set():
            sent = time.monotonic()
            try:
                conn.request("GET", "/api/state", headers=headers)
                response = conn.getresponse()
                response.read()
                status = response.status
            except (OSError, http.client.HTTPException):
                conn.close()
                conn = connect()
                status = 0
            mine.append((sent, time.monotonic() - sent, status))
            if len(mine) == 1:
                answered.wait()
            due = max(due + 1.0 / rate_hz, time.monotonic())  # no catch-up bursts
            time.sleep(max(0.0, due - time.monotonic()))
        conn.close()

    threads = [threading.Thread(target=one, args=(r,), daemon=True) for r in results]
    for t in threads:
        t.start()
    answered.wait()
    out.send("polling")
    for t in threads:
        t.join()
    out.send([x for r in results for x in r])


# -- the station (this process) --------------------------------------------------------------
def run_phase(seconds: float, params: dict[str, float], pollers: int, rate_hz: float) -> dict:
    """The station with ``pollers`` polling it, then the vehicle (``params``) flying
    ``seconds``; the requests, the samples against the ticks, when EXC_PERIOD arrived."""
    from gcs.server.app import create_app, serve, stop
    from gcs.server.session import StationSession
    from gcs.telemetry.link import Link

    ctx = mp.get_context("spawn")
    mav_port, rest_port = free_port(), free_port(socket.SOCK_STREAM)
    record = Path(tempfile.mkdtemp(prefix="gcs-rest-load-"))
    link = Link(f"udpin:127.0.0.1:{mav_port}").start()
    session = StationSession(link, record_dir=record).start()
    server, thread = serve(create_app(session, TOKEN), port=rest_port)
    params_at: list[float] = []
    stop_watch = threading.Event()
    period = params.get("EXC_PERIOD")

    def watch_params() -> None:  # when the station has the vehicle's excitation
        while not stop_watch.is_set():
            got = session.snapshot().params.get("EXC_PERIOD")
            if got is not None and (period is None or abs(got - period) < 1e-3):
                params_at.append(time.monotonic())
                return
            time.sleep(0.005)

    go, done = ctx.Event(), ctx.Event()
    vehicle_rx, vehicle_tx = ctx.Pipe(duplex=False)
    poll_rx, poll_tx = ctx.Pipe(duplex=False)
    vehicle = ctx.Process(target=fly, args=(mav_port, seconds, params, go, vehicle_tx))
    poller = ctx.Process(target=poll, args=(rest_port, pollers, rate_hz, done, poll_tx))
    try:
        vehicle.start()
        poller.start()
        design_s = vehicle_rx.recv()["design_s"]
        poll_rx.recv()  # every poller is answered: now the vehicle flies
        watcher = threading.Thread(target=watch_params, daemon=True)
        watcher.start()
        go.set()
        flown = vehicle_rx.recv()
        done.set()
        requests = poll_rx.recv()
        _settle(link)  # the datagrams still queued for a busy station
        session.feed.flush()  # the samples the reorder window still holds
        time.sleep(0.2)  # one more published snapshot
        samples = session.snapshot().samples
        built = session.multisines_built
        missing, assembler = link.health().lost_packets, session.feed.stats
    finally:
        go.set()
        done.set()
        stop_watch.set()
        vehicle.join(10.0)
        poller.join(10.0)
        stop(server, thread)
        session.stop()
        link.stop()
    return {"ticks": flown["ticks"], "samples": samples, "requests": np.array(requests),
            "missing": missing, "late": assembler.dropped_late,
            "unpaired": assembler.dropped_unpaired,
            "flying_at": flown["flying_at"], "design_s": design_s,
            "params_at": params_at[0] if params_at else None, "built": built}


def _settle(link, quiet_s: float = 0.3, limit_s: float = 5.0) -> None:
    """Wait until the link has taken no message for ``quiet_s`` (at most ``limit_s``)."""
    deadline = time.monotonic() + limit_s
    seen, since = link.health().messages_received, time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - since < quiet_s:
        time.sleep(0.05)
        now = link.health().messages_received
        if now != seen:
            seen, since = now, time.monotonic()


def _samples(m: dict) -> str:
    return (f"  samples      {m['samples']} taken of {m['ticks']} ticks sent: "
            f"{m['ticks'] - m['samples']} lost (link: {m['missing']} MAVLink packets "
            f"missing by sequence; {m['late']} too late, {m['unpaired']} unpaired)")


def _arrival(m: dict, what: str) -> str:
    """The latency from the vehicle's first tick to 1 s after its parameters arrived,
    and after that."""
    if m["params_at"] is None:
        return f"  the station did not receive {what} in time"
    ok = m["requests"][m["requests"][:, 2] == 200]
    during = ok[(ok[:, 0] >= m["flying_at"]) & (ok[:, 0] <= m["params_at"] + 1.0)]
    after = ok[ok[:, 0] > m["params_at"] + 1.0]
    return (f"  parameters   {what} at the station {m['params_at'] - m['flying_at']:.2f} s "
            f"after the first tick\n"
            f"  arrival      {_figures(during[:, 1])} (first tick to 1 s after)\n"
            f"  after        {_figures(after[:, 1])}")


def _figures(latency_s: np.ndarray) -> str:
    if latency_s.size == 0:
        return "no requests"
    ms = 1e3 * latency_s
    return (f"p50 {np.median(ms):.1f} ms, p95 {np.percentile(ms, 95):.1f} ms, "
            f"max {ms.max():.1f} ms ({ms.size} requests)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0,
                        help="seconds of flight under load (default 30)")
    parser.add_argument("--pollers", type=int, default=10, help="HTTP clients (default 10)")
    parser.add_argument("--rate", type=float, default=20.0,
                        help="requests per second per client (default 20)")
    parser.add_argument("--quick", action="store_true", help="3 s of load, 5 s of arrival")
    args = parser.parse_args(argv)
    seconds = 3.0 if args.quick else args.seconds
    arrival_s = 5.0 if args.quick else 15.0

    print(f"== /api/state under load: {args.pollers} pollers x {args.rate:g} Hz beside a "
          f"100 Hz vehicle, {seconds:g} s ==")
    m = run_phase(seconds, {}, args.pollers, args.rate)
    requests = m["requests"]
    flying = requests[requests[:, 0] >= m["flying_at"]]
    ok = flying[flying[:, 2] == 200]
    span_s = flying[-1, 0] - flying[0, 0] if len(flying) > 1 else float("nan")
    print(f"  latency      {_figures(ok[:, 1])}")
    print(f"  served       {len(ok)} of {len(flying)} requests while flying "
          f"({len(ok) / span_s:.0f}/s; asked {args.pollers * args.rate:g}/s)")
    print(_samples(m))
    print(_arrival(m, "the default EXC_PERIOD (10 s)"))
    sys.stdout.flush()

    print("== /api/state while the vehicle's parameters arrive (EXC_PERIOD = 60 s) ==")
    m = run_phase(arrival_s, {"EXC_PERIOD": 60.0}, args.pollers, args.rate)
    print(f"  the vehicle's own multisine design: {m['design_s']:.1f} s (before it flew)")
    print(_arrival(m, "EXC_PERIOD = 60"))
    print(_samples(m))
    print(f"  multisines built by the station: {m['built']} (the default at its start, "
          f"any other in its designer process)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

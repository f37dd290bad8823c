"""The onboard estimator's fault alarm through a slow ground link (``make bench``).

Prints figures, asserts nothing. Each run starts, as separate processes on loopback:

    gcs sim (no onboard FTR of its own) --UDP--> gcs onboard --slow link--> gcs serve

with the slow link (``slowlink.SlowLink``) delaying every datagram by 1 s and dropping
2 % of them, both ways: the paper's serial link. Once the onboard roll estimate is
trusted, the operator cuts motor 2 by 30 % over the station's REST API (the command
itself crosses the slow link). Measured per run, all on this machine's wall clock:

- cut: when the vehicle's COMMAND_ACK (ACCEPTED) for the injection reached the slow
  link, i.e. left the companion (the vehicle cuts, then acks: within a tick and a
  loopback hop of the cut itself);
- onboard: the first CHANGE text for roll leaving the companion (detection onboard);
- alarm: the station's own record of when the onboard event arrived
  (``detected_wall_s`` in its REST state);
- named: the first CHANGE text naming motor 2 delivered to the station.

    python bench/onboard.py [--runs 3] [--delay 1.0] [--drop 0.02] [--seed 0]

The paper's link: the alarm 1.5 s after the cut, of which 1 s was the link.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

from slowlink import SlowLink

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

TOKEN = "onboard-bench-operator-token-0123"
MOTOR = 2
AXIS = "roll"
GCS = [sys.executable, "-m", "gcs.cli"]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str) -> dict | None:
    try:
        with urllib.request.urlopen(url, timeout=3) as response:
            return json.loads(response.read())
    except (urllib.error.URLError, ConnectionError, TimeoutError, ValueError):
        return None


def _post(url: str, body: dict) -> tuple[int, dict]:
    request = urllib.request.Request(
        url, data=json.dumps(body).encode(), method="POST",
        headers={"Content-Type": "application/json", "Authorization": f"Bearer {TOKEN}"})
    try:
        with urllib.request.urlopen(request, timeout=15) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"{}")


class Watch:
    """What crosses the slow link, as the bench needs it (the relay's thread)."""

    def __init__(self) -> None:
        self.parsers = {d: mavlink.MAVLink(None) for d in ("in-down", "out-down", "in-up",
                                                           "out-up")}
        for parser in self.parsers.values():
            parser.robust_parsing = True
        self.lock = threading.Lock()
        self.marks: dict[str, float] = {}

    def mark(self, what: str, wall: float) -> None:
        with self.lock:
            self.marks.setdefault(what, wall)

    def __call__(self, stage: str, direction: str, data: bytes, wall: float) -> None:
        try:
            messages = self.parsers[f"{stage}-{direction}"].parse_buffer(data) or []
        except Exception:
            return
        for msg in messages:
            kind = msg.get_type()
            if kind == "COMMAND_LONG" and msg.command == 420 and direction == "up":
                self.mark(f"command {stage}", wall)
            elif kind == "COMMAND_ACK" and msg.command == 420 and direction == "down":
                if msg.result == mavlink.MAV_RESULT_ACCEPTED:
                    self.mark(f"ack {stage}", wall)
            elif kind == "STATUSTEXT" and direction == "down":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode(
                    "ascii", "replace")
                if text.startswith(f"CHANGE {AXIS}") and "ack in" in self.marks:
                    self.mark(f"change {stage}", wall)
                    if f"motor={MOTOR}" in text:
                        self.mark(f"named {stage}", wall)


def fly(delay_s: float = 1.0, drop: float = 0.02, seed: int = 0,
        telemetry_rate_hz: float = 50.0, limit_s: float = 150.0,
        log=print) -> dict:
    """One run (see the module docstring): a dict of the figures, in seconds after the
    cut, the event as the station's REST state shows it, and the counts."""
    autopilot_port, station_port, rest_port = (free_port(), free_port(),
                                               free_port(socket.SOCK_STREAM))
    base = f"http://127.0.0.1:{rest_port}"
    watch = Watch()
    procs: list[subprocess.Popen] = []
    with tempfile.TemporaryDirectory() as tmp:
        token = Path(tmp) / "token"
        token.write_text(TOKEN)
        token.chmod(0o600)
        duration = str(limit_s)
        logs = {name: open(Path(tmp) / f"{name}.log", "w+")  # noqa: SIM115
                for name in ("serve", "onboard", "sim")}
        link = SlowLink(station_port, delay_s=delay_s, drop=drop, seed=seed,
                        lifetime_s=limit_s + 10, observe=watch).start()
        try:
            for name, argv in (
                ("serve", ["serve", "--connect", f"udpin:127.0.0.1:{station_port}",
                           "--no-dashboard", "--rest-port", str(rest_port),
                           "--operator-token-file", str(token), "--record-dir",
                           str(Path(tmp) / "sessions"), "--action-timeout-s",
                           str(2 * delay_s + 2), "--duration", duration]),
                ("onboard", ["onboard", "--autopilot", f"udpin:127.0.0.1:{autopilot_port}",
                             "--ground", f"udpout:127.0.0.1:{link.port}",
                             "--telemetry-rate", str(telemetry_rate_hz),
                             "--duration", duration]),
                ("sim", ["sim", "--connect", f"udpout:127.0.0.1:{autopilot_port}",
                         "--failure-enable", "--excite", "--no-onboard-estimation",
                         "--seed", str(seed), "--duration", duration]),
            ):
                procs.append(subprocess.Popen(GCS + argv, stdout=logs[name],
                                              stderr=subprocess.STDOUT))
            return _measure(base, watch, link, limit_s, log)
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.terminate()
            for proc in procs:
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            link.close()
            for name, f in logs.items():
                f.seek(0)
                tail = f.read()[-1500:]
                f.close()
                if any(p.returncode not in (0, -15) for p in procs):
                    log(f"--- {name} ---\n{tail}")


def _onboard_ready(state: dict | None) -> bool:
    est = ((state or {}).get("estimates") or {}).get("onboard", {}).get(AXIS)
    return bool(est and est["status"] == "ok")


def _measure(base: str, watch: Watch, link: SlowLink, limit_s: float, log) -> dict:
    start = time.monotonic()
    deadline = start + limit_s - 20
    trusted_at = None
    while time.monotonic() < deadline:
        state = _get(base + "/api/state")
        if _onboard_ready(state):
            trusted_at = trusted_at or time.monotonic()
            if time.monotonic() - trusted_at >= 5.0:  # the detector's warm-up (3 s)
                break
        time.sleep(0.25)
    else:
        raise RuntimeError("the onboard roll estimate never became trusted at the station")
    log(f"  onboard roll estimate trusted at the station after "
        f"{trusted_at - start:.1f} s; cutting motor {MOTOR}")
    code, body = _post(base + "/api/fault", {"motor": MOTOR, "confirm": True})
    if code != 200:
        raise RuntimeError(f"fault injection refused: {code} {body}")
    event = None
    end = time.monotonic() + 20.0
    while time.monotonic() < end:
        state = _get(base + "/api/state") or {}
        events = [e for e in state.get("events", [])
                  if e["source"] == "onboard" and e["axis"] == AXIS]
        if events and events[-1]["motor"] == MOTOR and "named out" in watch.marks:
            event = events[-1]
            break
        time.sleep(0.1)
    with watch.lock:
        marks = dict(watch.marks)
    cut = marks.get("ack in")
    time.sleep(2.0)  # the isolation refines the change as evidence gathers
    station = _get(base + "/api/state") or {}
    later = [e for e in station.get("events", []) if event and e["id"] == event["id"]]

    def after(wall: float | None) -> float | None:
        return None if wall is None or cut is None else wall - cut

    return {
        "cut_wall_s": cut,
        "command_delivered_s": after(marks.get("command out")),
        "onboard_detect_s": after(marks.get("change in")),
        "alarm_delivered_s": after(marks.get("change out")),
        "alarm_at_station_s": after(event["detected_wall_s"]) if event else None,
        "named_delivered_s": after(marks.get("named out")),
        "event": event,
        "change_2s_later": later[0]["relative_change"] if later else None,
        "onboard_estimates": sorted((station.get("estimates") or {}).get("onboard", {})),
        "station_estimates": sorted((station.get("estimates") or {}).get("station", {})),
        "verdicts": {source: {axis: (e.get("verdict") or {}).get("word")
                              for axis, e in (station.get("estimates") or {}).get(
                                  source, {}).items()}
                     for source in ("station", "onboard")},
        "link": dict(link.counts),
    }


def _fmt(value: float | None) -> str:
    return "   -  " if value is None else f"{value:6.3f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--delay", type=float, default=1.0, help="link delay, s (1.0)")
    parser.add_argument("--drop", type=float, default=0.02, help="link drop fraction (0.02)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--telemetry-rate", type=float, default=50.0,
                        help="telemetry forwarded to the ground, Hz (50)")
    args = parser.parse_args(argv)
    print(f"== onboard alarm through a slow link ({args.delay:g} s delay, "
          f"{100 * args.drop:g} % drops, telemetry to the ground at "
          f"{args.telemetry_rate:g} Hz) ==")
    rows = []
    for run in range(args.runs):
        print(f"run {run + 1}/{args.runs} (seed {args.seed + run})", flush=True)
        r = fly(args.delay, args.drop, args.seed + run, args.telemetry_rate)
        rows.append(r)
        event = r["event"] or {}
        print(f"  seconds after the cut: command delivered {_fmt(r['command_delivered_s'])}"
              f"  onboard detect {_fmt(r['onboard_detect_s'])}  alarm delivered "
              f"{_fmt(r['alarm_delivered_s'])}  alarm at station "
              f"{_fmt(r['alarm_at_station_s'])}  motor named {_fmt(r['named_delivered_s'])}")
        later = r["change_2s_later"]
        print(f"  station event: {event.get('text')!r} (motor {event.get('motor')}; "
              f"2 s later: {'-' if later is None else f'{100 * later:+.0f} %'}); "
              f"link {r['link']}")
        print(f"  verdicts at the station: {r['verdicts']}", flush=True)
    alarms = [r["alarm_at_station_s"] for r in rows if r["alarm_at_station_s"] is not None]
    if alarms:
        print(f"alarm at the station after the cut: min {min(alarms):.3f} s, max "
              f"{max(alarms):.3f} s over {len(alarms)} of {len(rows)} runs (target 1.2 s; "
              f"the paper's link 1.5 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``deploy/``: each file checked against the product it deploys.

- the station's systemd unit: its ExecStart parses with our CLI, binds loopback, takes
  the operator token from the credential the unit loads (never the command line), and
  starts and serves (run as written, ports moved by the environment, a short
  ``--duration``);
- the companion's unit: its ExecStart, with the unit's variables, parses with our CLI,
  and starts and routes with the autopilot on a pseudo-terminal (a serial line, as on
  the companion) and the ground on loopback;
- mavlink-router's configuration parses as INI with the expected endpoints, the
  station's where station.toml listens;
- the container file: what it copies exists, what it runs exists, its command parses
  with our CLI and reads the token from a secret file.
"""

from __future__ import annotations

import configparser
import json
import os
import pty
import re
import shlex
import socket
import subprocess
import sys
import time
import tomllib
import tty
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from flying import free_udp_port

from gcs.cli import build_parser
from gcs.settings import load

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
GCS = [sys.executable, "-m", "gcs.cli"]
INSTALLED_GCS = "/opt/gcs/venv/bin/gcs"
INSTALLED_CONFIG = "/etc/gcs/station.toml"
TOKEN = "deploy-test-operator-token-0123456789"


def unit(name: str) -> dict[str, dict[str, list[str]]]:
    """A systemd unit: section -> key -> every value given (keys may repeat)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current = None
    for raw in (DEPLOY / "systemd" / name).read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            current = sections.setdefault(line.strip("[]"), {})
            continue
        key, sep, value = line.partition("=")
        assert sep and current is not None, f"{name}: not a unit line: {raw!r}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def expand(command: str, variables: dict[str, str]) -> list[str]:
    """ExecStart as systemd runs it: ``${NAME}`` is one word, a word ``$NAME`` becomes
    the words of its value (none when empty); unknown names are an error."""
    argv: list[str] = []

    def sub(match: re.Match) -> str:
        assert match[1] in variables, f"ExecStart uses ${{{match[1]}}}, not defined"
        return variables[match[1]]

    for word in shlex.split(command):
        whole = re.fullmatch(r"\$([A-Za-z_][A-Za-z0-9_]*)", word)
        if whole:
            assert whole[1] in variables, f"ExecStart uses ${whole[1]}, not defined"
            argv += variables[whole[1]].split()
        else:
            argv.append(re.sub(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}", sub, word))
    return argv


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_station_unit_starts_the_station_on_loopback_with_the_credential(tmp_path):
    service = unit("gcs-station.service")["Service"]
    credentials = dict(v.split(":", 1) for v in service["LoadCredential"])
    assert credentials == {"operator-token": "/etc/gcs/operator-token"}
    (creds := tmp_path / "credentials").mkdir()
    (creds / "operator-token").write_text(TOKEN + "\n")
    (creds / "operator-token").chmod(0o600)
    (state := tmp_path / "state").mkdir()
    [command] = service["ExecStart"]
    argv = expand(command, {"CREDENTIALS_DIRECTORY": str(creds), "STATE_DIRECTORY": str(state)})
    assert argv[0] == INSTALLED_GCS and argv[1] == "serve"
    assert "--operator-token" not in argv and TOKEN not in command
    argv = [str(DEPLOY / "station.toml") if a == INSTALLED_CONFIG else a for a in argv[1:]]

    args = build_parser().parse_args(argv)
    settings, _ = load(args, environ={})
    assert (settings.rest_host, settings.dashboard_host) == ("127.0.0.1", "127.0.0.1")
    assert settings.read_operator_token() == TOKEN
    assert settings.record_dir == str(state / "sessions")

    rest = free_tcp_port()
    env = {**os.environ, "GCS_REST_PORT": str(rest), "GCS_DASHBOARD_PORT": str(free_tcp_port()),
           "GCS_CONNECT": f"udpin:127.0.0.1:{free_udp_port()}"}
    env.pop("GCS_CONFIG", None)
    proc = subprocess.Popen(GCS + argv + ["--duration", "8"], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    health = None
    try:
        deadline = time.monotonic() + 90
        while health is None and time.monotonic() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{rest}/api/health",
                                            timeout=2) as response:
                    health = json.loads(response.read())
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                time.sleep(0.2)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert health is not None and "link" in health, out
    assert "operator token: read from the file" in out and TOKEN not in out
    assert f"REST API   http://127.0.0.1:{rest}" in out
    assert list((state / "sessions").iterdir()), "no session recorded"


def _unit_environment(service: dict[str, list[str]]) -> dict[str, str]:
    env: dict[str, str] = {}
    for line in service.get("Environment", []):
        for item in shlex.split(line):
            name, _, value = item.partition("=")
            env[name] = value
    return env


def test_the_onboard_unit_routes_a_serial_autopilot_to_the_ground(tmp_path):
    service = unit("gcs-onboard.service")["Service"]
    assert "dialout" in service["SupplementaryGroups"][0].split()
    assert service["EnvironmentFile"] == ["-/etc/gcs/onboard.env"]
    variables = _unit_environment(service)
    [command] = service["ExecStart"]
    argv = expand(command, variables)
    assert argv[0] == INSTALLED_GCS and argv[1] == "onboard"
    args = build_parser().parse_args(argv[1:])
    assert (args.autopilot, args.baud) == ("/dev/serial0", 921600)
    assert (args.ground, args.ground_baud) == ("/dev/ttyUSB0", 57600)
    assert args.telemetry_rate == 10 and args.estimate_rate == 2
    assert variables["ONBOARD_OPTIONS"] == "" and argv[-1] == "plus"  # no options by default

    # /etc/gcs/onboard.env on this machine: the autopilot on a pseudo-terminal (a
    # serial line), the ground on loopback.
    master, slave = pty.openpty()
    tty.setraw(slave)
    ground_port = free_udp_port()
    site = {**variables, "ONBOARD_AUTOPILOT": os.ttyname(slave),
            "ONBOARD_GROUND": f"udpout:127.0.0.1:{ground_port}",
            "ONBOARD_OPTIONS": "--alarm-repeats 3 --parameter-wait 30"}
    argv = expand(command, site)[1:] + ["--duration", "6"]

    from gcs.contract.dialect import connect, mavlink, receive

    ground = connect(f"udpin:127.0.0.1:{ground_port}", 255, 190)
    encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    proc = subprocess.Popen(GCS + argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    heard: list = []
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert first.startswith("gcs onboard: autopilot"), first
        tick, end = 0, time.monotonic() + 4.0
        while time.monotonic() < end:
            if tick % 100 == 0:
                os.write(master, encoder.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                    mavlink.MAV_STATE_ACTIVE).pack(encoder))
            os.write(master, encoder.highres_imu_encode(
                tick * 10_000, *[0.0] * 13, 0b111000).pack(encoder))
            tick += 1
            while (msg := receive(ground)[0]) is not None:
                heard.append(msg)
            _drain_pty(master)
            time.sleep(0.01)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        ground.close()
        os.close(master)
        os.close(slave)
    assert proc.returncode == 0, out
    sources = {(m.get_type(), m.get_srcSystem(), m.get_srcComponent()) for m in heard}
    assert ("HEARTBEAT", 1, 1) in sources, out  # the autopilot's, forwarded
    assert ("HIGHRES_IMU", 1, 1) in sources
    assert ("HEARTBEAT", 1, 191) in sources  # the companion's own
    imu = sum(m.get_type() == "HIGHRES_IMU" for m in heard)
    assert 0 < imu < tick * 0.2  # 100 Hz thinned to the unit's 10 Hz


def _drain_pty(fd: int) -> None:
    """Read what the companion sent the autopilot (its heartbeats, its parameter
    requests), so the pseudo-terminal's buffer never fills."""
    import select

    while select.select([fd], [], [], 0)[0]:
        try:
            if not os.read(fd, 4096):
                return
        except OSError:
            return


ROUTER_KEYS = {
    "general": {"tcpserverport", "reportstats", "mavlinkdialect", "log", "logmode",
                "debugloglevel"},
    "uartendpoint": {"device", "baud", "flowcontrol"},
    "udpendpoint": {"mode", "address", "port"},
}


def test_the_mavlink_router_conf_fans_the_vehicle_out_to_station_and_qgc():
    text = (DEPLOY / "mavlink-router" / "main.conf").read_text()
    conf = configparser.ConfigParser(interpolation=None, inline_comment_prefixes=None)
    conf.read_string(text)
    for section in conf.sections():
        kind = section.split()[0].lower()
        assert kind in ROUTER_KEYS, f"unknown section {section!r}"
        assert set(conf[section]) <= ROUTER_KEYS[kind], section
        for key, value in conf[section].items():
            assert "#" not in value, f"mavlink-router has no end-of-line comments: {key}"
    assert conf["General"]["TcpServerPort"] == "0"
    [vehicle] = [s for s in conf.sections() if s.startswith("UartEndpoint")]
    assert conf[vehicle]["Device"].startswith("/dev/") and int(conf[vehicle]["Baud"]) > 0
    udp = {s.split()[1]: conf[s] for s in conf.sections() if s.startswith("UdpEndpoint")}
    assert set(udp) == {"station", "qgroundcontrol"}
    for endpoint in udp.values():
        assert endpoint["Mode"] == "Normal" and endpoint["Address"] == "127.0.0.1"
    station = tomllib.loads((DEPLOY / "station.toml").read_text())
    assert station["connect"] == f"udpin:127.0.0.1:{udp['station']['Port']}"
    assert udp["qgroundcontrol"]["Port"] != udp["station"]["Port"]


def _container_instructions() -> list[tuple[str, str]]:
    lines, current = [], ""
    for raw in (DEPLOY / "Containerfile").read_text().splitlines():
        if not current and (not raw.strip() or raw.lstrip().startswith("#")):
            continue
        current += raw.rstrip("\\").strip() + " "
        if not raw.rstrip().endswith("\\"):
            word, _, rest = current.strip().partition(" ")
            lines.append((word.upper(), rest.strip()))
            current = ""
    return lines


def test_the_container_file_refers_to_what_exists():
    instructions = _container_instructions()
    kinds = [k for k, _ in instructions]
    [base] = [v for k, v in instructions if k == "FROM"]
    python = re.search(r"python:(\d+)\.(\d+)", base)
    assert python, base
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    minimum = tuple(int(p) for p in project["requires-python"].lstrip(">=").split("."))
    assert (int(python[1]), int(python[2])) >= minimum
    copied: dict[str, str] = {}
    for kind, value in instructions:
        if kind == "COPY":
            *sources, dest = value.split()
            for source in sources:
                assert (ROOT / source).exists(), f"COPY {source}: not in the repository"
                copied[dest] = source
    assert copied["/etc/gcs/station.toml"] == "deploy/station.toml"
    runs = " ".join(v for k, v in instructions if k == "RUN")
    assert "pip install /opt/gcs" in runs and "useradd" in runs
    import gcs.estimator.ftr as ftr

    assert "compile_kernels()" in runs and callable(ftr.compile_kernels)
    user = [v for k, v in instructions if k == "USER"]
    assert user == ["gcs"] and kinds.index("USER") < kinds.index("CMD")
    entrypoint = json.loads(dict(instructions)["ENTRYPOINT"])
    cmd = json.loads(dict(instructions)["CMD"])
    assert entrypoint == ["gcs"] and project["scripts"]["gcs"] == "gcs.cli:main"
    argv = [str(ROOT / copied[a]) if a in copied else a for a in cmd]
    args = build_parser().parse_args(argv)
    assert args.command == "serve" and args.operator_token is None
    assert args.operator_token_file.startswith("/run/secrets/")
    settings, _ = load(args, environ={})
    assert settings.rest_host == settings.dashboard_host == "127.0.0.1"
    exposed = set(dict(instructions)["EXPOSE"].split())
    assert {f"{settings.rest_port}/tcp", f"{settings.dashboard_port}/tcp",
            f"{settings.connect.rsplit(':', 1)[1]}/udp"} == exposed


@pytest.mark.parametrize("name", ["README.md", "Containerfile", "station.toml",
                                  "mavlink-router/main.conf", "systemd/gcs-station.service",
                                  "systemd/gcs-onboard.service"])
def test_the_deploy_readme_names_every_file(name):
    assert name in (DEPLOY / "README.md").read_text() or name == "README.md"


@pytest.mark.parametrize("name", ["gcs-station.service", "gcs-onboard.service"])
def test_systemd_knows_every_directive_of_the_units(name, tmp_path):
    """``systemd-analyze verify``, the unit's binary pointed at this installation: no
    unknown key, no bad value (it says nothing)."""
    import shutil

    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed")
    gcs = Path(sys.executable).parent / "gcs"
    text = (DEPLOY / "systemd" / name).read_text().replace(INSTALLED_GCS, str(gcs))
    (tmp_path / name).write_text(text)
    done = subprocess.run([analyze, "verify", str(tmp_path / name)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and not (done.stdout + done.stderr).strip(), (
        done.stdout + done.stderr)

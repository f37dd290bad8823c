"""The station's settings: one TOML file, each setting also an environment variable and a
command-line flag (docs/architecture.md §6).

Precedence, lowest first: the defaults below, the TOML file (``--config FILE``, else
``$GCS_CONFIG``, else ``./gcs.toml`` if present), environment variables
(``GCS_<NAME>``, e.g. ``GCS_REST_PORT=8001``), command-line flags
(``--rest-port 8001``). ``gcs settings`` prints every setting with its value, where
that value came from and what it does; ``gcs settings --toml`` prints a complete,
commented file to start from.

Two settings take several values: ``connect`` (the MAVLink connections) and
``vehicles`` (the vehicles served, by system id, each optionally named). On the command
line the flag is given once per value (``--connect A --connect B``, ``--vehicle 1=alpha
--vehicle 2``), in the file as a TOML list (or one string), in the environment as one
string with the values separated by spaces.

Servers bind 127.0.0.1 unless told otherwise; a server bound beyond loopback speaks
https only and asks every request for a token (``tls``, ``gcs.server.front``), and
``tls = "off"`` with such an address is refused here. The operator token is never printed;
without one, ``gcs serve`` makes a fresh token and prints it once. Give it in a file
(``operator_token_file``, readable by its owner only) or in ``GCS_OPERATOR_TOKEN``:
``--operator-token`` works but shows the token to every user of the machine (the
process list), and ``secret_warnings`` says so.
"""

from __future__ import annotations

import argparse
import os
import stat
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from gcs.contract.excitation import VEHICLE_ACTUATOR
from gcs.estimator.actuator import Actuator

ENV_PREFIX = "GCS_"
DEFAULT_FILE = Path("gcs.toml")


@dataclass(frozen=True)
class Setting:
    """One setting as documented: its name, default, type and meaning."""

    name: str
    default: object
    kind: type
    help: str
    secret: bool = False
    repeated: bool = False  # several values, kept separated by spaces
    flag: str = ""  # the command-line flag, when not the name's

    @property
    def option(self) -> str:
        return "--" + (self.flag or self.name.replace("_", "-"))


class SettingsError(ValueError):
    """A bad settings file, variable or value (one clear line)."""


def is_loopback_host(host: str) -> bool:
    """Whether a bind address is on loopback only (127.0.0.0/8, ::1, localhost)."""
    import ipaddress

    name = host.strip().strip("[]").lower()
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False  # a name: it may resolve to anything


def _setting(default: object, help: str, secret: bool = False, repeated: bool = False,
             flag: str = ""):
    return field(default=default, metadata={"help": help, "secret": secret,
                                            "repeated": repeated, "flag": flag})


MAX_VEHICLES = 8
"""The vehicles one station serves at most (each has its estimators and threads)."""


def parse_vehicles(text: str) -> tuple[tuple[int, str | None], ...]:
    """``"1=alpha 2 3=charlie"`` as ``((1, "alpha"), (2, None), (3, "charlie"))``;
    SettingsError for a system id outside 1..254, a bad name, or one given twice."""
    from gcs.contract.dialect import VEHICLE_NAME_PATTERN  # pymavlink: when needed

    out: list[tuple[int, str | None]] = []
    for item in text.split():
        sysid_text, equals, name = item.partition("=")
        try:
            sysid = int(sysid_text)
        except ValueError:
            sysid = 0
        if not 1 <= sysid <= 254:
            raise SettingsError(f"vehicles: {item!r} is not SYSID or SYSID=NAME with a "
                                "system id 1..254")
        if equals and not VEHICLE_NAME_PATTERN.fullmatch(name):
            raise SettingsError(f"vehicles: {item!r}: a name is 1-32 of A-Z a-z 0-9 . _ -")
        if any(sysid == known for known, _ in out):
            raise SettingsError(f"vehicles: system {sysid} is named twice")
        out.append((sysid, name if equals else None))
    if len(out) > MAX_VEHICLES:
        raise SettingsError(f"vehicles: at most {MAX_VEHICLES} vehicles, got {len(out)}")
    return tuple(out)


@dataclass(frozen=True)
class Settings:
    """Every station setting: its default and meaning are written here once."""

    connect: str = _setting(
        "udpin:127.0.0.1:14550",
        "MAVLink connection to the vehicle (pymavlink string: udpin:HOST:PORT, "
        "udpout:HOST:PORT, tcp:HOST:PORT or a serial device); several (vehicles on "
        "several radios or ports): one after another", repeated=True)
    vehicles: str = _setting(
        "", "the vehicles served, by MAVLink system id, each optionally named: 1=alpha "
        "2=bravo (they may be on any of the connections); empty: the first vehicle heard "
        "is served, as with one vehicle, and any other waits until an operator accepts it",
        repeated=True, flag="vehicle")
    frame: str = _setting("plus", "vehicle frame: plus (the paper's) or x")
    rest_host: str = _setting("127.0.0.1", "address the REST API binds to")
    rest_port: int = _setting(8000, "REST API port (OpenAPI at /docs)")
    dashboard_host: str = _setting("127.0.0.1", "address the dashboard binds to")
    dashboard_port: int = _setting(8080, "dashboard (viser) port")
    dashboard_scene_rate_hz: float = _setting(
        4.0, "the dashboard's 3D view updates per second at most (1-30): each costs a "
        "browser drawing WebGL in software about 250 ms of frames, so 4 keeps such a "
        "browser busy all the time; a laptop with a GPU can take more")
    operator_token: str = _setting(
        "", "token for operator actions (REST: Authorization: Bearer; dashboard: typed "
        "in); at least 16 characters; empty: a fresh one is made and printed (prefer "
        "operator_token_file or the environment: a flag is visible in the process list)",
        secret=True)
    operator_token_file: str = _setting(
        "", "file holding the operator token (surrounding whitespace stripped; keep it "
        "readable by its owner only: chmod 600); instead of operator_token")
    record_dir: str = _setting(
        "sessions", "where sessions are recorded (one folder per session: tlog, "
        "estimates, events, parameters)")
    record_min_free_mb: float = _setting(
        500.0, "warn (strip, REST, console) when the disk holding the recording has less free "
        "space than this, MB (it warns too within 10 min of full at the current write rate); "
        "0: only the time left")
    publish_rate_hz: float = _setting(
        25.0, "live state snapshots per second (dashboard attitude and status, REST state)")
    estimate_rate_hz: float = _setting(
        10.0, "station estimates solved, plotted and recorded per second")
    action_timeout_s: float = _setting(
        1.0, "how long the station waits for the vehicle to confirm each step of an action")
    motor_delay_s: float = _setting(
        VEHICLE_ACTUATOR.delay_s, "the vehicle's delay from a reported motor command to its "
        "effect, s (zero-order hold plus any latency); the station's FTR compensates it. "
        "Left at its default: the simulated vehicle's half a 100 Hz tick for a vehicle that "
        "speaks the contract, none for another autopilot")
    motor_lag_s: float = _setting(
        VEHICLE_ACTUATOR.lag_s, "the motors' first-order time constant, s; the station's FTR "
        "compensates it. Left at its default: the simulated vehicle's 30 ms for a vehicle "
        "that speaks the contract, none for another autopilot")
    actuator_mode: str = _setting(
        "identify", "identify: the motors' lag and delay from the vehicle's data, once they "
        "determine them (motor_lag_s and motor_delay_s, if set, a prior); fixed: "
        "motor_lag_s and motor_delay_s as they are")
    signing_key: str = _setting(
        "", "MAVLink 2 signing secret, 64 hex characters; empty: signing off", secret=True)
    tls: str = _setting(
        "auto", "auto: a server bound beyond loopback (rest_host, dashboard_host) speaks "
        "https only and asks every request for a token (viewer to read, operator to act); "
        "on loopback as always. always: the same on loopback too (a machine others log in "
        "to). off: never; a server bound beyond loopback is then refused at start-up")
    tls_cert_file: str = _setting(
        "", "the operator's TLS certificate (PEM, chain leaf first) for the network; empty: "
        "a self-signed one made at the first start and kept in state_dir/tls")
    tls_key_file: str = _setting("", "the key of tls_cert_file (PEM; chmod 600)")
    state_dir: str = _setting(
        "", "where the station keeps what outlives a run (its TLS certificate, the cookie "
        "key, the users file); empty: $XDG_STATE_HOME/gcs, else ~/.local/state/gcs")
    users_file: str = _setting(
        "", "the people who may watch or act, with their roles and hashed tokens (gcs users "
        "add NAME); empty: state_dir/users.toml")

    def __post_init__(self) -> None:
        if not self.connect.split():
            raise SettingsError("connect must name at least one MAVLink connection")
        if self.vehicles:
            parse_vehicles(self.vehicles)
        if self.actuator_mode not in ("identify", "fixed"):
            raise SettingsError(f"actuator_mode must be identify or fixed, got "
                                f"{self.actuator_mode!r}")
        if self.frame not in ("plus", "x"):
            raise SettingsError(f"frame must be plus or x, got {self.frame!r}")
        for name in ("rest_port", "dashboard_port"):
            port = getattr(self, name)
            if not 0 <= port <= 65535:
                raise SettingsError(f"{name} must be a port number (0-65535), got {port}")
        for name in ("publish_rate_hz", "estimate_rate_hz", "action_timeout_s"):
            if not getattr(self, name) > 0:
                raise SettingsError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("motor_delay_s", "motor_lag_s"):
            if not 0 <= getattr(self, name) <= 1.0:
                raise SettingsError(f"{name} must be between 0 and 1 s, got "
                                    f"{getattr(self, name)}")
        if not 1.0 <= self.dashboard_scene_rate_hz <= 30.0:
            raise SettingsError(f"dashboard_scene_rate_hz must be 1-30, got "
                                f"{self.dashboard_scene_rate_hz}")
        if not self.record_min_free_mb >= 0:
            raise SettingsError(f"record_min_free_mb must be 0 or more, got "
                                f"{self.record_min_free_mb}")
        if self.estimate_rate_hz > self.publish_rate_hz:
            raise SettingsError("estimate_rate_hz must not exceed publish_rate_hz")
        if self.operator_token and len(self.operator_token) < 16:
            raise SettingsError("operator_token must be at least 16 characters")
        if self.operator_token and self.operator_token_file:
            raise SettingsError("give operator_token or operator_token_file, not both")
        if self.tls not in ("auto", "always", "off"):
            raise SettingsError(f"tls must be auto, always or off, got {self.tls!r}")
        if bool(self.tls_cert_file) != bool(self.tls_key_file):
            raise SettingsError("give both tls_cert_file and tls_key_file, or neither (the "
                                "station then makes a self-signed certificate)")
        for name in ("rest_host", "dashboard_host"):
            host = getattr(self, name)
            if self.tls == "off" and not is_loopback_host(host):
                raise SettingsError(
                    f"{name} {host} is beyond loopback and tls is off: the tokens and the "
                    "telemetry would cross the network in clear. Set tls = auto (https with "
                    "the operator's or a self-signed certificate), or bind 127.0.0.1 behind "
                    "a TLS proxy of your own")
        if self.signing_key:
            from gcs.contract.dialect import parse_signing_key  # pymavlink: when needed

            try:
                parse_signing_key(self.signing_key)
            except ValueError as exc:
                raise SettingsError(f"signing_key: {exc}") from None

    def serves_tls(self, host: str) -> bool:
        """Whether a server bound to ``host`` is served over TLS with a token on every
        request (``tls``): beyond loopback, or anywhere when ``tls`` is always."""
        return self.tls == "always" or (self.tls == "auto" and not is_loopback_host(host))

    def state_path(self) -> Path:
        """``state_dir``, or the user's state folder for the station."""
        if self.state_dir:
            return Path(self.state_dir).expanduser()
        base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
        return Path(base) / "gcs"

    def users_path(self) -> Path:
        """``users_file``, or ``users.toml`` in the state folder."""
        return (Path(self.users_file).expanduser() if self.users_file
                else self.state_path() / "users.toml")

    def actuator(self, origin: Mapping[str, str] | None = None) -> Actuator | None:
        """The actuator the operator configured (``motor_delay_s``, ``motor_lag_s``; a
        value left at its default is said to be the default), or None when neither was
        set: each vehicle then gets its own default (the contract's for ours, none for
        another autopilot). ``origin``: where each value came from (``load``); without
        it, a value is configured when it is not the default."""
        defaults = Settings()
        given = {name: (origin.get(name, "default") != "default" if origin is not None
                        else getattr(self, name) != getattr(defaults, name))
                 for name in ("motor_delay_s", "motor_lag_s")}
        if not any(given.values()):
            return None
        return Actuator(self.motor_delay_s, self.motor_lag_s,
                        "configured" if given["motor_delay_s"] else "default",
                        "configured" if given["motor_lag_s"] else "default")

    @property
    def connections(self) -> tuple[str, ...]:
        """Every MAVLink connection given, in order (the first: the single vehicle's)."""
        return tuple(self.connect.split())

    @property
    def vehicle_list(self) -> tuple[tuple[int, str | None], ...]:
        """The vehicles named (``parse_vehicles``); empty: the first heard is served."""
        return parse_vehicles(self.vehicles)

    @property
    def signing_key_bytes(self) -> bytes | None:
        if not self.signing_key:
            return None
        from gcs.contract.dialect import parse_signing_key

        return parse_signing_key(self.signing_key)

    def read_operator_token(self) -> str:
        """The operator token: ``operator_token``, else the contents of
        ``operator_token_file`` (stripped), else "" (the station makes one).
        SettingsError for a file that cannot be read or holds a short token."""
        if not self.operator_token_file:
            return self.operator_token
        path = Path(self.operator_token_file).expanduser()
        try:
            token = path.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise SettingsError(f"operator_token_file {path}: cannot read it "
                                f"({type(exc).__name__})") from None
        if len(token) < 16:
            raise SettingsError(f"operator_token_file {path}: the token must be at least "
                                "16 characters")
        return token


_KINDS = {"str": str, "int": int, "float": float}
SETTINGS: tuple[Setting, ...] = tuple(
    Setting(f.name, f.default, _KINDS[f.type], f.metadata["help"], f.metadata["secret"],
            f.metadata["repeated"], f.metadata["flag"])
    for f in fields(Settings))
_BY_NAME = {s.name: s for s in SETTINGS}


def _convert(setting: Setting, value: object, where: str) -> object:
    if setting.repeated and isinstance(value, list):  # a TOML list, repeated flags
        if not all(isinstance(v, str | int) and not isinstance(v, bool) for v in value):
            raise SettingsError(f"{where}: {setting.name} must be a list of strings, "
                                f"got {value!r}")
        value = " ".join(str(v).strip() for v in value)
    try:
        if setting.kind is int and isinstance(value, bool):
            raise ValueError
        if setting.kind in (int, float) and isinstance(value, str):
            value = value.strip()
        return setting.kind(value)
    except (TypeError, ValueError):
        raise SettingsError(f"{where}: {setting.name} must be {setting.kind.__name__}, "
                            f"got {value!r}") from None


def add_arguments(parser: argparse.ArgumentParser, names: tuple[str, ...] | None = None,
                  ) -> None:
    """``--config`` and one flag per setting (default None: 'not given')."""
    parser.add_argument("--config", type=Path, default=None,
                        help=f"settings file (TOML; default ${ENV_PREFIX}CONFIG or ./gcs.toml)")
    for s in SETTINGS:
        if names is None or s.name in names:
            again = "; given once per value" if s.repeated else ""
            parser.add_argument(s.option, dest=s.name, default=None,
                                metavar=(s.flag or s.name).upper(),
                                action="append" if s.repeated else "store",
                                help=f"{s.help} (default {s.default!r}; env "
                                     f"{ENV_PREFIX}{s.name.upper()}{again})")


def load(args: argparse.Namespace | None = None,
         environ: Mapping[str, str] | None = None) -> tuple[Settings, dict[str, str]]:
    """The settings and, per name, where its value came from."""
    environ = os.environ if environ is None else environ
    values: dict[str, object] = {}
    origin = {s.name: "default" for s in SETTINGS}
    config = getattr(args, "config", None) if args is not None else None
    path = Path(config) if config else (
        Path(environ[ENV_PREFIX + "CONFIG"]) if environ.get(ENV_PREFIX + "CONFIG")
        else DEFAULT_FILE if DEFAULT_FILE.is_file() else None)
    if path is not None:
        for name, value in _read_file(path).items():
            values[name] = _convert(_BY_NAME[name], value, str(path))
            origin[name] = str(path)
    for s in SETTINGS:
        key = ENV_PREFIX + s.name.upper()
        if key in environ:
            values[s.name] = _convert(s, environ[key], key)
            origin[s.name] = key
    if args is not None:
        for s in SETTINGS:
            given = getattr(args, s.name, None)
            if given is not None:
                values[s.name] = _convert(s, given, s.option)
                origin[s.name] = "command line"
    return replace(Settings(), **values), origin


def _read_file(path: Path) -> dict[str, object]:
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SettingsError(f"{path}: no such settings file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SettingsError(f"{path}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - set(_BY_NAME))
    if unknown:
        raise SettingsError(f"{path}: unknown settings {', '.join(unknown)} "
                            f"(known: {', '.join(_BY_NAME)})")
    return data


def secret_warnings(settings: Settings, origin: dict[str, str]) -> list[str]:
    """What an operator should hear about where the secrets came from: a token or key on
    the command line (every user sees it in the process list), a token file or a
    settings file holding secrets that others can read."""
    out = []
    for s in SETTINGS:
        if s.secret and getattr(settings, s.name) and origin.get(s.name) == "command line":
            flag = s.option
            better = ("operator_token_file or " if s.name == "operator_token" else "")
            out.append(f"{flag} on the command line is visible to every user of this "
                       f"machine (ps); use {better}{ENV_PREFIX}{s.name.upper()}")
    readable = []
    if settings.operator_token_file:
        readable.append(("operator_token_file", Path(settings.operator_token_file).expanduser()))
    for s in SETTINGS:
        where = origin.get(s.name, "default")
        if s.secret and getattr(settings, s.name) and where not in (
                "default", "command line") and not where.startswith(ENV_PREFIX):
            readable.append((f"the settings file holding {s.name}", Path(where)))
    for what, path in dict.fromkeys(readable):
        try:
            mode = path.stat().st_mode
        except OSError:
            continue
        if mode & (stat.S_IRGRP | stat.S_IROTH):
            out.append(f"{what} {path} is readable by other users (mode "
                       f"{stat.S_IMODE(mode):03o}): chmod 600 {path}")
    return out


def describe(settings: Settings, origin: dict[str, str]) -> str:
    """Every setting, its value (secrets masked), its origin and its meaning."""
    lines = []
    for s in SETTINGS:
        value = getattr(settings, s.name)
        shown = ("(set)" if value else "(empty)") if s.secret else repr(value)
        lines.append(f"{s.name:<19} {shown:<26} [{origin[s.name]}]  {s.help}")
    return "\n".join(lines)


def example_toml() -> str:
    """A complete settings file with the defaults, each setting commented."""
    out = ["# gcs station settings (every key optional; see `gcs settings`)", ""]
    for s in SETTINGS:
        out.append(f"# {s.help}")
        out.append(f"# env {ENV_PREFIX}{s.name.upper()}, flag {s.option}"
                   + (" (once per value; in this file, a list of strings)" if s.repeated else ""))
        value = s.default
        literal = f'"{value}"' if isinstance(value, str) else repr(value)
        out.append(f"{s.name} = {literal}")
        out.append("")
    return "\n".join(out)

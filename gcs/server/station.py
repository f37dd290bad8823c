"""The whole station: MAVLink connections, one session per vehicle served, REST API and
dashboard, started and stopped together (``gcs serve``; ``gcs demo`` adds the simulated
vehicle).

Each connection given (``connect``) is one ``Transport``; the vehicles served on them
are the ``Roster``'s (``gcs.server.roster``: the first heard, as for a single vehicle,
or those the settings list, and any an operator accepts). ``link`` and ``session`` are
the primary vehicle's: the one a dashboard tab shows first and the REST routes without a
vehicle mean. The REST API serves every vehicle (``/api/vehicles/{sysid}/...``); the
dashboard shows them all at a glance and each tab the vehicle it picked
(``gcs.ui.dashboard``). Each vehicle has its own test cards (``card_services``, a
``CardService`` each, made when the roster serves it; ``cards`` is the primary's).

Each station run records into its own folder under ``record_dir`` (named by its UTC
start time): the primary's session, and each other vehicle's in ``vehicle-<sysid>/``
inside it. The operator token comes from the settings (``operator_token``, its file or
the environment); without one a fresh token is made for this run and shown once to
whoever started the station. The REST API and the dashboard share one wrong-token
lockout (``gcs.server.http_guard.FailureLimiter``). The test cards' default is the card
shipped as ``card`` (``gcs demo``: ``demo.toml``, for its vehicle that allows fault
injection), else the default card. Its recorded sessions are listed, compared and
trended on the sessions page (``gcs.campaign``) under ``/campaign/`` of the REST
port. ``say`` (the console's print, for ``gcs serve``) hears
the session's notices as they come: ``12:03:10 link lost: no vehicle heartbeat for
3 s``, ``12:03:12 serial device /dev/ttyUSB0 reopened after 2.1 s``, ``12:04:40 not
recording: disk full (0.0 MB free) ...``.

Serving the network (``tls``: a server bound beyond loopback, or ``always``): that
server listens on 127.0.0.1 on a free port and a TLS front (``gcs.server.front``) serves
its address, with the operator's certificate or the station's self-signed one
(``gcs.server.tls``, in ``state_dir``); ``tls_identity`` says which and its fingerprint.
Every token the station accepts is in ``credentials`` (``gcs.server.users``): the
operator token, a viewer token made for the run when serving the network
(``viewer_token``), and the people of the users file.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path

from gcs.server.app import bound_address, create_app, serve
from gcs.server.app import stop as stop_rest
from gcs.server.auth import new_token
from gcs.server.front import BrowserAdmission, TlsFront, cookie_key
from gcs.server.roster import Roster
from gcs.server.session import StationSession
from gcs.server.state import Notice, clock_text
from gcs.server.tls import TlsIdentity, station_identity
from gcs.server.users import Credentials
from gcs.settings import Settings
from gcs.telemetry.link import Link, Transport


class Station:
    """``Station(settings).start()``; ``urls()``; ``stop()`` (idempotent)."""

    def __init__(self, settings: Settings, dashboard: bool = True,
                 origin: Mapping[str, str] | None = None,
                 say: Callable[[str], None] | None = None, card: str | None = None) -> None:
        self.settings = settings
        self.origin = origin  # where each setting came from (``gcs.settings.load``)
        self._card = card  # a card shipped with the station (gcs.card.card), else the default
        self._say = say
        given = settings.read_operator_token()
        self.token = given or new_token()
        self.token_generated = not given
        self._with_dashboard = dashboard
        self.transports: list[Transport] = []
        self.roster: Roster | None = None
        self.link: Link | None = None  # the primary vehicle's
        self.session: StationSession | None = None  # the primary vehicle's
        self.cards = None  # the primary's test cards (gcs.card.service.CardService)
        self.card_services = None  # every vehicle's (gcs.card.service.VehicleCards)
        self.dashboard = None
        self._rest = None
        self._fronts: dict[str, TlsFront] = {}
        self.tls_identity: TlsIdentity | None = None
        self.credentials: Credentials | None = None
        self.viewer_token: str | None = None
        self.record_dir: Path | None = None
        self._stopped = threading.Event()

    def _network(self) -> list[tuple[str, str, int]]:
        """(server, host, port) of each server this station serves over TLS."""
        s = self.settings
        wanted = [("rest", s.rest_host, s.rest_port)]
        if self._with_dashboard:
            wanted.append(("dashboard", s.dashboard_host, s.dashboard_port))
        return [w for w in wanted if s.serves_tls(w[1])]

    def _prepare_tls(self) -> None:
        """The credentials, and the certificate when serving the network (before the
        link opens: a bad certificate or users file is refused with nothing started)."""
        s = self.settings
        network = self._network()
        if network:
            self.viewer_token = new_token()
            self.tls_identity = station_identity(s.state_path(), [h for _, h, _ in network],
                                                 s.tls_cert_file, s.tls_key_file)
        self.credentials = Credentials(self.token, self.viewer_token, s.users_path())

    def _front(self, name: str, target_port: int, admit=None) -> TlsFront:
        s = self.settings
        host, port = ((s.rest_host, s.rest_port) if name == "rest"
                      else (s.dashboard_host, s.dashboard_port))
        front = TlsFront(host, port, target_port, self.tls_identity.context(), admit=admit,
                         name=name).start()
        self._fronts[name] = front
        return front

    def start(self) -> Station:
        s = self.settings
        self._prepare_tls()
        network = {name for name, _, _ in self._network()}
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self.record_dir = Path(s.record_dir) / stamp
        try:
            from gcs.card.card import DEFAULT_CARD
            from gcs.card.rest import card_routes
            from gcs.card.service import VehicleCards
            from gcs.server.http_guard import FailureLimiter

            # before the roster: each vehicle's cards are made with its session
            self.card_services = VehicleCards(shipped=self._card or DEFAULT_CARD)
            for connection in s.connections:
                self.transports.append(
                    Transport(connection, signing_key=s.signing_key_bytes).start())
            self.roster = Roster(self.transports, self._make_session,
                                 vehicles=s.vehicle_list, record_dir=self.record_dir,
                                 say=self._say).start()
            primary = self.roster.primary
            self.link, self.session = primary.link, primary.session
            self.cards = self.card_services.of(self.session)
            # one wrong-token lockout for the REST API and the dashboard
            self.limiter = FailureLimiter()
            app = create_app(self.session, self.token, hosts=(s.rest_host,),
                             limiter=self.limiter,
                             vehicle_routes=(card_routes(self.card_services),),
                             credentials=self.credentials, roster=self.roster)
            if "rest" not in network:
                from gcs.campaign.web import mount as mount_campaign

                # the sessions page of record_dir under /campaign/, beside the REST API;
                # on loopback only: its guards know the operator token, not the roles of
                # the network's TLS front (there, `gcs campaign` on the laptop serves it)
                app = mount_campaign(app, s.record_dir, self.token, hosts=(s.rest_host,),
                                     limiter=self.limiter, busy=lambda: (self.record_dir,))
            if "rest" in network:
                self._rest = serve(app, "127.0.0.1", 0)
                self._front("rest", bound_address(self._rest[0])[1])
            else:
                self._rest = serve(app, s.rest_host, s.rest_port)
            if self._with_dashboard:
                from gcs.ui.dashboard import Dashboard

                behind = "dashboard" in network
                self.dashboard = Dashboard(
                    self.session, self.token,
                    host="127.0.0.1" if behind else s.dashboard_host,
                    port=0 if behind else s.dashboard_port,
                    scene_rate_hz=s.dashboard_scene_rate_hz, cards=self.card_services,
                    limiter=self.limiter, credentials=self.credentials,
                    roster=self.roster)
                self.dashboard.start()
                if behind:
                    admission = BrowserAdmission(
                        self.credentials, self.limiter,
                        cookie_key(s.state_path() / "cookie.key"),
                        on_wrong_token=self._wrong_dashboard_token)
                    self._front("dashboard", self.dashboard.server.get_port(), admission)
        except BaseException:
            self.stop()
            raise
        return self

    def _wrong_dashboard_token(self, address: str, what: str, lock_s: float) -> None:
        if self.session is not None:
            locked = f"; address locked out for {lock_s:.0f} s" if lock_s else ""
            self.session.note_operator(f"dashboard:{address}", "operator token",
                                       f"wrong token ({what}){locked}", {"request": what})

    def _make_session(self, link: Link, record_dir: Path | None, name: str | None,
                      primary: bool) -> StationSession:
        """A started session for one vehicle, with the station's settings. Its notices
        on the console name the vehicle, but for a single one elected as always."""
        s = self.settings
        session = StationSession(
            link, frame=s.frame, record_dir=record_dir,
            publish_rate_hz=s.publish_rate_hz, estimate_rate_hz=s.estimate_rate_hz,
            action_timeout_s=s.action_timeout_s, actuator=s.actuator(self.origin),
            actuator_mode=s.actuator_mode, record_min_free_mb=s.record_min_free_mb,
            vehicle_name=name)
        if self._say is not None:
            named = not primary or bool(s.vehicles)
            session.subscribe_notices(lambda notice: self._tell(
                notice, session.identity() if named else None))
        session.start()
        try:
            self.card_services.add(session)  # its own test cards, from now on
        except BaseException:
            session.stop()
            raise
        return session

    def _tell(self, notice: Notice, vehicle: dict | None = None) -> None:
        who = ""
        if vehicle is not None:
            who = f"vehicle {vehicle['sysid']}" + (
                f" ({vehicle['name']})" if vehicle["name"] else "") + ": "
        self._say(f"{clock_text(notice.wall_time_s)} {who}{notice.text}")

    def urls(self) -> dict[str, str]:
        out = {}
        if "rest" in self._fronts:
            base = self._fronts["rest"].url()
            out["rest"], out["docs"] = f"{base}/api/state", f"{base}/docs"
        elif self._rest is not None:
            host, port = bound_address(self._rest[0])
            out["rest"] = f"http://{host}:{port}/api/state"
            out["docs"] = f"http://{host}:{port}/docs"
            out["sessions"] = f"http://{host}:{port}/campaign/"
        if "dashboard" in self._fronts:
            out["dashboard"] = self._fronts["dashboard"].url() + "/"
        elif self.dashboard is not None:
            out["dashboard"] = self.dashboard.url
        return out

    def wait(self, duration_s: float | None = None) -> None:
        """Block until ``stop()``, ``request_stop()`` or ``duration_s`` (Ctrl-C raises
        KeyboardInterrupt)."""
        self._stopped.wait(duration_s)

    def request_stop(self) -> None:
        """End ``wait`` (safe from a signal handler); the caller then calls ``stop``."""
        self._stopped.set()

    def stop(self, reason: str = "stopped") -> None:
        self._stopped.set()
        for front in self._fronts.values():
            front.stop()
        self._fronts = {}
        if self.dashboard is not None:
            self.dashboard.stop()
            self.dashboard = None
        if self._rest is not None:
            stop_rest(*self._rest)
            self._rest = None
        if self.card_services is not None:
            self.card_services.close()
            self.card_services = self.cards = None
        if self.roster is not None:
            self.roster.stop(reason)
            self.roster = None
        self.session = self.link = None
        for transport in self.transports:
            transport.stop()
        self.transports = []

    def __enter__(self) -> Station:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

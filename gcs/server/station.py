"""The whole station for one vehicle: MAVLink link, session, REST API and dashboard,
started and stopped together (``gcs serve``; ``gcs demo`` adds the simulated vehicle).

Each session records into its own folder under ``record_dir`` (named by its UTC start
time). The operator token comes from the settings (``operator_token``, its file or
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
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path

from gcs.server.app import bound_address, create_app, serve
from gcs.server.app import stop as stop_rest
from gcs.server.auth import new_token
from gcs.server.session import StationSession
from gcs.server.state import Notice, clock_text
from gcs.settings import Settings
from gcs.telemetry.link import Link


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
        self.link: Link | None = None
        self.session: StationSession | None = None
        self.cards = None  # the test cards (gcs.card.service.CardService)
        self.dashboard = None
        self._rest = None
        self.record_dir: Path | None = None
        self._stopped = threading.Event()

    def start(self) -> Station:
        s = self.settings
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self.record_dir = Path(s.record_dir) / stamp
        self.link = Link(s.connect, signing_key=s.signing_key_bytes).start()
        try:
            self.session = StationSession(
                self.link, frame=s.frame, record_dir=self.record_dir,
                publish_rate_hz=s.publish_rate_hz, estimate_rate_hz=s.estimate_rate_hz,
                action_timeout_s=s.action_timeout_s, actuator=s.actuator(self.origin),
                actuator_mode=s.actuator_mode,
                record_min_free_mb=s.record_min_free_mb,
            )
            if self._say is not None:
                self.session.subscribe_notices(self._tell)
            self.session.start()
            from gcs.card.card import DEFAULT_CARD, load_card
            from gcs.card.rest import card_routes
            from gcs.card.service import CardService
            from gcs.server.http_guard import FailureLimiter

            default_card = load_card(model_terms=tuple(self.session.model.parameter_names),
                                     shipped=self._card or DEFAULT_CARD)
            self.cards = CardService(self.session, default_card=default_card)
            # one wrong-token lockout for the REST API and the dashboard
            self.limiter = FailureLimiter()
            app = create_app(self.session, self.token, hosts=(s.rest_host,),
                             limiter=self.limiter, extensions=(card_routes(self.cards),))
            from gcs.campaign.web import mount as mount_campaign

            # the sessions page of record_dir under /campaign/, beside the REST API
            self._rest = serve(mount_campaign(app, s.record_dir, self.token, hosts=(s.rest_host,),
                                              limiter=self.limiter,
                                              busy=lambda: (self.record_dir,)),
                               s.rest_host, s.rest_port)
            if self._with_dashboard:
                from gcs.ui.dashboard import Dashboard

                self.dashboard = Dashboard(self.session, self.token, host=s.dashboard_host,
                                           port=s.dashboard_port, cards=self.cards,
                                           limiter=self.limiter)
                self.dashboard.start()
        except BaseException:
            self.stop()
            raise
        return self

    def _tell(self, notice: Notice) -> None:
        self._say(f"{clock_text(notice.wall_time_s)} {notice.text}")

    def urls(self) -> dict[str, str]:
        out = {}
        if self._rest is not None:
            host, port = bound_address(self._rest[0])
            out["rest"] = f"http://{host}:{port}/api/state"
            out["docs"] = f"http://{host}:{port}/docs"
            out["sessions"] = f"http://{host}:{port}/campaign/"
        if self.dashboard is not None:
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
        if self.dashboard is not None:
            self.dashboard.stop()
            self.dashboard = None
        if self._rest is not None:
            stop_rest(*self._rest)
            self._rest = None
        if self.cards is not None:
            self.cards.close()
            self.cards = None
        if self.session is not None:
            self.session.stop(reason)
            self.session = None
        if self.link is not None:
            self.link.stop()
            self.link = None

    def __enter__(self) -> Station:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

"""The operator's dashboard (viser): the panels of ``gcs.ui`` assembled, and the thread
that feeds them the session's snapshots.

Every panel reads the same immutable ``Snapshot`` (``gcs.server.state``) and owns its
widgets (STYLE 13):

- ``status``: the status strip and banners (link up / degraded / lost by a stated rule,
  vehicle armed and mode, its reboot, excitation, adaptive, fault, the pushed model,
  alarms, signing, recording); a notice for this tab's operator (their pushed model
  replaced by another's) pops up as a notification;
- ``controls``: token gate, toggles showing the vehicle's state, hold-to-confirm;
- ``alarms``: the change events with their life, and acknowledgement;
- ``plots``: per axis the estimates with ±2σ bands and the flown model, and a readout;
- ``scene``: the 3D attitude view, one per tab (its vehicle), marked when not live;
- ``export``: the session archive as a download;
- ``card``: the test card (with the cards, ``gcs.card.service``): step, criterion,
  countdown, confirm.

Layout (per tab, chosen from the size of its window when it connects): the control
panel (status, operator, alarms, export) docks on the right; on a window at least
``WIDE_PX`` wide the estimates get their own column on the left, so a laptop (1280 x
720) shows the three plots without scrolling; a narrower window (a tablet, 820 x
1180) stacks the estimates under the control panel. Docked panels inset the 3D view,
so the vehicle stays centred in what is left, and each docked column can be
collapsed to a strip from its header. viser's share button is switched off
(``configure_theme(show_share_button=False)``); its "configuration & diagnostics"
menu (server URL, dev settings, scene tree) has no switch in viser 1.1, so a
page-wide style hides its header button; the same element keeps the status strip on
screen while the panel scrolls and gives viser's text inputs the ids their labels
name (``gcs.ui.page``).

Several vehicles (with the station's ``Roster``, ``gcs.server.roster``): each vehicle
served has its own feed (``VehicleFeed``: its latest snapshot, link assessment, flown
model, announced events). Each tab looks at one vehicle at a time, the primary when it
connects: its status strip, operator controls, test card, alarms, export, plots,
readouts and 3D view follow that vehicle's session (each vehicle flies its own card); a
"Vehicle" selector turns the tab to another, and a fleet strip (``gcs.ui.fleet``) shows
every served vehicle at a glance (id, name, link, health, usable verdicts) and those
waiting for an operator to accept them. Both stay hidden while the station serves one
vehicle and none waits, so a single vehicle's dashboard is as it always was. Every
action names the tab's vehicle and a confirm offered for one vehicle is refused once the
tab looks at another (``gcs.ui.controls``). The 3D view is the tab's own (viser's
per-client scene, ``gcs.ui.scene``): turned to another vehicle, it shows that vehicle's
attitude, rotors and failed motors at once.

Serving the network, the dashboard stays on 127.0.0.1 (``start`` refuses an address
beyond loopback: viser has no TLS) behind the station's TLS front, which admits a
browser by its token, then its cookie (``gcs.server.front.BrowserAdmission``); each
tab learns who and where it is from its connection (``gcs.ui.origin.current_peer``)
and is named after them on the operator log (``tab_who``).

Threads: ``StationSession`` calls ``_on_snapshot`` on its publisher thread; it only
stores the latest snapshot and wakes the update thread. That thread pushes the newest
snapshot's status strip at most at ``status_rate_hz`` (8/s) and, per vehicle, its tabs'
3D views at most at ``scene_rate_hz`` (4/s; only what changed, ``gcs.ui.scene``), and
runs the confirm countdowns; a second thread pushes the plots, readouts and alarms at
``plot_rate_hz`` (2/s). A tab without the operator token entered, an observer's, gets
its plots at ``observer_plot_rate_hz`` (1/s) and its strip at ``observer_status_rate_hz``
(4/s) (``due_tabs``): the plot arrays are cast, copied and serialized once per tab, and
an observer following a test needs no more. Repeated updates collapse to the latest
(STYLE 8). The rates are
set for a browser drawing WebGL in software on two shared cores (measured with
``bench/dashboard.py``): each 3D frame costs it most, and viser's page delays a message
that follows the previous one by less than 100 ms to pace them, so a strip every 125 ms
reaches the screen soonest. With a GPU the 3D view can go faster (``scene_rate_hz``,
the station's ``dashboard_scene_rate_hz``); on a browser drawing in software each 3D
update opens viser's 250 ms window of continuous frames, so at 4 a second that browser
renders all the time (measured: about three quarters of a core in its GPU process).
viser runs GUI callbacks in its thread pool; session calls (which wait for the vehicle)
are made there, outside any dashboard lock. Memory stays flat: plots are a bounded
window of the session's bounded history.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

from gcs.estimator.model import RegressionModel, model_for
from gcs.server.http_guard import client_key
from gcs.server.users import Person
from gcs.settings import is_loopback_host
from gcs.ui import format as fmt
from gcs.ui import origin
from gcs.ui import status as status_mod
from gcs.ui.alarms import AlarmPanel, alarm_rows, alarms_html, is_alarm, watch_notes
from gcs.ui.controls import HoldToConfirm, OperatorControls, TokenGate, on_client_value
from gcs.ui.export import ExportPanel
from gcs.ui.fleet import fleet_html
from gcs.ui.page import PAGE_HTML
from gcs.ui.plots import (
    FlownModel,
    PlotsPanel,
    UnusedEstimates,
    plot_data,
    readout_html,
    unused_reason,
)
from gcs.ui.scene import SceneView
from gcs.ui.status import LinkAssessor, StatusPanel, status_view, stopped_html

WIDE_PX = 1100
NOTIFICATIONS = {"ok": ("Done", "green", 6.0), "refused": ("Refused", "red", 6.0),
                 "timeout": ("Timed out", "orange", 8.0), "alarm": ("Alarm", "red", 20.0),
                 "info": ("Information", "blue", 10.0)}
"""A pop-up's title, colour and seconds shown, by kind: an action's outcome (done,
refused, timed out), a new change alarm, information (a motor's recovery)."""


CARD_RATE_HZ = 4.0  # the card panels' refresh in the live loop (besides the plots' 2/s)


def due_tabs(views: list[ClientView], stamp: str, gap_s: float,
             now: float) -> list[ClientView]:
    """Of ``views``, the tabs to serve now: every tab whose operator token is entered,
    and an observer's once ``gap_s`` has passed since the time in its ``stamp``
    attribute; the tabs returned get ``now`` there. The observers' slower pace is what
    lets twenty of them watch without slowing the operator's own page (module
    docstring)."""
    due = [v for v in views if v.controls.unlocked or now - getattr(v, stamp) >= gap_s]
    for v in due:
        setattr(v, stamp, now)
    return due


def operator_first(views: list[ClientView]) -> list[ClientView]:
    """``views`` with the tabs whose operator token is entered first, so what the
    operator watches is queued before the observers' tabs (sorted is stable: the rest
    keep the order they connected in)."""
    return sorted(views, key=lambda view: not view.controls.unlocked)


@dataclass(frozen=True)
class Layout:
    """Where a tab's panels go: ``wide`` (estimates in a left column of
    ``plots_width_px``) or ``stacked`` (estimates under the control panel)."""

    name: str
    control_width_px: int
    plots_width_px: int | None
    plot_height_px: int


def choose_layout(width_px: int, height_px: int) -> Layout:
    """The layout for a window of ``width_px`` x ``height_px`` (0: unknown, wide)."""
    if width_px <= 0 or width_px >= WIDE_PX:
        w = width_px if width_px > 0 else 1280
        plots = int(min(520, max(400, 0.34 * w)))
        height = 128 if 0 < height_px < 800 else 170
        return Layout("wide", 340, plots, height)
    control = int(min(460, max(360, 0.5 * width_px)))
    return Layout("stacked", control, None, 150)


def tab_who(client_id: int, person: Person | None = None, address: str | None = None) -> str:
    """A tab's name on the operator log: ``dashboard:<tab>`` on loopback with the
    operator token; ``dashboard:<name>@<address>#<tab>`` for a person (a users file's
    name, else the role) or from the network (the address the TLS front saw)."""
    if address is None and (person is None or person.name is None):
        return f"dashboard:{client_id}"
    name = person.label if person is not None else "unknown"
    return f"dashboard:{name}{'' if address is None else '@' + address}#{client_id}"


class VehicleFeed:
    """What the dashboard keeps of one vehicle's session: its latest snapshot and what is
    derived from the run of them (link assessment, flown model, unused estimates, the
    events already popped up, the last status strip)."""

    def __init__(self, session: Any, served: Any, model: RegressionModel,
                 plot_window_s: float) -> None:
        self.session = session
        self.served = served  # the roster's ServedVehicle (None: a lone session)
        self.latest: Any = None
        self.assessor = LinkAssessor()
        self.flown = FlownModel()
        self.motor_terms = tuple(p for a in model.axes for p in a.motor_parameters)
        self.unused = UnusedEstimates(plot_window_s + 5.0)
        self.announced: set[int] | None = None
        self.last_status: status_mod.StatusView | None = None
        self.frozen: str | None = None  # why its last snapshot is not live (None: live)
        self.unsubscribe: Callable[[], None] | None = None
        self.fresh = False  # a snapshot arrived that is not shown yet
        self.shown: Any = None
        self.status_at = self.scene_at = -1e9

    @property
    def primary(self) -> bool:
        return self.served is None or bool(self.served.primary)

    def label(self) -> str:
        """``vehicle 2 (bravo)``: how the selector and the fleet strip name it."""
        if self.served is not None:
            return self.served.label()
        return fmt.vehicle_words(self.session) or "vehicle"


class ClientView:
    """One browser tab: its panels, laid out for its window, looking at one vehicle
    (``feed``)."""

    def __init__(self, dashboard: Dashboard, client: Any, peer: Any = None,
                 feed: VehicleFeed | None = None) -> None:
        self.dashboard = dashboard
        self.feed = feed
        self.client = client
        self.client_id = client.client_id
        self.status_at = self.plots_at = -1e9  # monotonic time of its last strip, plots
        camera = getattr(client, "camera", None)
        self.layout = choose_layout(int(getattr(camera, "image_width", 0) or 0),
                                    int(getattr(camera, "image_height", 0) or 0))
        gui = client.gui
        session = feed.session if feed is not None else dashboard.session
        # through the TLS front (gcs.server.peers.Peer): who, from where; None: loopback
        address = None if peer is None else peer.address
        tab_person = None if peer is None else peer.person
        who = tab_who(client.client_id, tab_person, address)

        def notify(text: str, kind: str) -> None:
            title, color, seconds = NOTIFICATIONS.get(kind, NOTIFICATIONS["info"])
            try:
                client.add_notification(title, text, auto_close_seconds=seconds, color=color)
            except Exception:
                pass  # the tab left

        self.notify = notify
        self._told: set | None = None  # the notices this tab has seen (None: none yet)
        self.status = StatusPanel(gui, order=0.0)
        self.fleet = self.picker = None
        self._picks: dict[str, VehicleFeed] = {}
        self._set_pick: str | None = None  # the selector's value as the dashboard set it
        if dashboard.roster is not None:  # hidden until a second vehicle is served or waits
            self.fleet = gui.add_html("", order=0.5, visible=False)
            self.picker = gui.add_dropdown("Vehicle", ("-",), initial_value="-", order=0.6,
                                           visible=False)
            on_client_value(self.picker, self._picked)
        self.controls = OperatorControls(
            gui, session, who, dashboard.gate, clock=dashboard.clock,
            confirm=HoldToConfirm(dashboard.confirm_arm_s, dashboard.confirm_window_s),
            notify=notify, order=1.0,
            gate_key=None if address is None else client_key(address),
            who_for=lambda person: tab_who(client.client_id, person, address),
            viewer=tab_person)
        self.alarms = AlarmPanel(gui, session, self.controls.acting_as,
                                 self.controls.report, order=5.0)
        self.export = ExportPanel(
            gui, session,
            lambda name, content: client.send_file_download(name, content,
                                                            save_immediately=True),
            self.controls.acting_as, self.controls.report, order=6.0)
        self.card = None
        if dashboard.cards is not None:
            from gcs.ui.card import CardPanel

            self.card = CardPanel(
                gui, dashboard.cards.of(session), self.controls.acting_as,
                self.controls.report,
                confirm=HoldToConfirm(dashboard.confirm_arm_s, dashboard.confirm_window_s),
                clock=dashboard.clock, order=1.5,
                vehicle=lambda: (self.controls.vehicle_words() if self.controls.several
                                 else None))
        self.estimates = gui.add_panel(order=2.0)
        with self.estimates.add_tab("Estimates"):
            self.plots = PlotsPanel(gui, dashboard.model, dashboard.plot_window_s,
                                    dashboard.max_plot_points, self.layout.plot_height_px)
        self.scene = SceneView(client.scene, dashboard.model.frame)  # this tab's own
        self.scene.follow(feed)
        if self.layout.name == "stacked" and camera is not None:  # a narrow view: back off
            SceneView.aim(camera, 2.0)
        main = gui.main_panel
        main.dock_right()
        main.set_width(self.layout.control_width_px)
        if self.layout.plots_width_px is not None:
            self.estimates.dock_left()
            self.estimates.set_width(self.layout.plots_width_px)
        else:
            self.estimates.dock_below(main)

    # -- which vehicle ---------------------------------------------------------------
    def show_fleet(self, html: str, feeds: list[VehicleFeed], several: bool) -> None:
        """The fleet strip and the selector's choices (``several``: shown at all)."""
        if self.fleet is None or self.picker is None:
            return
        if self.fleet.content != html:
            self.fleet.content = html
        picks = {feed.label(): feed for feed in feeds}
        if set(picks) != set(self._picks):
            self._picks = picks
            self.picker.options = tuple(picks)
            self._set_pick = None  # new choices: viser may have moved the value
        current = next((label for label, feed in picks.items() if feed is self.feed), None)
        # Set only when the tab's vehicle changed here, never because the selector holds
        # another value: that is the operator's pick, still on its way to _picked.
        if current is not None and current != self._set_pick:
            self.picker.value = current
            self._set_pick = current
        show_picker = several and len(picks) > 1
        if self.picker.visible != show_picker:
            self.picker.visible = show_picker
        if self.fleet.visible != several:
            self.fleet.visible = several
        self.controls.several = len(picks) > 1

    def _picked(self, event: Any, value: Any = None) -> None:
        """The operator's pick; ``value``: what the client sent (``on_client_value``)."""
        if getattr(event, "client", None) is None:
            return  # the dashboard set it
        feed = self._picks.get(str(self.picker.value if value is None else value))
        if feed is not None and feed is not self.feed:
            self.dashboard.watch(self, feed)

    def follow(self, feed: VehicleFeed) -> None:
        """Look at ``feed``'s vehicle: the panels act on its session from now on."""
        self.feed = feed
        self.scene.follow(feed)
        self.controls.follow(feed.session)
        self.alarms.follow(feed.session)
        self.export.session = feed.session
        if self.card is not None:
            self.card.follow(self.dashboard.cards.of(feed.session))

    @property
    def who(self) -> str:
        """Who this tab acts as: its operator log name (``tab_who``)."""
        return self.controls.who

    def tell(self, notices: tuple) -> None:
        """Pop up, once, each notice addressed to this tab's operator (``Notice.to``):
        their pushed model replaced. Those before the tab connected are not shown."""
        if self._told is None:
            self._told = set(notices)
            return
        for notice in notices:
            if notice not in self._told:
                self._told.add(notice)
                if notice.to == self.who:
                    self.notify(notice.text, False)
        self._told &= set(notices)  # bounded: the session keeps the last few


class Dashboard:
    """The viser dashboard of one ``StationSession`` (see the module docstring).

    ``start()`` serves it on ``host:port`` (127.0.0.1 by default; port 0 picks a free
    one; viser moves on to the next free port if ``port`` is taken) and returns self;
    ``url`` is where to point a browser; ``stop()`` tells every tab the station stopped,
    then ends it.
    """

    def __init__(self, session: Any, operator_token: str, host: str = "127.0.0.1",
                 port: int = 8080, *, plot_rate_hz: float = 2.0, status_rate_hz: float = 8.0,
                 scene_rate_hz: float = 4.0, observer_plot_rate_hz: float = 1.0,
                 observer_status_rate_hz: float = 4.0, plot_window_s: float = 60.0,
                 max_plot_points: int = 120,
                 confirm_arm_s: float = 3.0, confirm_window_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, verbose: bool = False,
                 cards: Any = None, limiter: Any = None, credentials: Any = None,
                 roster: Any = None) -> None:
        if not (0 < plot_rate_hz <= 10):
            raise ValueError("plot_rate_hz must be in (0, 10]")
        if not (0 < scene_rate_hz <= 60 and 0 < status_rate_hz <= 60):
            raise ValueError("scene_rate_hz and status_rate_hz must be in (0, 60]")
        if not (0 < observer_plot_rate_hz <= plot_rate_hz
                and 0 < observer_status_rate_hz <= status_rate_hz):
            raise ValueError("the observers' rates must be positive and at most the "
                             "operator's (plot_rate_hz, status_rate_hz)")
        if not plot_window_s > 0 or max_plot_points < 3:
            raise ValueError("plot_window_s must be positive and max_plot_points >= 3")
        # the REST API's lockout, if shared; every operator's token, with credentials
        self.gate = TokenGate(credentials if credentials is not None else operator_token,
                              limiter)
        self.session = session
        self.roster = roster  # the station's vehicles (gcs.server.roster.Roster), or None
        if cards is not None and not hasattr(cards, "of"):  # one vehicle's CardService
            from gcs.card.service import VehicleCards

            cards = VehicleCards.holding(cards)
        self.cards = cards  # every vehicle's test cards (gcs.card.service.VehicleCards)
        self.host = host
        self.port = int(port)
        self.plot_rate_hz = float(plot_rate_hz)
        self.scene_rate_hz = float(scene_rate_hz)
        self.status_rate_hz = float(status_rate_hz)
        self.observer_plot_rate_hz = float(observer_plot_rate_hz)
        self.observer_status_rate_hz = float(observer_status_rate_hz)
        self.plot_window_s = float(plot_window_s)
        self.max_plot_points = int(max_plot_points)
        self.confirm_arm_s = float(confirm_arm_s)
        self.confirm_window_s = float(confirm_window_s)
        self.model: RegressionModel = getattr(session, "model", None) or model_for("plus")
        self.clock = clock
        self._verbose = verbose
        self._lock = threading.Lock()
        self._feeds: list[VehicleFeed] = []  # the primary first
        self._served: Any = None  # the roster's list the feeds were made from
        self._views: dict[int, ClientView] = {}
        self._peers: dict[int, Any] = {}  # a tab's peer between its two connect callbacks
        self._stop = threading.Event()
        self._fresh = threading.Event()  # a snapshot arrived that is not shown yet
        self._threads: list[threading.Thread] = []
        self.server: viser.ViserServer | None = None
        self.update_errors = 0
        self.updates = 0
        self.plot_updates = 0
        self._fleet_html = ""

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> Dashboard:
        # A tab that just left still gets the update in flight, whatever it updates (its
        # controls, its 3D view): nothing to warn about.
        warnings.filterwarnings("ignore", message=r"Queued a \w+ on a closed connection",
                                category=UserWarning)
        if not is_loopback_host(self.host):
            raise ValueError(f"the dashboard binds {self.host}, beyond loopback, and has no "
                             "TLS of its own: bind 127.0.0.1 and serve the network through "
                             "a TLS front (gcs.server.front; gcs serve does it)")
        origin.install()  # Host and Origin checks in front of viser's server
        self.server = viser.ViserServer(host=self.host, port=self.port, verbose=self._verbose)
        self.server.gui.configure_theme(control_width="medium", show_logo=False,
                                        show_share_button=False)
        self.server.gui.set_panel_label("gcs station")
        self.server.gui.add_html(PAGE_HTML, order=-1.0)
        SceneView.aim(self.server.initial_camera)  # every tab's first view and Reset View
        self.server.on_client_connect(self._note_peer)  # awaited first, in the handler
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._stop.clear()
        self._sync_feeds()
        self._threads = [threading.Thread(target=target, daemon=True, name=name)
                         for target, name in ((self._update_loop, "dashboard-update"),
                                              (self._plot_loop, "dashboard-plots"))]
        for thread in self._threads:
            thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._fresh.set()  # wake the update thread now
        with self._lock:
            feeds, self._feeds, self._served = self._feeds, [], None
        for feed in feeds:
            if feed.unsubscribe is not None:
                feed.unsubscribe()
        for thread in self._threads:
            thread.join(timeout=3.0)
        self._threads = []
        if self.server is not None:
            try:  # the last word to every tab: not "link up"
                for view in self.views():
                    view.status.show(stopped_html())
                    view.scene.mark("STATION STOPPED")
                self.server.flush()
                time.sleep(0.2)
            except Exception:
                pass
            self.server.stop()
            self.server = None

    def __enter__(self) -> Dashboard:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def url(self) -> str:
        if self.server is None:
            raise RuntimeError("the dashboard is not started")
        host = self.server.get_host()
        if host in ("0.0.0.0", "::", ""):  # bound everywhere: loopback reaches it here
            host = "127.0.0.1"
        return f"http://{host}:{self.server.get_port()}"

    def views(self) -> list[ClientView]:
        with self._lock:
            return list(self._views.values())

    def view(self, client_id: int) -> ClientView | None:
        """The panels of a connected client (None once it left)."""
        with self._lock:
            return self._views.get(client_id)

    def panel(self, client_id: int) -> OperatorControls | None:
        """The operator controls of a connected client (None once it left)."""
        view = self.view(client_id)
        return None if view is None else view.controls

    @property
    def last_status(self) -> status_mod.StatusView | None:
        """The primary vehicle's last status strip."""
        feed = self._primary()
        return None if feed is None else feed.last_status

    def feeds(self) -> list[VehicleFeed]:
        with self._lock:
            return list(self._feeds)

    def _primary(self) -> VehicleFeed | None:
        with self._lock:
            return self._feeds[0] if self._feeds else None

    def _sync_feeds(self) -> None:
        """A feed for every vehicle served (the roster's list changes when an operator
        accepts one); without a roster, the one session's."""
        served = self.roster.served() if self.roster is not None else None
        with self._lock:
            if self._feeds and served is self._served:
                return
            have = {id(f.session): f for f in self._feeds}
        pairs = ([(v.session, v) for v in served] if served is not None
                 else [(self.session, None)])
        feeds, new = [], []
        for session, vehicle in pairs:
            feed = have.get(id(session))
            if feed is None:
                feed = VehicleFeed(session, vehicle, self.model, self.plot_window_s)
                new.append(feed)
            feed.served = vehicle
            feeds.append(feed)
        feeds.sort(key=lambda f: not f.primary)
        for feed in new:
            try:
                feed.latest = feed.session.snapshot()
            except Exception:
                feed.latest = None
            feed.unsubscribe = feed.session.subscribe(
                lambda snap, feed=feed: self._on_snapshot(feed, snap))
        with self._lock:
            self._feeds, self._served = feeds, served

    # -- data in (publisher thread: store only) --------------------------------------------
    def _on_snapshot(self, feed: VehicleFeed, snapshot: Any) -> None:
        with self._lock:
            feed.latest = snapshot
            feed.fresh = True
        feed.unused.note(snapshot)
        self._fresh.set()

    # -- clients ---------------------------------------------------------------------------
    async def _note_peer(self, client: viser.ClientHandle) -> None:
        """Who is behind a new tab (``origin.current_peer``), read in the connection's
        own handler: viser runs async connect callbacks there, in order, before it hands
        the sync ones (``_on_connect``) to its thread pool."""
        with self._lock:
            self._peers[client.client_id] = origin.current_peer()

    def _on_connect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            peer = self._peers.pop(client.client_id, None)
        feed = self._primary()
        view = ClientView(self, client, peer, feed)
        with self._lock:
            self._views[client.client_id] = view
        self._show_fleet([view])
        self._show_now(view)

    def _show_now(self, view: ClientView) -> None:
        """Show a tab at once what its vehicle's other tabs see."""
        feed = view.feed
        snap = None if feed is None else feed.latest
        if snap is None:
            return
        try:
            if feed.last_status is not None:
                view.status.show(feed.last_status.html)
            view.controls.show(snap, feed.session)
            view.scene.show(snap, feed.frozen, feed)
            self.refresh_plots(snap, [view], feed)
        except Exception:
            self.update_errors += 1

    def watch(self, view: ClientView, feed: VehicleFeed) -> None:
        """Turn ``view``'s tab to ``feed``'s vehicle (its selector), and show it at once."""
        with self._lock:
            view.follow(feed)
        self._show_fleet([view])
        self._show_now(view)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._views.pop(client.client_id, None)
            self._peers.pop(client.client_id, None)

    # -- the threads ---------------------------------------------------------------------
    def _update_loop(self) -> None:
        """The live view: the strip of every snapshot (at most ``status_rate_hz``), the
        3D view at most at ``scene_rate_hz``, the toggles, the confirm countdowns."""
        # A push no sooner than 0.75 of the period after the last one: snapshots come
        # with jitter, and one arriving a little early must not wait a whole period.
        status_gap = 0.75 / self.status_rate_hz
        scene_gap = 0.75 / self.scene_rate_hz
        card_at = -1e9
        while not self._stop.is_set():
            self._fresh.wait(0.1)
            self._fresh.clear()
            if self._stop.is_set():
                break
            try:
                self._sync_feeds()
                # The card panels (their confirm countdown counts whole seconds) at most
                # CARD_RATE_HZ, each vehicle's card read once for all its tabs: this loop
                # wakes at every snapshot of every vehicle.
                cards_now = time.monotonic() - card_at >= 1.0 / CARD_RATE_HZ
                statuses: dict = {}
                for view in self.views():
                    view.controls.tick()
                    if view.card is not None and cards_now:
                        view.card.show(statuses)
                if cards_now:
                    card_at = time.monotonic()
                for feed in self.feeds():
                    with self._lock:
                        snap = feed.latest
                    if snap is None:
                        continue
                    now = time.monotonic()
                    # Without new snapshots the strip still refreshes twice a second, so
                    # its banner ages and its watchdog stays quiet.
                    since = now - feed.status_at
                    if (snap is not feed.shown and since >= status_gap) or since >= 0.5:
                        scene = now - feed.scene_at >= scene_gap
                        self.refresh(snap, scene=scene, feed=feed)
                        feed.status_at = now
                        if scene:
                            feed.scene_at = now
                        feed.shown = snap
            except Exception:  # a display bug must not stop the dashboard
                self.update_errors += 1

    def _plot_loop(self) -> None:
        """Plots, readouts and alarms at ``plot_rate_hz``, apart from the live view so
        their heavier messages never hold up the strip."""
        period = 1.0 / self.plot_rate_hz
        while not self._stop.wait(period):
            try:
                self._sync_feeds()
                for feed in self.feeds():
                    with self._lock:
                        snap = feed.latest
                    if snap is not None:
                        self.refresh_plots(snap, feed=feed)
                self._show_fleet()
            except Exception:
                self.update_errors += 1

    def _watching(self, feed: VehicleFeed) -> list[ClientView]:
        """The tabs looking at ``feed``'s vehicle, the operator's first."""
        with self._lock:
            views = [v for v in self._views.values() if v.feed is feed]
        return operator_first(views)

    def refresh(self, snap: Any, scene: bool = True, feed: VehicleFeed | None = None) -> None:
        """Push one snapshot of ``feed``'s vehicle (default the primary) to the tabs
        looking at it: the strip, the toggles, and their 3D views when ``scene``."""
        feed = feed or self._primary()
        if feed is None:
            return
        now = time.time()
        link = feed.assessor.assess(snap.link, snap.wall_time_s)
        view_ = status_view(snap, link, now)
        feed.last_status = view_
        feed.frozen = status_mod.not_live(snap, link, now)
        views = self._watching(feed)
        # (0.75 of the period, as the update loop's pace: a snapshot comes with jitter)
        for v in due_tabs(views, "status_at", 0.75 / self.observer_status_rate_hz,
                          time.monotonic()):  # first what the operator watches
            v.status.show(view_.html)
        if scene:
            for v in views:
                if v.feed is feed:  # not turned to another vehicle meanwhile
                    v.scene.show(snap, feed.frozen, feed)
        feed.flown.note(snap.vehicle_time_s, snap.params, feed.motor_terms)
        notices = tuple(getattr(snap, "notices", ()))
        for v in views:
            if v.feed is feed:  # not turned to another vehicle meanwhile
                v.controls.show(snap, feed.session)
                v.tell(notices)
        self.updates += 1

    def refresh_plots(self, snap: Any, views: list[ClientView] | None = None,
                      feed: VehicleFeed | None = None) -> None:
        """Push the plots, readouts and alarm list of ``snap``, ``feed``'s vehicle
        (default the primary), to ``views`` (or every tab looking at it)."""
        feed = feed or self._primary()
        if feed is None:
            return
        now = time.monotonic()
        if views is None:
            targets = due_tabs(self._watching(feed), "plots_at",
                               0.75 / self.observer_plot_rate_hz, now)
        else:  # a tab just connected or turned to this vehicle: at once
            targets = views
            for v in views:
                v.plots_at = now
        if targets:
            data, readouts, alarms, reasons = self._frames(snap, feed)
            statuses: dict = {}  # the card's, read once for every tab
            for v in targets:
                if v.feed is not feed:
                    continue
                v.plots.show(data, readouts, reasons)
                v.alarms.show(snap.events, alarms, feed.session)
                if v.card is not None:
                    v.card.show(statuses)
        if views is None:
            self._announce(snap.events, feed)
        self.plot_updates += 1

    def _announce(self, events: Any, feed: VehicleFeed) -> None:
        """A pop-up on every tab for each change event new since the last look: an
        alarm in red, a recovery as information (the strip and the list say it too,
        but the list may be scrolled out of sight). With several vehicles it names the
        vehicle: a tab looking at another hears of it too."""
        ids = {e.id for e in events}
        if feed.announced is None:  # what was there before this dashboard: no pop-up
            feed.announced = ids
            return
        several = len(self.feeds()) > 1
        for event in events:
            if event.id in feed.announced:
                continue
            feed.announced.add(event.id)
            kind = "alarm" if is_alarm(event) else "info"
            where = f"{feed.label()}: " if several else ""
            for v in self.views():
                v.notify(f"{where}{event.text} ({event.source}, #{event.id})", kind)

    def _show_fleet(self, views: list[ClientView] | None = None) -> None:
        """The fleet strip and selector on ``views`` (default every tab)."""
        if self.roster is None:
            return
        feeds = self.feeds()
        try:
            status = self.roster.status()
        except Exception:  # a vehicle's snapshot mid-change: the next look shows it
            return
        waiting = status.get("waiting") or []
        several = len(feeds) > 1 or bool(waiting)
        for v in self.views() if views is None else views:
            html = fleet_html(status["vehicles"], waiting,
                              None if v.feed is None else v.feed.session.identity()["sysid"])
            v.show_fleet(html, feeds, several)

    def _frames(self, snap: Any, feed: VehicleFeed) -> tuple[dict, dict, str, dict]:
        history = feed.session.history(self.plot_window_s + 5.0)
        t = history.get("t") or []
        t_end = snap.vehicle_time_s if snap.vehicle_time_s is not None else (
            float(t[-1]) if t else 0.0)
        data, readouts, reasons = {}, {}, {}
        ident = getattr(snap, "identification", None)
        identified = ((getattr(ident, "latest", None) or {}).get("axes") or {})
        for axis_model in self.model.axes:
            axis = axis_model.axis
            data[axis] = plot_data(history, axis_model.motor_parameters, t_end,
                                   self.plot_window_s, self.max_plot_points, feed.flown,
                                   snap.params, feed.unused)
            reasons[axis] = unused_reason(
                axis, (snap.verdict("station", axis), snap.verdict("onboard", axis)))
            readouts[axis] = readout_html(
                axis_model, snap.station.get(axis), snap.onboard.get(axis),
                (snap.verdict("station", axis), snap.verdict("onboard", axis)), snap.params,
                t_end, identified.get(axis))
        rows, more = alarm_rows(snap.events)
        notes = watch_notes(self.model, lambda axis: snap.verdict("station", axis))
        return data, readouts, alarms_html(rows, more, notes), reasons

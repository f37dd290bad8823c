"""The vehicles a station serves: one ``StationSession`` per vehicle, told apart by
MAVLink system id, on one connection or several (docs/architecture.md §6, several
vehicles).

Every connection is one ``Transport`` (``gcs.telemetry.link``); each vehicle served has
its own ``Link`` on it, so its own estimators, mirror, change detection, verdicts,
events and recording, exactly as a single vehicle has. Which vehicles are served:

- **No list** (``vehicles`` empty): the first vehicle heard on the first connection is
  served, elected by what it says as a single vehicle always was (the *primary*). Any
  other system that says it is a vehicle *waits*: it is listed (its id, what it says it
  is and is called, its address and connection, how much it sent) and gets no session
  and no action until an operator accepts it (``accept``: the operator token and a
  confirmation). Once a second vehicle is served the primary is pinned to the vehicle it
  elected: it never moves to another system.
- **A list** (``vehicles = ["1=alpha", "2=bravo"]``): exactly those system ids are
  served from the start, each on whichever connection it speaks first; the first named
  is the primary. Others wait, as above.

A stray packet therefore never adds a vehicle: a session exists only for a vehicle the
operator named or accepted (or, alone, elected as before).

Recording: the primary records into the station's session folder, as a single vehicle
always has (``gcs estimate SESSION_DIR`` reads it); every other vehicle into its own
complete session folder inside it, ``vehicle-<sysid>/``.

Threads: ``accept`` may be called from any thread (the REST server's); the list of
vehicles is replaced whole under a lock, so readers take it without waiting. With a
console (``say``), a thread of its own looks once a second for vehicles that started
waiting and says each once: ``system 3 (MAV_TYPE_QUADROTOR, says 'charlie') heard on
udpin:...: waiting until an operator accepts it``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.server.state import ActionResult, Refusal, clock_text, wall_clock
from gcs.settings import MAX_VEHICLES
from gcs.telemetry.link import Link, Transport, address_text

WATCH_PERIOD_S = 1.0
"""How often the console is told of vehicles that started waiting."""
VEHICLE_FOLDER = "vehicle-{sysid}"
"""A vehicle's session folder inside the station's, for every vehicle but the primary."""


@dataclass(frozen=True)
class ServedVehicle:
    """A vehicle the station serves: its link and session, the operator's name for it,
    where it records, and how it came to be served (``how``: ``elected``, ``listed``,
    ``accepted by <who> at <time>``)."""

    link: Link
    session: Any  # StationSession
    name: str | None
    record_dir: Path | None
    primary: bool
    how: str

    @property
    def sysid(self) -> int:
        return self.link.vehicle[0]

    def identity(self) -> dict[str, Any]:
        return self.session.identity()

    def label(self) -> str:
        """``vehicle 2 (bravo)``: how the operator is told which vehicle."""
        name = self.identity()["name"]
        return f"vehicle {self.sysid}" + (f" ({name})" if name else "")


SessionFactory = Callable[[Link, Path | None, str | None, bool], Any]
"""``make(link, record_dir, name, primary)``: a started session for one vehicle."""


class Roster:
    """The vehicles served and those waiting (module docstring)."""

    def __init__(self, transports: Sequence[Transport], make_session: SessionFactory, *,
                 vehicles: Sequence[tuple[int, str | None]] = (),
                 record_dir: Path | None = None, max_vehicles: int = MAX_VEHICLES,
                 clock: Callable[[], float] = time.time,
                 say: Callable[[str], None] | None = None) -> None:
        if not transports:
            raise ValueError("a station needs at least one connection")
        self.transports = tuple(transports)
        self._make = make_session
        self._listed = tuple(vehicles)
        self.record_dir = record_dir
        self.max_vehicles = int(max_vehicles)
        self._clock = clock
        self._say = say  # the console: who accepted which vehicle
        self._lock = threading.Lock()  # one change of the list at a time
        self._served: tuple[ServedVehicle, ...] = ()
        self._stop = threading.Event()
        self._told: set[int] = set()  # the waiting vehicles the console was told of
        self._watcher: threading.Thread | None = None

    @property
    def listed(self) -> bool:
        """Whether the operator listed the vehicles (else the first heard is served)."""
        return bool(self._listed)

    def start(self) -> Roster:
        """Serve the primary (elected) or every listed vehicle."""
        if not self._listed:
            link = Link(self.transports[0]).start()
            self._serve(link, None, primary=True, how="elected")
        for index, (sysid, name) in enumerate(self._listed):
            link = Link(self.transports, vehicle_system=sysid).start()
            self._serve(link, name, primary=index == 0, how="listed")
        if self._say is not None:
            self._watcher = threading.Thread(target=self._watch, name="roster-watch",
                                             daemon=True)
            self._watcher.start()
        return self

    def _watch(self) -> None:
        """Tell the console of each vehicle that starts waiting, once (seen waiting at
        two looks running: a first vehicle is elected within a moment of speaking)."""
        before: set[int] = set()
        while not self._stop.wait(WATCH_PERIOD_S):
            try:
                waiting, _ = self.waiting()
            except Exception:  # a table read mid-change: the next look sees it
                continue
            now = {entry["sysid"] for entry in waiting}
            for entry in waiting:
                if entry["sysid"] in self._told or entry["sysid"] not in before:
                    continue
                self._told.add(entry["sysid"])
                says = entry["says"]
                named = f", says '{says['name']}'" if says["name"] else ""
                self._say(f"{clock_text(self._clock())} system {entry['sysid']} "
                          f"({says['type']}{named}) heard on {entry['connection']} from "
                          f"{entry['address']}: waiting until an operator accepts it "
                          f"(POST /api/vehicles/{entry['sysid']}/accept)")
            before = now

    def stop(self, reason: str = "stopped") -> None:
        """Stop every session and link (the transports are their owner's)."""
        self._stop.set()
        if self._watcher is not None:
            self._watcher.join(timeout=2.0)
        with self._lock:
            served, self._served = self._served, ()
        for vehicle in served:
            try:
                vehicle.session.stop(reason)
            finally:
                vehicle.link.stop()

    def _serve(self, link: Link, name: str | None, primary: bool, how: str) -> ServedVehicle:
        """A session for ``link``'s vehicle (caller holds ``_lock``, or is ``start``)."""
        folder = self.record_dir
        if folder is not None and not primary:
            folder = folder / VEHICLE_FOLDER.format(sysid=link.pinned)
        try:
            session = self._make(link, folder, name, primary)
        except BaseException:
            link.stop()
            raise
        vehicle = ServedVehicle(link, session, name, folder, primary, how)
        self._served = (*self._served, vehicle)
        return vehicle

    # -- reading ----------------------------------------------------------------------
    def served(self) -> tuple[ServedVehicle, ...]:
        """Every vehicle served, the primary first."""
        return self._served

    @property
    def primary(self) -> ServedVehicle | None:
        return next((v for v in self._served if v.primary), None)

    def find(self, sysid: int) -> ServedVehicle | None:
        """The vehicle served as system ``sysid`` (None: not served). The primary, before
        it elected a vehicle, is the contract's system 1, which it speaks to until then."""
        for v in self._served:
            claim = v.link.claim
            if claim == sysid or (claim is None and v.primary and v.sysid == sysid):
                return v
        return None

    def heard(self) -> dict[int, dict]:
        """Every system heard on any connection (the latest heard where on several),
        each with its ``connection``."""
        out: dict[int, dict] = {}
        for transport in self.transports:
            for system, entry in transport.systems().items():
                entry["connection"] = transport.connection
                entry["transport"] = transport
                if system not in out or entry["last_seen"] > out[system]["last_seen"]:
                    out[system] = entry
        return out

    def waiting(self) -> tuple[list[dict], list[dict]]:
        """The systems heard and not served: (those that say they are vehicles, waiting
        for an operator to accept them; the others: stations, gimbals, companions...)."""
        served = {v.link.claim for v in self._served}
        now = self.transports[0].clock()
        vehicles, others = [], []
        for system, entry in sorted(self.heard().items()):
            if system in served:
                continue
            doc = {"sysid": system, "component": entry["component"],
                   "says": {"type": entry["type"], "autopilot": entry["autopilot"],
                            "name": entry["name"]},
                   "address": entry["address"], "connection": entry["connection"],
                   "messages": entry["messages"], "heartbeats": entry["heartbeats"],
                   "telemetry": entry["telemetry"],
                   "last_heard_s": round(now - entry["last_seen"], 3)}
            (vehicles if entry["vehicle"] else others).append(doc)
        return vehicles, others

    # -- accepting --------------------------------------------------------------------
    def accept(self, sysid: int, who: str, confirm: bool = False,
               name: str | None = None) -> ActionResult:
        """Serve system ``sysid``, which is waiting: a session of its own from now on,
        recording into ``vehicle-<sysid>/``. Needs ``confirm``; refused for a system not
        heard, not a vehicle, served already, or beyond ``max_vehicles``. Every attempt
        is on the operator log (the accepted vehicle's, else the primary's)."""
        request = {"sysid": sysid, "confirm": confirm, **({"name": name} if name else {})}
        entry = self.heard().get(sysid)
        says = {"sysid": sysid, "name": name or (entry or {}).get("name")}
        with self._lock:
            refusal = self._why_not(sysid, entry, confirm)
            if refusal is not None:
                words, why = refusal
                result = ActionResult(False, "accept", words, {}, why, says)
            else:
                transport = entry["transport"]
                primary = self.primary
                if primary is not None:
                    primary.link.pin()  # from now on it is the one it elected
                link = Link(transport, vehicle_system=sysid).start()
                vehicle = self._serve(link, name, primary=False, how=(
                    f"accepted by {who} at {clock_text(self._clock())}"))
                words = (f"{vehicle.label()} accepted: its own session on "
                         f"{transport.connection}, recording to {vehicle.record_dir}")
                result = ActionResult(True, "accept", words,
                                      {"record_dir": str(vehicle.record_dir)
                                       if vehicle.record_dir is not None else None},
                                      None, vehicle.identity())
        if result.ok and self._say is not None:
            self._say(f"{clock_text(self._clock())} {result.message} ({who})")
        log = self.find(sysid) if result.ok else self.primary
        if log is not None:
            log.session.note_operator(who, "accept", result.message, request,
                                      None if result.ok else result.refusal,
                                      vehicle=result.vehicle)
        return result

    def _why_not(self, sysid: int, entry: dict | None,
                 confirm: bool) -> tuple[str, Refusal] | None:
        """Why ``sysid`` cannot be accepted now (None: it can); caller holds the lock."""
        served = self.find(sysid)
        if served is not None:
            return f"{served.label()} is served already ({served.how})", Refusal.INVALID
        if entry is None:
            return (f"system {sysid} has not been heard on any connection: nothing to "
                    "accept", Refusal.INVALID)
        if not entry["vehicle"]:
            says = entry["type"] or "no heartbeat yet"
            return (f"system {sysid} does not say it is a vehicle ({says}): not accepted",
                    Refusal.INVALID)
        if len(self._served) >= self.max_vehicles:
            return (f"this station serves {self.max_vehicles} vehicles at most",
                    Refusal.INVALID)
        if not confirm:
            return (f"confirmation required: accepting system {sysid} "
                    f"({entry['type']} at {entry['address'] or entry['connection']}) "
                    "gives it a session and the operator's actions; resend with "
                    "\"confirm\": true", Refusal.UNCONFIRMED)
        return None

    # -- the status at a glance -------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """Every vehicle's status at a glance (``GET /api/vehicles``)."""
        vehicles = [vehicle_status(v) for v in self._served]
        waiting, others = self.waiting()
        return {"vehicles": vehicles, "waiting": waiting, "other_systems": others,
                "connections": [t.connection for t in self.transports],
                "listed": self.listed, "max_vehicles": self.max_vehicles}


def vehicle_status(vehicle: ServedVehicle) -> dict[str, Any]:
    """One served vehicle at a glance: which it is, its link, health and verdicts."""
    snap = vehicle.session.snapshot()
    link = snap.link
    verdicts = {source: {axis: (v.word if v is not None else None)
                         for axis, v in by_axis.items()}
                for source, by_axis in snap.verdicts.items()}
    usable = sum(1 for by_axis in snap.verdicts.values() for v in by_axis.values()
                 if v is not None and v.usable)
    total = sum(len(by_axis) for by_axis in snap.verdicts.values())
    identity = vehicle.identity()
    return {
        "sysid": identity["sysid"], "name": identity["name"],
        "said_name": vehicle.link.said_name, "primary": vehicle.primary,
        "served": vehicle.how,
        "connection": vehicle.link.connection, "address": _address(vehicle.link.address),
        "link": link.status, "link_text": link.describe(), "health": snap.health,
        "armed": snap.vehicle.armed, "mode": snap.vehicle.mode,
        "vehicle_time_s": snap.vehicle_time_s, "samples": snap.samples,
        "verdicts": verdicts, "usable_axes": f"{usable} of {total}",
        "problems": [*link.problems, *snap.problems],
        "recording": str(vehicle.record_dir) if vehicle.record_dir is not None else None,
        "recording_text": (snap.recording_status.text
                           if snap.recording_status is not None else None),
        "updated": wall_clock(snap.wall_time_s),
    }


def _address(address: Any) -> str | None:
    return None if address is None else address_text(address)

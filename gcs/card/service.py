"""The test cards of one station: at most one run at a time, and the live forecast.

``CardService(session)`` keeps the default card (``gcs/card/default.toml``) and a
live time-to-accuracy forecast for its converge step's terms, so the countdown shows
whenever the excitation runs, card or not; while a run is on, its own converge step's
terms and target are the forecast. The dashboard's card panel and the REST routes
(``gcs.card.rest``) both act through it.

A station serving several vehicles has one per vehicle (``VehicleCards``, told apart by
the vehicle's session): each vehicle flies its own card with its own forecast, made when
the station serves the vehicle (at start, or accepted later) and closed when it stops.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from gcs.card.card import DEFAULT_CARD, Card, Step, load_card
from gcs.card.runner import CardRun
from gcs.card.tracker import AccuracyTracker, prediction_json


class CardService:
    def __init__(self, session: Any, default_card: Card | None = None) -> None:
        self.session = session
        self.default_card = default_card or load_card(
            model_terms=tuple(session.model.parameter_names))
        self._lock = threading.Lock()
        self.run: CardRun | None = None
        converge = next((s for s in self.default_card.steps if s.kind == "converge"), None)
        self._tracker = None if converge is None else AccuracyTracker(
            session, converge.settings["terms"], converge.settings["target"],
            converge.settings["attitude_limit_deg"])

    def start(self, who: str, card: Card | None = None,
              auto_confirm: Callable[[Step, str], bool] | None = None) -> CardRun:
        """Start ``card`` (default: the default card) as ``who``; ValueError while
        another run is on."""
        with self._lock:
            if self.run is not None and not self.run.finished:
                raise ValueError(f"card {self.run.card.name!r} is still running: abort it "
                                 "first")
            if self.run is not None:
                self.run.close()
            self.run = CardRun(self.session, card or self.default_card, who,
                               auto_confirm=auto_confirm).start()
            return self.run

    def _current(self) -> CardRun:
        run = self.run
        if run is None:
            raise ValueError("no card has been started")
        return run

    def confirm(self, who: str) -> str:
        return self._current().confirm(who)

    def skip(self, who: str) -> str:
        return self._current().skip(who)

    def abort(self, who: str) -> str:
        return self._current().abort(who)

    def predictions(self) -> list[dict[str, Any]]:
        run = self.run
        if run is not None and not run.finished and run.predictions():
            return run.predictions()
        if self._tracker is None:
            return []
        snap = self.session.snapshot()
        return [prediction_json(p, snap) for p in self._tracker.predictions().values()]

    def status(self) -> dict[str, Any]:
        run = self.run
        return {"run": run.status() if run is not None else None,
                "prediction": self.predictions(),
                "default_card": {"name": self.default_card.name,
                                 "steps": self.default_card.describe()}}

    def close(self) -> None:
        run = self.run
        if run is not None:
            run.close()
        if self._tracker is not None:
            self._tracker.close()


class VehicleCards:
    """The test cards of every vehicle a station serves: one ``CardService`` per
    vehicle's session (``add`` when it is served, ``of`` to find it, ``close`` with the
    station). ``shipped``: the card every vehicle gets as its default
    (``gcs.card.card.load_card``)."""

    def __init__(self, shipped: str = DEFAULT_CARD) -> None:
        self.shipped = shipped
        self._lock = threading.Lock()
        self._services: dict[int, CardService] = {}  # id(session) -> its cards

    @classmethod
    def holding(cls, service: CardService) -> VehicleCards:
        """One vehicle's cards, ``service`` (a lone session's)."""
        cards = cls()
        cards._services[id(service.session)] = service
        return cards

    def add(self, session: Any) -> CardService:
        """The cards of a vehicle just served (its default card from its model's
        terms); the one it has already, if any."""
        with self._lock:
            service = self._services.get(id(session))
            if service is None:
                service = CardService(session, default_card=load_card(
                    model_terms=tuple(session.model.parameter_names), shipped=self.shipped))
                self._services[id(session)] = service
            return service

    def of(self, session: Any) -> CardService | None:
        """The cards of ``session``'s vehicle (None: it has none)."""
        with self._lock:
            return self._services.get(id(session))

    def close(self) -> None:
        """Close every vehicle's cards (a run's thread, the forecast's subscription)."""
        with self._lock:
            services, self._services = list(self._services.values()), {}
        for service in services:
            service.close()

"""The card's REST routes, added to the station's app (``create_app(vehicle_routes=...)``)
for every vehicle: one set of routes, mounted for the primary under ``/api/card`` and for
each vehicle served under ``/api/vehicles/{sysid}/card``, each on the cards of the vehicle
its resolver gives (``gcs.card.service.VehicleCards``).

Open (read-only): ``GET /api/card`` (the run: state, current step and criterion, the
confirmation it waits for, every step's figures; the live forecast; the default
card) and ``GET /api/card/prediction`` (the countdown per term). Operator routes
(the token, as every action): ``POST /api/card/start`` (the default card, or a card's
TOML in ``toml``), ``/api/card/confirm``, ``/api/card/skip``, ``/api/card/abort``:
200 with the outcome in words, 409 when there is nothing to do. The same under
``/api/vehicles/{sysid}/``: that vehicle's card. While several vehicles are served the
unnamed action routes (``/api/card/start``...) are refused with 409, as every unnamed
action is: name the vehicle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Request
from pydantic import BaseModel, Field

from gcs.card.card import loads_card
from gcs.card.service import CardService, VehicleCards
from gcs.server import schemas
from gcs.server.app import who_of
from gcs.server.schemas import ok


class StartRequest(BaseModel):
    toml: str | None = Field(default=None, max_length=20_000,
                             description="a card as TOML (default: the default card)")


def card_routes(cards: VehicleCards):
    """The card routes for ``create_app(vehicle_routes=...)``: ``mount(app,
    operator_router, prefix, view_session, act_session, tags)`` adds them under
    ``prefix`` (``""``: the primary's; ``/vehicles/{sysid}``) on the vehicle each
    resolver (a dependency) gives."""

    done = ok(schemas.CardActionDoc, "done: what the card did")

    def cards_of(session: Any) -> CardService:
        service = cards.of(session)
        if service is None:
            raise HTTPException(status_code=404, detail="this vehicle has no test cards")
        return service

    def mount(app: FastAPI, actions: APIRouter, prefix: str, view_session: Callable[..., Any],
              act_session: Callable[..., Any], tags: list[str] | None = None) -> None:
        viewing, acting = Depends(view_session), Depends(act_session)
        tags = [*(tags or []), "test card"]

        @app.get(f"/api{prefix}/card", summary="The test card: its run, steps and the forecast",
                 tags=tags, response_model=None,
                 responses=ok(schemas.CardStatusDoc, "the card's run and forecast"))
        def card(session: Any = viewing) -> dict[str, Any]:
            return cards_of(session).status()

        @app.get(f"/api{prefix}/card/prediction", summary="Time to accuracy, per term",
                 tags=tags, response_model=None,
                 responses=ok(schemas.CardPredictionDoc, "the forecast per term"))
        def prediction(session: Any = viewing) -> dict[str, Any]:
            return {"terms": cards_of(session).predictions()}

        def act(service: CardService, fn: Callable[..., str], *args: Any) -> dict[str, Any]:
            try:
                return {"ok": True, "message": fn(*args), "run": service.status()["run"]}
            except ValueError as exc:
                raise HTTPException(status_code=409, detail=str(exc)) from None

        @actions.post(f"{prefix}/card/start", summary="Start a test card (the default, or TOML)",
                      response_model=None, tags=tags,
                      responses={**done, 409: {"description": "a card is running, or a bad card"}})
        def start(body: StartRequest, request: Request,
                  session: Any = acting) -> dict[str, Any]:
            who, service = who_of(request), cards_of(session)

            def go() -> str:
                card = None if body.toml is None else loads_card(
                    body.toml, "card (REST)", tuple(session.model.parameter_names))
                run = service.start(who, card)
                return f"card {run.card.name!r} started by {who}"
            return act(service, go)

        @actions.post(f"{prefix}/card/confirm", summary="Confirm the action the card waits for",
                      response_model=None, tags=tags,
                      responses={**done, 409: {"description": "nothing waits for a confirmation"}})
        def confirm(request: Request, session: Any = acting) -> dict[str, Any]:
            service = cards_of(session)
            return act(service, service.confirm, who_of(request))

        @actions.post(f"{prefix}/card/skip", summary="Skip the card's current step",
                      response_model=None, tags=tags,
                      responses={**done, 409: {"description": "no step is running"}})
        def skip(request: Request, session: Any = acting) -> dict[str, Any]:
            service = cards_of(session)
            return act(service, service.skip, who_of(request))

        @actions.post(f"{prefix}/card/abort", summary="Abort the card",
                      response_model=None, tags=tags,
                      responses={**done, 409: {"description": "no card is running"}})
        def abort(request: Request, session: Any = acting) -> dict[str, Any]:
            service = cards_of(session)
            return act(service, service.abort, who_of(request))

    return mount

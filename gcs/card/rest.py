"""The card's REST routes, added to the station's app (``create_app(extensions=...)``).

Open (read-only): ``GET /api/card`` (the run: state, current step and criterion, the
confirmation it waits for, every step's figures; the live forecast; the default
card) and ``GET /api/card/prediction`` (the countdown per term). Operator routes
(the token, as every action): ``POST /api/card/start`` (the default card, or a card's
TOML in ``toml``), ``/api/card/confirm``, ``/api/card/skip``, ``/api/card/abort``:
200 with the outcome in words, 409 when there is nothing to do.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, FastAPI, HTTPException, Request
from pydantic import BaseModel, Field

from gcs.card.card import loads_card
from gcs.card.service import CardService
from gcs.server import schemas
from gcs.server.app import who_of
from gcs.server.schemas import ok


class StartRequest(BaseModel):
    toml: str | None = Field(default=None, max_length=20_000,
                             description="a card as TOML (default: the default card)")


def card_routes(service: CardService):
    """The extension for ``create_app``: ``(app, operator_router) -> None``."""

    done = ok(schemas.CardActionDoc, "done: what the card did")

    def extend(app: FastAPI, actions: APIRouter) -> None:
        @app.get("/api/card", summary="The test card: its run, steps and the forecast",
                 tags=["test card"], response_model=None,
                 responses=ok(schemas.CardStatusDoc, "the card's run and forecast"))
        def card() -> dict[str, Any]:
            return service.status()

        @app.get("/api/card/prediction", summary="Time to accuracy, per term",
                 tags=["test card"], response_model=None,
                 responses=ok(schemas.CardPredictionDoc, "the forecast per term"))
        def prediction() -> dict[str, Any]:
            return {"terms": service.predictions()}

        def act(fn, *args) -> dict[str, Any]:
            try:
                return {"ok": True, "message": fn(*args), "run": service.status()["run"]}
            except ValueError as exc:
                raise HTTPException(status_code=409, detail=str(exc)) from None

        @actions.post("/card/start", summary="Start a test card (the default, or TOML)",
                      response_model=None,
                      responses={**done, 409: {"description": "a card is running, or a bad card"}})
        def start(body: StartRequest, request: Request) -> dict[str, Any]:
            who = who_of(request)

            def go() -> str:
                card = None if body.toml is None else loads_card(
                    body.toml, "card (REST)", tuple(service.session.model.parameter_names))
                run = service.start(who, card)
                return f"card {run.card.name!r} started by {who}"
            return act(go)

        @actions.post("/card/confirm", summary="Confirm the action the card waits for",
                      response_model=None,
                      responses={**done, 409: {"description": "nothing waits for a confirmation"}})
        def confirm(request: Request) -> dict[str, Any]:
            return act(service.confirm, who_of(request))

        @actions.post("/card/skip", summary="Skip the card's current step",
                      response_model=None,
                      responses={**done, 409: {"description": "no step is running"}})
        def skip(request: Request) -> dict[str, Any]:
            return act(service.skip, who_of(request))

        @actions.post("/card/abort", summary="Abort the card",
                      response_model=None,
                      responses={**done, 409: {"description": "no card is running"}})
        def abort(request: Request) -> dict[str, Any]:
            return act(service.abort, who_of(request))

    return extend
